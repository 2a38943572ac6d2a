"""Saving and loading: run histories, learned skills and checkpoints (``.npz`` + JSON).

A skill file holds the skill's state (any skill: its pytree leaves), the learner's PRNG
key, and the specs that rebuild the same learner (task, skill and search by registry name
and config, the learner config), so that a loaded skill predicts bit for bit the same
PS(τ) and can go on learning. Loading never unpickles: arrays are checked against the
shapes and dtypes the rebuilt learner expects.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import zipfile
import zlib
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
    config_data,
    make_params,
    part_spec,
)

SKILL_FORMAT = "jaxps-skill-v2"
CHECKPOINT_FORMAT = "jaxps-checkpoint-v2"
MAX_ARRAY_BYTES = 1 << 29  # 512 MiB: far above any skill or checkpoint of this project
MAX_HEADER_CHARS = 1 << 16
# Whatever a damaged or crafted archive makes numpy, zipfile or json raise.
_READ_ERRORS = (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile,
                zlib.error, NotImplementedError, RuntimeError, RecursionError, MemoryError,
                OverflowError)


def write_atomically(path, write) -> None:
    """``write(file object)`` into a unique temporary file beside ``path``, then rename it:
    a reader sees the old file or the new one, never a part; concurrent writers never share
    a temporary file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file is for everyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_archive(path, header_key: str | None, kind: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Read an ``.npz`` written by this module: (its JSON header, its arrays).

    Never unpickles; every array's declared size is checked (``MAX_ARRAY_BYTES``) before
    anything is allocated, and the JSON header's length (``MAX_HEADER_CHARS``). Any damage
    is one ValueError naming the file and the ``kind`` of file expected.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            damaged = zf.testzip()  # reads every member once: its CRC must match
            if damaged is not None:
                raise ValueError(f"member {damaged} is damaged (CRC)")
            for info in zf.infolist():
                with zf.open(info) as fp:
                    version = np.lib.format.read_magic(fp)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(fp)
                if dtype.hasobject or math.prod(shape) * dtype.itemsize > MAX_ARRAY_BYTES:
                    raise ValueError(f"array {info.filename} declares {shape} {dtype}")
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        text = "{}" if header_key is None else str(arrays.pop(header_key))
        if len(text) > MAX_HEADER_CHARS:
            raise ValueError(f"header of {len(text)} characters")
        header = json.loads(text)
    except _READ_ERRORS as err:
        raise ValueError(f"{path}: cannot read {kind} ({type(err).__name__}: {err})") from None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: not a {kind} (header is {type(header).__name__})")
    return header, arrays


def save_history(path, history: TaskRecord, params, scratch_rollouts=None) -> None:
    """Write a batch history (fields (B, N, ...)) and the learner params to ``path``."""
    arrays = {f: np.asarray(v) for f, v in history._asdict().items()}
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    arrays.update({"param_" + jax.tree_util.keystr(k, simple=True, separator="_"): np.asarray(v)
                   for k, v in flat})
    if scratch_rollouts is not None:
        arrays["scratch_rollouts"] = np.asarray(scratch_rollouts)
    write_atomically(path, lambda f: np.savez_compressed(f, **arrays))


def load_history(path) -> dict[str, np.ndarray]:
    """Read what ``save_history`` wrote, as a dict of arrays (checked like every archive)."""
    return read_archive(path, None, "history file")[1]


def _leaves_matching(path, template, leaves) -> list:
    """Check arrays against a template's leaves (shape, dtype); ValueError naming the file."""
    want = jax.tree.leaves(template)
    if len(leaves) != len(want):
        raise ValueError(f"{path}: holds {len(leaves)} arrays where {len(want)} are expected")
    for leaf, w in zip(leaves, want, strict=True):
        if leaf.shape != w.shape or leaf.dtype != w.dtype:
            raise ValueError(f"{path}: incompatible checkpoint or skill: array {leaf.shape} "
                             f"{leaf.dtype} where {w.shape} {w.dtype} is expected")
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
        "learner_config": config_data(learner.config),  # unset newer options left out
        "num_params": learner.task.num_params,
        "task_dim": learner.task.task_dim,
        "extra": extra or {},
    }
    arrays = {f"skill_{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(state.ps))}
    arrays.update({f"stats_{i}": np.asarray(x) for i, x in enumerate(state.stats)})
    for prefix in ("memory", "shape"):  # None (no arrays) where the option is off
        arrays.update({f"{prefix}_{i}": np.asarray(x)
                       for i, x in enumerate(jax.tree.leaves(getattr(state, prefix)))})
    arrays["key_data"] = np.asarray(jax.random.key_data(state.key))
    write_atomically(path, lambda f: np.savez(f, meta=np.asarray(json.dumps(meta)), **arrays))


def _read_skill_file(path: Path) -> tuple[dict, dict]:
    meta, arrays = read_archive(path, "meta", "skill file")
    if meta.get("format") != SKILL_FORMAT:
        raise ValueError(f"{path}: not a {SKILL_FORMAT} file (format {meta.get('format')!r})")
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
        for field in ("num_params", "task_dim"):
            if isinstance(meta.get(field), bool) or not isinstance(meta.get(field), int):
                raise ValueError(f"{field} must be an integer, got {meta.get(field)!r}")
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
    template = jax.eval_shape(learner.init, jax.random.key(0), make_params(learner))
    parts = []
    for prefix, part in (("skill", template.ps), ("stats", template.stats),
                         ("memory", template.memory), ("shape", template.shape)):
        n = len(jax.tree.leaves(part))
        leaves = [arrays.get(f"{prefix}_{i}") for i in range(n)]
        if any(x is None for x in leaves):
            raise ValueError(f"{path}: skill file lacks the {prefix} arrays of this learner")
        parts.append(jax.tree.unflatten(jax.tree.structure(part),
                                        _leaves_matching(path, part, leaves)))
    return learner, LearnerState(parts[0], key, parts[1], parts[2], parts[3]), meta


def _flatten_state(state: LearnerState) -> list[np.ndarray]:
    state = state._replace(key=jax.random.key_data(state.key))
    return [np.asarray(x) for x in jax.tree.leaves(state)]


def save_checkpoint(path, tasks_done: int, state: LearnerState, history: TaskRecord,
                    meta: dict) -> None:
    """Atomically write a run's progress: tasks done, batched state, history so far.

    ``meta`` identifies the run (experiment, setting, seeds); ``load_checkpoint`` refuses
    a checkpoint whose meta differs.
    """
    arrays = {f"state_{i}": x for i, x in enumerate(_flatten_state(state))}
    arrays.update({f"history_{f}": np.asarray(v) for f, v in history._asdict().items()})
    header = {"format": CHECKPOINT_FORMAT, "tasks_done": int(tasks_done), "meta": meta}
    write_atomically(path, lambda f: np.savez(f, header=np.asarray(json.dumps(header)), **arrays))


def read_checkpoint_header(path) -> dict:
    """The header of a checkpoint (format, tasks_done, meta), read before anything is built."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no checkpoint to resume from at {path}")
    header, _ = read_archive(path, "header", "checkpoint")
    if header.get("format") != CHECKPOINT_FORMAT or not isinstance(header.get("meta"), dict):
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file")
    return header


# TaskRecord fields newer than the checkpoint format, and the learner option that makes
# them nonzero: a checkpoint without one, of a run without the option, reads zeros
ADDED_HISTORY = {"subspace_rollouts": "subspace_generations",
                 "fallback_rollouts": "fallback_window", "retry_rollouts": "retry_from_home"}


def _check_history(path, history: dict, record, tasks_done: int, config) -> TaskRecord:
    """History arrays (B, tasks_done, ...) of the record's dtypes, no NaN."""
    fields = {}
    for name, want in record._asdict().items():
        arr = history.get(f"history_{name}")
        shape = (want.shape[0], tasks_done) + want.shape[1:]
        if arr is None and name in ADDED_HISTORY:
            if getattr(config, ADDED_HISTORY[name]):
                raise ValueError(f"{path}: the checkpoint predates TaskRecord.{name}, which "
                                 f"this run's {ADDED_HISTORY[name]} fills: start the run "
                                 f"afresh (another --out, or without --resume)")
            arr = np.zeros(shape, want.dtype)
        if arr is None or arr.shape != shape or arr.dtype != want.dtype:
            got = None if arr is None else (arr.shape, str(arr.dtype))
            raise ValueError(f"{path}: history {name} is {got}, expected {shape} {want.dtype}")
        if np.issubdtype(arr.dtype, np.floating) and np.any(np.isnan(arr)):
            raise ValueError(f"{path}: history {name} holds NaN")
        fields[name] = arr
    return TaskRecord(**fields)


def load_checkpoint(path, learner: Learner, batch, meta: dict):
    """Read a checkpoint written by ``save_checkpoint`` for this learner and batch.

    Every field is checked before anything is returned: the identity (``meta``), tasks
    done (a multiple of ``meta["chunk"]`` if given, at most the batch's tasks), the state's
    arrays (shapes, dtypes, no NaN) and the history's ((B, tasks done, ...)).

    Returns:
        (tasks_done, batched state, history as NumPy).

    Raises:
        ValueError: missing, corrupt or incompatible checkpoint (never a silent restart).
    """
    header = read_checkpoint_header(path)
    _, arrays = read_archive(path, "header", "checkpoint")
    if header["meta"] != meta:
        raise ValueError(f"{path}: checkpoint is of another run: {header['meta']} != {meta}")
    done, n_tasks, chunk = header.get("tasks_done"), batch.taus.shape[1], meta.get("chunk", 1)
    if (isinstance(done, bool) or not isinstance(done, int) or not 0 < done <= n_tasks
            or done % chunk):
        raise ValueError(f"{path}: tasks_done {done!r} is not a multiple of {chunk} in "
                         f"[1, {n_tasks}]")
    template = jax.eval_shape(jax.vmap(learner.init), batch.keys, batch.params)
    key_template = template._replace(key=jax.eval_shape(jax.random.key_data, template.key))
    leaves = [arrays.get(f"state_{i}") for i in range(len(jax.tree.leaves(key_template)))]
    if any(x is None for x in leaves):
        raise ValueError(f"{path}: incompatible checkpoint (state arrays missing)")
    leaves = _leaves_matching(path, key_template, leaves)
    if any(jnp.issubdtype(x.dtype, jnp.floating) and bool(jnp.any(jnp.isnan(x))) for x in leaves):
        raise ValueError(f"{path}: the learner state holds NaN")
    state = jax.tree.unflatten(jax.tree.structure(key_template), leaves)
    state = state._replace(key=jax.random.wrap_key_data(state.key))
    record = jax.eval_shape(jax.vmap(learner.step), state, batch.taus[:, 0], batch.eval_taus,
                            batch.params)[1]
    return done, state, _check_history(path, arrays, record, done, learner.config)


REFERENCE_FORMAT = "jaxps-reference-v1"


def save_reference(path, tasks_done: int, result, identity: dict) -> None:
    """Atomically write the reference's progress: tasks done and its results so far (a
    NamedTuple of arrays with fields (S, tasks done, ...)), under its ``identity``."""
    arrays = {f"result_{f}": np.asarray(v) for f, v in result._asdict().items()}
    header = {"format": REFERENCE_FORMAT, "tasks_done": int(tasks_done), "identity": identity}
    write_atomically(path, lambda f: np.savez(f, header=np.asarray(json.dumps(header)), **arrays))


def load_reference(path, identity: dict, n_tasks: int) -> tuple[int, dict] | None:
    """(tasks done, the results' arrays by field) of a reference file written by
    ``save_reference`` under the same ``identity``; None where there is none, or one of
    another identity (a cache: the caller runs the reference afresh).

    Raises:
        ValueError: a damaged file, or arrays that do not fit their header.
    """
    path = Path(path)
    if not path.is_file():
        return None
    header, arrays = read_archive(path, "header", "reference file")
    if header.get("format") != REFERENCE_FORMAT or header.get("identity") != identity:
        return None
    done = header.get("tasks_done")
    fields = {k[len("result_"):]: v for k, v in arrays.items() if k.startswith("result_")}
    if (isinstance(done, bool) or not isinstance(done, int) or not 0 < done <= n_tasks
            or not fields or any(v.ndim < 2 or v.shape[1] != done for v in fields.values())
            or len({v.shape[0] for v in fields.values()}) != 1):
        raise ValueError(f"{path}: reference file whose arrays do not fit its "
                         f"{done!r} tasks done")
    return done, fields
