"""Saving and loading: run histories, learned skills and checkpoints (``.npz`` + JSON).

A skill file holds the skill's state (any skill: its pytree leaves), the learner's PRNG
key, and the specs that rebuild the same learner (task, skill and search by registry name
and config, the learner config), so that a loaded skill predicts bit for bit the same
PS(τ) and can go on learning. Loading never unpickles: arrays are checked against the
shapes and dtypes the rebuilt learner expects.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import tasks
from jaxps.bootstrap import (
    Learner,
    LearnerConfig,
    LearnerState,
    TaskRecord,
    build_learner,
    part_spec,
)

SKILL_FORMAT = "jaxps-skill-v2"
CHECKPOINT_FORMAT = "jaxps-checkpoint-v1"
_READ_ERRORS = (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError)


def save_history(path, history: TaskRecord, params, scratch_rollouts=None) -> None:
    """Write a batch history (fields (B, N, ...)) and the learner params to ``path``."""
    arrays = {f: np.asarray(v) for f, v in history._asdict().items()}
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    arrays.update({"param_" + jax.tree_util.keystr(k, simple=True, separator="_"): np.asarray(v)
                   for k, v in flat})
    if scratch_rollouts is not None:
        arrays["scratch_rollouts"] = np.asarray(scratch_rollouts)
    np.savez_compressed(path, **arrays)


def load_history(path) -> dict[str, np.ndarray]:
    """Read what ``save_history`` wrote, as a dict of arrays."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _leaves_matching(path, template, leaves) -> list:
    """Check arrays against a template's leaves (shape, dtype); ValueError naming the file."""
    want = jax.tree.leaves(template)
    if len(leaves) != len(want):
        raise ValueError(f"{path}: holds {len(leaves)} arrays where {len(want)} are expected")
    for leaf, w in zip(leaves, want, strict=True):
        if leaf.shape != w.shape or leaf.dtype != w.dtype:
            raise ValueError(f"{path}: incompatible array {leaf.shape} {leaf.dtype} where "
                             f"{w.shape} {w.dtype} is expected")
    return [jnp.asarray(x) for x in leaves]


def save_skill(path, learner: Learner, state: LearnerState, extra=None) -> None:
    """Save one learner's state and how to rebuild it.

    Args:
        path: file to write (``.npz``).
        learner: the Learner the state belongs to.
        state: an unbatched LearnerState.
        extra: optional JSON-serialisable metadata (e.g. the experiment's name).
    """
    meta = {
        "format": SKILL_FORMAT,
        "task": {"name": learner.task.name, **learner.task.config},
        "skill": part_spec(learner.skill),
        "search": part_spec(learner.search),
        "learner_config": learner.config._asdict(),
        "num_params": learner.task.num_params,
        "task_dim": learner.task.task_dim,
        "extra": extra or {},
    }
    arrays = {f"skill_{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(state.ps))}
    np.savez(path, meta=np.asarray(json.dumps(meta)),
             key_data=np.asarray(jax.random.key_data(state.key)), **arrays)


def _read_skill_file(path: Path) -> tuple[dict, dict]:
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files}
    except _READ_ERRORS as err:
        raise ValueError(f"{path}: cannot read skill file ({type(err).__name__}: {err})") from None
    if not isinstance(meta, dict) or meta.get("format") != SKILL_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: not a {SKILL_FORMAT} file (format {found!r})")
    return meta, arrays


def load_skill(path, task=None) -> tuple[Learner, LearnerState, dict]:
    """Load a skill written by ``save_skill``.

    Args:
        path: the ``.npz`` file.
        task: the Task to rebuild the learner with; default: the registered task named
            in the file (a user's own, unregistered task must be passed).

    Returns:
        (learner, state, metadata).

    Raises:
        ValueError: the file is missing, corrupt, of another format, or does not fit.
    """
    path = Path(path)
    meta, arrays = _read_skill_file(path)
    try:
        if task is None:
            task = tasks.make(**meta["task"])
        if (task.num_params, task.task_dim) != (meta["num_params"], meta["task_dim"]):
            raise ValueError(f"skill has F={meta['num_params']}, E={meta['task_dim']} but the "
                             f"task has F={task.num_params}, E={task.task_dim}")
        learner = build_learner(task, LearnerConfig(**meta["learner_config"]), meta["skill"],
                                meta["search"])
        key = jax.random.wrap_key_data(jnp.asarray(arrays["key_data"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: cannot rebuild the learner ({type(err).__name__}: {err})"
                         ) from None
    skill = learner.skill
    template = jax.eval_shape(skill.init, jax.random.key(0), skill.default_params)
    n = len(jax.tree.leaves(template))
    leaves = [arrays.get(f"skill_{i}") for i in range(n)]
    if any(x is None for x in leaves):
        raise ValueError(f"{path}: skill file lacks arrays of the {skill.name} skill")
    ps = jax.tree.unflatten(jax.tree.structure(template), _leaves_matching(path, template, leaves))
    return learner, LearnerState(ps, key), meta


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
    except (*_READ_ERRORS, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({err})") from None
    if header["meta"] != meta:
        raise ValueError(f"{path}: checkpoint is of another run: {header['meta']} != {meta}")
    key_template = template._replace(key=jax.eval_shape(jax.random.key_data, template.key))
    state = jax.tree.unflatten(jax.tree.structure(key_template),
                               _leaves_matching(path, key_template, leaves))
    state = state._replace(key=jax.random.wrap_key_data(state.key))
    return int(header["tasks_done"]), state, history
