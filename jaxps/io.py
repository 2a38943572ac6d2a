"""Saving and loading: run histories and learned skills (``.npz`` + JSON metadata).

A skill file holds the learner state (ELM arrays, RLS matrix P and the PRNG key) and the
metadata needed to rebuild the same learner (experiment name and learner config), so that
a loaded skill predicts bit for bit the same PS(τ) and can go on learning.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps.bootstrap import Learner, LearnerConfig, LearnerState, TaskRecord
from jaxps.elm import ELMState

SKILL_FORMAT = "jaxps-skill-v1"


def save_history(path, history: TaskRecord, params, scratch_rollouts=None) -> None:
    """Write a batch history (fields (B, N, ...)) and the learner params to ``path``."""
    arrays = {f: np.asarray(v) for f, v in history._asdict().items()}
    arrays.update({f"param_{f}": np.asarray(v) for f, v in params._asdict().items()})
    if scratch_rollouts is not None:
        arrays["scratch_rollouts"] = np.asarray(scratch_rollouts)
    np.savez_compressed(path, **arrays)


def load_history(path) -> dict[str, np.ndarray]:
    """Read what ``save_history`` wrote, as a dict of arrays."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _state_arrays(state: LearnerState) -> dict[str, np.ndarray]:
    arrays = {f"ps_{f}": np.asarray(v) for f, v in state.ps._asdict().items()}
    arrays["key_data"] = np.asarray(jax.random.key_data(state.key))
    return arrays


def _state_from_arrays(data) -> LearnerState:
    ps = ELMState(**{f: jnp.asarray(data[f"ps_{f}"]) for f in ELMState._fields})
    key = jax.random.wrap_key_data(jnp.asarray(data["key_data"]))
    return LearnerState(ps, key)


def save_skill(path, learner: Learner, state: LearnerState, name: str, extra=None) -> None:
    """Save one learner's state and how to rebuild it.

    Args:
        path: file to write (``.npz``).
        learner: the Learner the state belongs to.
        state: an unbatched LearnerState.
        name: the experiment name whose task rebuilds the learner (``jaxps list``).
        extra: optional JSON-serialisable metadata.
    """
    meta = {
        "format": SKILL_FORMAT,
        "experiment": name,
        "task": learner.task.name,
        "learner_config": learner.config._asdict(),
        "num_params": learner.task.num_params,
        "task_dim": learner.task.task_dim,
        "extra": extra or {},
    }
    np.savez(path, meta=np.asarray(json.dumps(meta)), **_state_arrays(state))


def load_skill(path, task=None) -> tuple[Learner, LearnerState, dict]:
    """Load a skill written by ``save_skill``.

    Args:
        path: the ``.npz`` file.
        task: the Task to rebuild the learner with; default: the registered experiment's.

    Returns:
        (learner, state, metadata).

    Raises:
        ValueError: the file is missing, corrupt, of another format, or does not fit the task.
    """
    from jaxps.bootstrap import make_learner
    from jaxps.experiments import get_experiment

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != SKILL_FORMAT:
                found = meta.get("format")
                raise ValueError(f"{path}: not a {SKILL_FORMAT} file (format {found!r})")
            state = _state_from_arrays(data)
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, EOFError) as err:
        raise ValueError(f"{path}: cannot read skill file ({type(err).__name__}: {err})") from None
    if task is None:
        task = get_experiment(meta["experiment"]).make_task()
    if (task.num_params, task.task_dim) != (meta["num_params"], meta["task_dim"]):
        raise ValueError(
            f"{path}: skill has F={meta['num_params']}, E={meta['task_dim']} but the task has "
            f"F={task.num_params}, E={task.task_dim}"
        )
    learner = make_learner(task, LearnerConfig(**meta["learner_config"]))
    if state.ps.w_out.shape != (task.num_params, learner.config.n_hidden):
        raise ValueError(f"{path}: W_out shape {state.ps.w_out.shape} does not fit the config")
    return learner, state, meta
