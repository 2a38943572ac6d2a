"""Saving and loading: run histories, learned skills and checkpoints (``.npz`` + JSON).

A skill file holds the skill's state (any skill: its pytree leaves), the learner's PRNG
key, and the specs that rebuild the same learner (task, skill and search by registry name
and config, the learner config), so that a loaded skill predicts bit for bit the same
PS(τ) and can go on learning. Loading never unpickles: arrays are checked against the
shapes and dtypes the rebuilt learner expects, and their values (``check_finite``).

Only regular files are read or written over: a FIFO, device, directory or socket is
refused before it is opened (``regular_file``), and a symlink or special file at the
destination of a write is refused rather than replaced (``writable``). Writes go through
a locked temporary file beside the destination; temporaries a killed writer left behind
are removed by the next write into the folder (``remove_stale_temporaries``).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import stat
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import tasks
from jaxps.learner import (
    Learner,
    LearnerConfig,
    LearnerState,
    TaskRecord,
    build_learner,
    make_params,
    part_spec,
)
from jaxps.stages import stage_spec

SKILL_FORMAT = "jaxps-skill-v3"
CHECKPOINT_FORMAT = "jaxps-checkpoint-v3"
HISTORY_FORMAT = "jaxps-history-v1"
STALE_SECONDS = 60.0  # a temporary untouched this long, and not locked, is a dead writer's
TEMPORARY = re.compile(r"\..+\.[a-z0-9_]{8}\.tmp")  # what write_atomically's mkstemp makes
MAX_ARRAY_BYTES = 1 << 29  # 512 MiB: far above any skill or checkpoint of this project
MAX_HEADER_CHARS = 1 << 16
# Whatever a damaged or crafted archive makes numpy, zipfile or json raise.
_READ_ERRORS = (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile,
                zlib.error, NotImplementedError, RuntimeError, RecursionError, MemoryError,
                OverflowError)


def file_kind(mode: int) -> str:
    """What an ``st_mode`` is, in words ("regular file", "symlink", "FIFO", ...)."""
    kinds = ((stat.S_ISREG, "regular file"), (stat.S_ISLNK, "symlink"),
             (stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket"),
             (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"))
    return next((name for test, name in kinds if test(mode)), "special file")


def writable(path: Path) -> Path:
    """``path`` if it is absent or a regular file (not a symlink): what ``write_atomically``
    may replace; else ValueError naming it and what it is."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return path
    if not stat.S_ISREG(mode):
        raise ValueError(f"{path}: refusing to write over a {file_kind(mode)}: only a regular "
                         "file (or a new name) is replaced")
    return path


def remove_stale_temporaries(folder: Path, now: float | None = None) -> list[Path]:
    """Remove the temporaries of ``write_atomically`` in ``folder`` that no writer holds:
    regular files named like its temporaries, unchanged for ``STALE_SECONDS`` and not
    locked (a live writer holds an ``flock`` on its own). Returns the paths removed."""
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed  # a folder that cannot be listed: the write itself will tell
    for entry in entries:
        try:
            info = entry.stat(follow_symlinks=False)
            if (not TEMPORARY.fullmatch(entry.name) or not stat.S_ISREG(info.st_mode)
                    or now - info.st_mtime < STALE_SECONDS):
                continue
            fd = os.open(entry.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            continue  # gone, or not ours to open
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            same = os.fstat(fd).st_ino == os.lstat(entry.path).st_ino
            if same:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            pass  # locked by a live writer, or removed meanwhile
        finally:
            os.close(fd)
    return removed


def write_atomically(path, write) -> None:
    """``write(file object)`` into a unique temporary file beside ``path``, then rename it:
    a reader sees the old file or the new one, never a part; concurrent writers never share
    a temporary file. ``path`` must be absent or a regular file (``writable``); the
    temporary is locked while it is written, and stale ones are removed first
    (``remove_stale_temporaries``)."""
    path = writable(Path(path))
    remove_stale_temporaries(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            fcntl.flock(fd, fcntl.LOCK_EX)  # held until closed, after the rename
            write(f)
            f.flush()
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file is for everyone
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def regular_file(path: Path, kind: str):
    """``path`` opened for reading (binary) if it is a regular file (a symlink to one is
    fine); a FIFO, device, directory or socket is refused before it is opened, so that
    nothing blocks or reads without end. ValueError naming the file and ``kind``."""
    try:
        before = os.stat(path)
    except OSError as err:
        raise ValueError(f"{path}: cannot read {kind} ({type(err).__name__}: {err})") from None
    if not stat.S_ISREG(before.st_mode):
        raise ValueError(f"{path}: not a {kind}: a {file_kind(before.st_mode)} is not read")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # never waits, should it change
    except OSError as err:
        raise ValueError(f"{path}: cannot read {kind} ({type(err).__name__}: {err})") from None
    now = os.fstat(fd)
    if not stat.S_ISREG(now.st_mode) or now.st_ino != before.st_ino:
        os.close(fd)
        raise ValueError(f"{path}: not a {kind}: it changed while it was opened")
    return os.fdopen(fd, "rb")


def check_finite(path, what: str, arrays, allow_nan: bool = False) -> None:
    """Refuse NaN and ±inf (only ±inf with ``allow_nan``) in the float arrays of a file.

    Args:
        path: the file (named in the error).
        what: what the arrays are, e.g. "learner state".
        arrays: a dict of arrays by name, or a sequence (named by index).
        allow_nan: NaN is a legitimate value of these arrays.

    Raises:
        ValueError: naming the file, the array and how many NaN, +inf and -inf it holds.
    """
    items = arrays.items() if isinstance(arrays, dict) else enumerate(arrays)
    for name, arr in items:
        arr = np.asarray(arr)
        if not np.issubdtype(arr.dtype, np.inexact):
            continue
        counts = {"NaN": 0 if allow_nan else int(np.sum(np.isnan(arr))),
                  "+inf": int(np.sum(np.isposinf(arr))), "-inf": int(np.sum(np.isneginf(arr)))}
        if any(counts.values()):
            held = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
            raise ValueError(f"{path}: {what} array {name} holds {held} (of {arr.size} values)")


def read_archive(path, header_key: str | None, kind: str) -> tuple[dict, dict[str, np.ndarray]]:
    """Read an ``.npz`` written by this module: (its JSON header, its arrays).

    Never unpickles; only a regular file is opened (``regular_file``); every array's
    declared size is checked (``MAX_ARRAY_BYTES``) before anything is allocated, and the
    JSON header's length (``MAX_HEADER_CHARS``). Any damage is one ValueError naming the
    file and the ``kind`` of file expected.
    """
    path = Path(path)
    with regular_file(path, kind) as f:
        try:
            _check_members(f)
            f.seek(0)
            with np.load(f, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            text = "{}" if header_key is None else str(arrays.pop(header_key))
            if len(text) > MAX_HEADER_CHARS:
                raise ValueError(f"header of {len(text)} characters")
            header = json.loads(text)
        except _READ_ERRORS as err:
            raise ValueError(f"{path}: cannot read {kind} ({type(err).__name__}: {err})"
                             ) from None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: not a {kind} (header is {type(header).__name__})")
    return header, arrays


def _check_members(f) -> None:
    """Every member of the zip ``f`` has a matching CRC and declares a plain array of at
    most ``MAX_ARRAY_BYTES`` (read from its header, before anything is allocated)."""
    with zipfile.ZipFile(f) as zf:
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


def save_history(path, history: TaskRecord, params, scratch_rollouts=None) -> None:
    """Write a batch history (fields (B, N, ...)) and the learner params to ``path``, with
    the format tag ``HISTORY_FORMAT`` (array ``format``)."""
    arrays = {f: np.asarray(v) for f, v in history._asdict().items()}
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    arrays.update({"param_" + jax.tree_util.keystr(k, simple=True, separator="_"): np.asarray(v)
                   for k, v in flat})
    if scratch_rollouts is not None:
        arrays["scratch_rollouts"] = np.asarray(scratch_rollouts)
    arrays["format"] = np.asarray(HISTORY_FORMAT)
    write_atomically(path, lambda f: np.savez_compressed(f, **arrays))


def load_history(path) -> dict[str, np.ndarray]:
    """Read what ``save_history`` wrote, as a dict of arrays (checked like every archive;
    the ``format`` tag is checked and left out).

    A file without the tag is read only if every array in it is one ``save_history``
    writes (TaskRecord fields, ``param_*``, ``scratch_rollouts``) and ``rollouts`` is
    among them; anything else (a skill file, a checkpoint) is a ValueError naming it.
    """
    arrays = read_archive(path, None, "history file")[1]
    tag = arrays.pop("format", None)
    if tag is not None:
        if tag.shape != () or tag.dtype.kind != "U" or str(tag) != HISTORY_FORMAT:
            raise ValueError(f"{path}: not a {HISTORY_FORMAT} file (format {tag!r:.80})")
        return arrays
    for key, kind, reader in (("meta", "skill file", "load_skill"),
                              ("header", "checkpoint", "load_checkpoint")):
        if key in arrays:
            raise ValueError(f"{path}: not a history file but a {kind} (read it with {reader})")
    known = set(TaskRecord._fields) | {"scratch_rollouts"}
    foreign = sorted(k for k in arrays if k not in known and not k.startswith("param_"))
    if foreign or "rollouts" not in arrays:
        raise ValueError(f"{path}: not a history file (no format tag, and arrays "
                         f"{foreign or sorted(arrays)} that save_history does not write)")
    return arrays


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


def learner_spec(learner: Learner) -> dict:
    """The specs that rebuild ``learner`` (JSON-able): task, skill, search, plan, config."""
    return {"task": {"name": learner.task.name, **learner.task.config},
            "skill": part_spec(learner.skill), "search": part_spec(learner.search),
            "plan": [stage_spec(stage) for stage in learner.plan],
            "learner_config": learner.config._asdict()}


def save_skill(path, learner: Learner, state: LearnerState, extra=None) -> None:
    """Save one learner's state and how to rebuild it.

    Args:
        path: file to write (``.npz``).
        learner: the Learner the state belongs to.
        state: an unbatched LearnerState.
        extra: optional JSON-serialisable metadata (e.g. the experiment's name).
    """
    meta = {"format": SKILL_FORMAT, **learner_spec(learner),
            "num_params": learner.task.num_params, "task_dim": learner.task.task_dim,
            "extra": extra or {}}
    arrays = {f"state_{i}": x for i, x in enumerate(_flatten_state(state))}
    write_atomically(path, lambda f: np.savez(f, meta=np.asarray(json.dumps(meta)), **arrays))


def _read_skill_file(path: Path) -> tuple[dict, dict]:
    meta, arrays = read_archive(path, "meta", "skill file")
    if meta.get("format") != SKILL_FORMAT:
        raise ValueError(f"{path}: not a {SKILL_FORMAT} file (format {meta.get('format')!r})")
    return meta, arrays


def load_skill(path, task=None, plan=None) -> tuple[Learner, LearnerState, dict]:
    """Load a skill written by ``save_skill``.

    Args:
        path: the ``.npz`` file.
        task: the Task to rebuild the learner with; default: the registered task named
            in the file (a user's own, unregistered task must be passed).
        plan: the stages to rebuild it with, named as in the file; default: the
            registered stages named in the file (a stage of a user's own that is not
            registered, ``jaxps.stages.register``, must be passed).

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
        plan = meta["plan"] if plan is None else _same_stages(tuple(plan), meta["plan"])
        learner = build_learner(task, meta["skill"], meta["search"], plan,
                                LearnerConfig(**meta["learner_config"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: cannot rebuild the learner ({type(err).__name__}: {err})"
                         ) from None
    template = jax.eval_shape(learner.init, jax.random.key(0), make_params(learner))
    return learner, _state_from(path, arrays, template), meta


def _same_stages(plan: tuple, specs: list) -> tuple:
    """``plan`` if its stages are named as the file's ``specs``; else ValueError."""
    names, saved = [getattr(s, "name", s) for s in plan], [s.get("name") for s in specs]
    if names != saved:
        raise ValueError(f"the plan's stages {names} are not the file's {saved}")
    return plan


def _state_from(path, arrays: dict, template: LearnerState) -> LearnerState:
    """The state whose leaves are ``arrays["state_{i}"]``, checked against ``template``'s
    (shapes, dtypes) and for NaN/±inf (``check_finite``); the key travels as its key
    data."""
    key_template = template._replace(key=jax.eval_shape(jax.random.key_data, template.key))
    leaves = [arrays.get(f"state_{i}") for i in range(len(jax.tree.leaves(key_template)))]
    if any(x is None for x in leaves) or len(arrays) != len(leaves):
        raise ValueError(f"{path}: holds {len(arrays)} state arrays where "
                         f"{len(leaves)} are expected (another learner's)")
    leaves = _leaves_matching(path, key_template, leaves)
    check_finite(path, "learner state", {f"state_{i}": x for i, x in enumerate(leaves)})
    state = jax.tree.unflatten(jax.tree.structure(key_template), leaves)
    return state._replace(key=jax.random.wrap_key_data(state.key))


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
    if not os.path.lexists(path):  # anything else there is refused by read_archive
        raise ValueError(f"no checkpoint to resume from at {path}")
    header, _ = read_archive(path, "header", "checkpoint")
    if header.get("format") != CHECKPOINT_FORMAT or not isinstance(header.get("meta"), dict):
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file")
    return header


def _check_history(path, history: dict, record, tasks_done: int) -> TaskRecord:
    """History arrays (B, tasks_done, ...) of the record's dtypes, no NaN."""
    fields = {}
    for name, want in record._asdict().items():
        arr = history.get(f"history_{name}")
        shape = (want.shape[0], tasks_done) + want.shape[1:]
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
    states = {k: v for k, v in arrays.items() if k.startswith("state_")}
    state = _state_from(path, states, template)
    record = jax.eval_shape(jax.vmap(learner.step), state, batch.taus[:, 0], batch.eval_taus,
                            batch.params)[1]
    return done, state, _check_history(path, arrays, record, done)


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
