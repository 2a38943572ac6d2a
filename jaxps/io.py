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
            arrays = {k: data[k] for k in data.files}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"{path}: cannot read skill file ({type(err).__name__}: {err})") from None
    if not isinstance(meta, dict) or meta.get("format") != SKILL_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: not a {SKILL_FORMAT} file (format {found!r})")
    try:
        state = _state_from_arrays(arrays)
    except KeyError as err:
        raise ValueError(f"{path}: skill file lacks array {err}") from None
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


CHECKPOINT_FORMAT = "jaxps-checkpoint-v1"


def _flatten_state(state: LearnerState) -> list[np.ndarray]:
    state = state._replace(key=jax.random.key_data(state.key))
    return [np.asarray(x) for x in jax.tree.leaves(state)]


def save_checkpoint(path, tasks_done: int, state: LearnerState, history: TaskRecord,
                    meta: dict) -> None:
    """Atomically write a run's progress: tasks done, batched state, history so far.

    ``meta`` identifies the run (experiment, setting, seeds); ``load_checkpoint`` refuses
    a checkpoint whose meta differs.
    """
    path = Path(path)
    arrays = {f"state_{i}": x for i, x in enumerate(_flatten_state(state))}
    arrays.update({f"history_{f}": np.asarray(v) for f, v in history._asdict().items()})
    header = {"format": CHECKPOINT_FORMAT, "tasks_done": int(tasks_done), "meta": meta}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, header=np.asarray(json.dumps(header)), **arrays)
    tmp.replace(path)


def load_checkpoint(path, template: LearnerState, meta: dict):
    """Read a checkpoint written by ``save_checkpoint``.

    Args:
        path: the checkpoint file.
        template: a batched LearnerState (or its ``jax.eval_shape``) of the run to resume.
        meta: the run's identity; must equal the checkpoint's.

    Returns:
        (tasks_done, state, history).

    Raises:
        ValueError: missing, corrupt or incompatible checkpoint (never a silent restart).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no checkpoint to resume from at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("format") != CHECKPOINT_FORMAT:
                raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file")
            leaves = [data[f"state_{i}"] for i in range(len(jax.tree.leaves(template)))]
            history = TaskRecord(**{f: data[f"history_{f}"] for f in TaskRecord._fields})
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, EOFError,
            ValueError) as err:
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({err})") from None
    if header["meta"] != meta:
        raise ValueError(f"{path}: checkpoint is of another run: {header['meta']} != {meta}")
    key_template = template._replace(key=jax.eval_shape(jax.random.key_data, template.key))
    for leaf, want in zip(leaves, jax.tree.leaves(key_template), strict=True):
        if leaf.shape != want.shape or leaf.dtype != want.dtype:
            raise ValueError(f"{path}: incompatible checkpoint (array {leaf.shape} {leaf.dtype}"
                             f" where {want.shape} {want.dtype} is expected)")
    state = jax.tree.unflatten(jax.tree.structure(key_template), [jnp.asarray(x) for x in leaves])
    state = state._replace(key=jax.random.wrap_key_data(state.key))
    return int(header["tasks_done"]), state, history
