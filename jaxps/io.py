"""Saving and loading: run histories, learned skills and checkpoints (``.npz`` + JSON).

A skill file holds the skill's state (any skill: its pytree leaves), the learner's PRNG
key, and the specs that rebuild the same learner (task, skill and search by registry name
and config, the plan's stages with their options, the learner config), so that a loaded
skill predicts bit for bit the same PS(τ) and can go on learning. Loading never
unpickles: arrays are checked against the shapes and dtypes the rebuilt learner expects,
and their values (``check_finite``).

A skill file and a checkpoint record what they belong to: the task's identity
(``task_identity``: name, sizes, bounds of τ, home θ by its SHA-256, σ₀, r_th, config,
subspace, outcome) and, for a checkpoint, the whole learner's (``learner_identity``: the
task's, skill, search, plan with every stage's options, sizes). A file loads only into a
task and learner whose identity is the recorded one, also where a registry's name now
builds another task; anything else is a ValueError naming each difference. What a task's
reward computes is not recorded: two tasks alike in everything above but their reward
are not told apart. Files of the formats before these records (``jaxps-skill-v3``,
``jaxps-checkpoint-v3``) are refused by name.

Only regular files are read or written over: a FIFO, device, directory or socket is
refused before it is opened (``regular_file``), and a symlink or special file at the
destination of a write is refused rather than replaced (``writable``). Writes go through
a locked temporary file beside the destination; temporaries a killed writer left behind
are removed by the next write into the folder (``remove_stale_temporaries``).
"""

from __future__ import annotations

import fcntl
import hashlib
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

from jaxps import tasks, validation
from jaxps.learner import (
    Learner,
    LearnerConfig,
    LearnerState,
    TaskRecord,
    build_learner,
    make_params,
    part_spec,
)
from jaxps.stages import Stage, stage_spec
from jaxps.tasks.base import Task

SKILL_FORMAT = "jaxps-skill-v4"
CHECKPOINT_FORMAT = "jaxps-checkpoint-v4"
# Formats that record no task or learner identity: refused by name, never guessed at.
UNIDENTIFIED_FORMATS = ("jaxps-skill-v3", "jaxps-checkpoint-v3")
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


def remove_stale_temporaries(folder: Path, now: float | None = None,
                             min_age: float = STALE_SECONDS) -> list[Path]:
    """Remove the temporaries of ``write_atomically`` in ``folder`` that no writer holds:
    regular files named like its temporaries, unchanged for ``min_age`` seconds (0: any,
    for a folder whose writers are known to be gone, e.g. under its run's lock) and not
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
                    or now - info.st_mtime < min_age):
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


def _width_hint(got, want) -> str:
    """A hint where two dtypes differ only in width: a file of the other x64 mode."""
    got, want = np.dtype(got), np.dtype(want)
    if got.kind == want.kind and {got.itemsize, want.itemsize} == {4, 8}:
        return (" (the file was written with 64-bit JAX on and is read with it off, or the "
                "other way: read it in the x64 mode it was written in, JAX_ENABLE_X64)")
    return ""


def _leaves_matching(path, template, leaves) -> list:
    """Check arrays against a template's leaves (shape, dtype); ValueError naming the file."""
    want = jax.tree.leaves(template)
    if len(leaves) != len(want):
        raise ValueError(f"{path}: holds {len(leaves)} arrays where {len(want)} are expected")
    for leaf, w in zip(leaves, want, strict=True):
        if leaf.shape != w.shape or leaf.dtype != w.dtype:
            raise ValueError(f"{path}: incompatible checkpoint or skill: array {leaf.shape} "
                             f"{leaf.dtype} where {w.shape} {w.dtype} is expected"
                             f"{_width_hint(leaf.dtype, w.dtype)}")
    return [jnp.asarray(x) for x in leaves]


def _json_default(value):
    """NumPy and JAX scalars and arrays as the Python numbers and lists JSON holds."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    raise TypeError(f"{type(value).__name__} {value!r:.60} is not JSON data")


def jsonable(value):
    """``value`` as the JSON data of a file's header: tuples as lists, NumPy scalars and
    arrays as Python numbers and lists; TypeError for what JSON cannot hold."""
    return json.loads(json.dumps(value, default=_json_default))


def _sha256(array) -> str:
    """SHA-256 of an array's shape, dtype and bytes."""
    arr = np.ascontiguousarray(np.asarray(array))
    digest = hashlib.sha256(f"{arr.shape}{arr.dtype}".encode())
    digest.update(arr.tobytes())
    return digest.hexdigest()


def _shortest(array) -> list[float]:
    """An array's values as the shortest decimals that give them back in its dtype."""
    return [float(str(v)) for v in np.asarray(array).ravel()]


# Task settings that choose how a rollout is computed, not what: MuJoCo's C engine and
# MJX agree to µm, whatever the C engine's thread count, so a skill learned on one loads
# into the other.
SIMULATOR_SETTINGS = ("backend", "threads")


def task_identity(task: Task) -> dict:
    """What defines ``task``, as JSON data: name, F, E, the bounds of τ, home θ (SHA-256),
    σ₀, r_th, config (less ``SIMULATOR_SETTINGS``), subspace and whether it has an outcome
    (the module doc)."""
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task (jaxps.tasks), got {type(task).__name__} "
                        f"{task!r:.60}")
    return jsonable({
        "name": task.name, "num_params": task.num_params, "task_dim": task.task_dim,
        "task_low": _shortest(task.task_low), "task_high": _shortest(task.task_high),
        "theta_home_sha256": _sha256(task.theta_home), "sigma0": float(task.sigma0),
        "reward_threshold": float(task.reward_threshold),
        "config": {k: v for k, v in task.config.items() if k not in SIMULATOR_SETTINGS},
        "subspace": None if task.subspace is None else list(task.subspace),
        "outcome": task.outcome is not None})


def _simulator_free(identity):
    """A recorded task identity without ``SIMULATOR_SETTINGS`` in its config."""
    if not isinstance(identity, dict) or not isinstance(identity.get("config"), dict):
        return identity
    config = {k: v for k, v in identity["config"].items() if k not in SIMULATOR_SETTINGS}
    return {**identity, "config": config}


def learner_spec(learner: Learner) -> dict:
    """The specs that rebuild ``learner`` (JSON data): task, skill, search, plan (every
    stage's options), config."""
    return jsonable({"task": {"name": learner.task.name, **learner.task.config},
                     "skill": part_spec(learner.skill), "search": part_spec(learner.search),
                     "plan": [stage_spec(stage) for stage in learner.plan],
                     "learner_config": learner.config._asdict()})


def learner_identity(learner: Learner) -> dict:
    """What defines ``learner``, as JSON data: its task's identity (``task_identity``), its
    skill, search and plan by their specs, its config."""
    spec = learner_spec(learner)
    return {**spec, "task": task_identity(learner.task)}


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 70 else text[:67] + "..."


def differences(saved, here, where: str = "") -> list[str]:
    """Where two JSON records differ, one phrase each ("plan[1] 'search'.give_up_window: 80
    in the file, 40 here"); [] where they are equal."""
    if isinstance(saved, dict) and isinstance(here, dict):
        found = []
        for key in sorted(set(saved) | set(here), key=lambda k: (k != "name", str(k))):
            at = f"{where}.{key}" if where else str(key)
            if key not in here:
                found.append(f"{at}: {_short(saved[key])} in the file, absent here")
            elif key not in saved:
                found.append(f"{at}: absent in the file, {_short(here[key])} here")
            else:
                found += differences(saved[key], here[key], at)
        return found
    if (isinstance(saved, list) and isinstance(here, list) and len(saved) == len(here)
            and any(isinstance(x, dict) for x in saved)):
        found = []
        for i, (a, b) in enumerate(zip(saved, here, strict=True)):
            name = a.get("name") if isinstance(a, dict) else None
            found += differences(a, b, f"{where}[{i}]" + (f" {name!r}" if name else ""))
        return found
    if isinstance(saved, list) and isinstance(here, list) and len(saved) != len(here) and all(
            isinstance(x, dict) for x in saved + here):
        saved, here = [x.get("name") for x in saved], [x.get("name") for x in here]
        return [f"{where}: {_short(saved)} in the file, {_short(here)} here"]
    return [] if saved == here else [f"{where}: {_short(saved)} in the file, {_short(here)} here"]


def _check_same(path, what: str, saved, here) -> None:
    """ValueError naming every difference of two identity records."""
    found = differences(saved, here)
    if found:
        more = f"; and {len(found) - 4} more" if len(found) > 4 else ""
        raise ValueError(f"{path}: the file is of another {what}: " + "; ".join(found[:4])
                         + more)


def _checked_learner(learner) -> Learner:
    if not isinstance(learner, Learner):
        raise TypeError(f"learner must be a Learner (from make_learner), got "
                        f"{type(learner).__name__} {learner!r:.60}")
    return learner


def _state_leaves(state) -> list:
    """A LearnerState's leaves, its key as key data; TypeError for anything else."""
    if not isinstance(state, LearnerState):
        raise TypeError(f"state must be a LearnerState (from learner.init or run), got "
                        f"{type(state).__name__}")
    return jax.tree.leaves(state._replace(key=jax.random.key_data(state.key)))


def state_batch(learner: Learner, state) -> int | None:
    """How many learners ``state`` holds: None for one learner's state (the shapes of
    ``learner.init``'s), B for a batch (every leaf with a leading axis B, as
    ``jax.vmap(learner.init)`` makes); ValueError naming the first leaf that fits neither."""
    want = jax.eval_shape(learner.init, jax.random.key(0), make_params(learner))
    want = jax.tree.leaves(want._replace(key=jax.eval_shape(jax.random.key_data, want.key)))
    leaves = _state_leaves(state)
    if len(leaves) != len(want):
        raise ValueError(f"state has {len(leaves)} arrays where this learner's has "
                         f"{len(want)} (another learner's state)")
    shapes = [(tuple(np.shape(x)), tuple(w.shape)) for x, w in zip(leaves, want, strict=True)]
    if all(got == w for got, w in shapes):
        return None
    batched = [len(got) == len(w) + 1 and got[1:] == w for got, w in shapes]
    sizes = {got[0] for (got, _), b in zip(shapes, batched, strict=True) if b}
    if all(batched) and len(sizes) == 1:
        return sizes.pop()
    if all(batched):
        raise ValueError(f"state's arrays have leading axes of sizes {sorted(sizes)}: not one "
                         "batch of learners")
    misfits = [j for j, ((got, w), b) in enumerate(zip(shapes, batched, strict=True))
               if got != w and not b]
    if not misfits:
        raise ValueError(f"state does not fit this learner: it is partly batched (its array "
                         f"{batched.index(False)} is one learner's, array "
                         f"{batched.index(True)} a batch's)")
    got, w = shapes[misfits[0]]
    i = misfits[0]
    raise ValueError(f"state does not fit this learner: its array {i} has shape {got} where "
                     f"{w} (one learner) or (B, *{w}) (a batch) is expected")


def save_skill(path, learner: Learner, state: LearnerState, extra=None) -> None:
    """Save one learner's state, how to rebuild it and the identity of its task.

    Args:
        path: file to write (``.npz``).
        learner: the Learner the state belongs to.
        state: one learner's LearnerState (a batch of them is refused: save one,
            ``jax.tree.map(lambda x: x[i], states)``).
        extra: optional JSON-serialisable metadata (e.g. the experiment's name).

    Raises:
        TypeError, ValueError: a state that is not one of this learner's, or ``extra`` that
            JSON cannot hold.
    """
    learner = _checked_learner(learner)
    batch = state_batch(learner, state)
    if batch is not None:
        raise ValueError(f"save_skill: state is a batch of {batch} learners' states "
                         "(vmapped); save one learner's, jax.tree.map(lambda x: x[i], state)")
    meta = {"format": SKILL_FORMAT, **learner_spec(learner),
            "task_identity": task_identity(learner.task),
            "num_params": learner.task.num_params, "task_dim": learner.task.task_dim,
            "extra": _header_data("extra", extra or {})}
    arrays = {f"state_{i}": x for i, x in enumerate(_flatten_state(state))}
    write_atomically(path, lambda f: np.savez(f, meta=np.asarray(json.dumps(meta)), **arrays))


def _header_data(name: str, value):
    """``value`` as JSON data (``jsonable``), else TypeError naming it."""
    try:
        return jsonable(value)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be JSON data (dicts, lists, numbers, strings): "
                        f"{err}") from None


def _check_format(path, header: dict, want: str, kind: str) -> None:
    """The header's format is ``want``; an older format of this module is named as one."""
    got = header.get("format")
    if got in UNIDENTIFIED_FORMATS:
        raise ValueError(f"{path}: a {got} file, which records no task or learner identity, "
                         f"is not read; write the {kind} again with this jaxps ({want})")
    if got != want:
        raise ValueError(f"{path}: not a {want} file (format {got!r:.80})")


def _read_skill_file(path: Path) -> tuple[dict, dict]:
    meta, arrays = read_archive(path, "meta", "skill file")
    _check_format(path, meta, SKILL_FORMAT, "skill")
    return meta, arrays


def _check_load_arguments(task, plan) -> None:
    """``task`` a Task or None, ``plan`` a sequence of Stage or None; else TypeError."""
    if task is not None and not isinstance(task, Task):
        hint = (f" (for the registered task, jaxps.tasks.make({task!r}), or leave task out "
                "to rebuild the file's)" if isinstance(task, str) else "")
        raise TypeError(f"load_skill: task must be a Task or None, got "
                        f"{type(task).__name__} {task!r:.60}{hint}")
    if plan is not None and (isinstance(plan, (Stage, str, dict)) or not all(
            isinstance(s, Stage) for s in plan)):
        raise TypeError(f"load_skill: plan must be a tuple of Stage (jaxps.stages) or None, "
                        f"got {plan!r:.80}")


def load_skill(path, task=None, plan=None) -> tuple[Learner, LearnerState, dict]:
    """Load a skill written by ``save_skill``.

    Args:
        path: the ``.npz`` file.
        task: the Task to rebuild the learner with; default: the registered task named
            in the file (a user's own, unregistered task must be passed). Either way its
            identity (``task_identity``) must be the file's.
        plan: the stages to rebuild it with, named and with options as in the file;
            default: the registered stages named in the file (a stage of a user's own
            that is not registered, ``jaxps.stages.register``, must be passed).

    Returns:
        (learner, state, metadata).

    Raises:
        TypeError: ``task`` or ``plan`` of the wrong type.
        ValueError: the file is missing, corrupt, of another format, or does not fit: a
            task or plan other than the file's is named with each difference.
    """
    path = Path(path)
    _check_load_arguments(task, plan)
    meta, arrays = _read_skill_file(path)
    try:
        for field in ("num_params", "task_dim"):
            if isinstance(meta.get(field), bool) or not isinstance(meta.get(field), int):
                raise ValueError(f"{field} must be an integer, got {meta.get(field)!r}")
        if not isinstance(meta.get("task_identity"), dict):
            raise ValueError("the file records no task identity")
        rebuilt = task is None
        if rebuilt:
            task = tasks.make(**meta["task"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: cannot rebuild the learner ({type(err).__name__}: {err})"
                         ) from None
    if (task.num_params, task.task_dim) != (meta["num_params"], meta["task_dim"]):
        raise ValueError(f"{path}: skill has F={meta['num_params']}, E={meta['task_dim']} but "
                         f"the task has F={task.num_params}, E={task.task_dim}")
    whose = (f"task than the one the registry now builds as {task.name!r}" if rebuilt
             else "task than the one passed")
    _check_same(path, whose, _simulator_free(meta["task_identity"]), task_identity(task))
    if plan is not None:
        _check_same(path, "plan than the one passed", {"plan": meta.get("plan")},
                    {"plan": jsonable([stage_spec(s) for s in plan])})
    try:
        learner = build_learner(task, meta["skill"], meta["search"],
                                meta["plan"] if plan is None else tuple(plan),
                                LearnerConfig(**meta["learner_config"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: cannot rebuild the learner ({type(err).__name__}: {err})"
                         ) from None
    _check_same(path, "skill or search than the registries now build",
                {k: meta[k] for k in ("skill", "search")},
                {k: v for k, v in learner_spec(learner).items() if k in ("skill", "search")})
    template = jax.eval_shape(learner.init, jax.random.key(0), make_params(learner))
    return learner, _state_from(path, arrays, template), meta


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


def _x64() -> bool:
    """Whether JAX computes in 64 bits now (``jax.enable_x64``)."""
    return validation.default_float() == np.float64


def save_checkpoint(path, learner: Learner, tasks_done: int, state: LearnerState,
                    history: TaskRecord, meta: dict) -> None:
    """Atomically write a run's progress: tasks done, batched state, history so far.

    Args:
        path: file to write (``.npz``).
        learner: the Learner the run's states belong to; its identity
            (``learner_identity``) and the x64 mode are recorded.
        tasks_done: the tasks the history holds.
        state: the batch's LearnerState (leading axis B, as ``run_batch`` gives it).
        history: TaskRecord with fields (B, tasks_done, ...).
        meta: JSON data that identifies the run (experiment, setting, seeds);
            ``load_checkpoint`` refuses a checkpoint whose meta differs.
    """
    learner = _checked_learner(learner)
    tasks_done = validation.positive_int("tasks_done", tasks_done)
    batch = state_batch(learner, state)
    if batch is None:
        raise ValueError("save_checkpoint: state is one learner's; a checkpoint holds a "
                         "batch's (leading axis B, as run_batch gives it)")
    if not isinstance(history, TaskRecord) or np.shape(history.rollouts)[:2] != (batch,
                                                                                 tasks_done):
        got = (np.shape(history.rollouts) if isinstance(history, TaskRecord)
               else type(history).__name__)
        raise ValueError(f"save_checkpoint: history must be a TaskRecord with fields "
                         f"(B, tasks_done, ...) = ({batch}, {tasks_done}, ...), got {got}")
    arrays = {f"state_{i}": x for i, x in enumerate(_flatten_state(state))}
    arrays.update({f"history_{f}": np.asarray(v) for f, v in history._asdict().items()})
    header = {"format": CHECKPOINT_FORMAT, "tasks_done": tasks_done,
              "meta": _header_data("meta", meta), "learner": learner_identity(learner),
              "x64": _x64()}
    write_atomically(path, lambda f: np.savez(f, header=np.asarray(json.dumps(header)), **arrays))


def read_checkpoint_header(path) -> dict:
    """The header of a checkpoint (format, tasks_done, meta, learner, x64), read before
    anything is built."""
    path = Path(path)
    if not os.path.lexists(path):  # anything else there is refused by read_archive
        raise ValueError(f"no checkpoint to resume from at {path}")
    header, _ = read_archive(path, "header", "checkpoint")
    _check_format(path, header, CHECKPOINT_FORMAT, "checkpoint")
    if not isinstance(header.get("meta"), dict) or not isinstance(header.get("learner"), dict):
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} file (no meta or learner record)")
    return header


def _check_history(path, history: dict, record, tasks_done: int) -> TaskRecord:
    """History arrays (B, tasks_done, ...) of the record's dtypes, no NaN."""
    fields = {}
    for name, want in record._asdict().items():
        arr = history.get(f"history_{name}")
        shape = (want.shape[0], tasks_done) + want.shape[1:]
        if arr is None or arr.shape != shape or arr.dtype != want.dtype:
            got = None if arr is None else (arr.shape, str(arr.dtype))
            hint = "" if arr is None else _width_hint(arr.dtype, want.dtype)
            raise ValueError(f"{path}: history {name} is {got}, expected {shape} "
                             f"{want.dtype}{hint}")
        if np.issubdtype(arr.dtype, np.floating) and np.any(np.isnan(arr)):
            raise ValueError(f"{path}: history {name} holds NaN")
        fields[name] = arr
    return TaskRecord(**fields)


def load_checkpoint(path, learner: Learner, batch, meta: dict):
    """Read a checkpoint written by ``save_checkpoint`` for this learner and batch.

    Every field is checked before anything is returned: the x64 mode, the learner's
    identity (``learner_identity``: task, skill, search, plan with its options, sizes),
    the run's (``meta``), tasks done (a multiple of ``meta["chunk"]`` if given, at most
    the batch's tasks), the state's arrays (shapes, dtypes, no NaN) and the history's
    ((B, tasks done, ...)).

    Returns:
        (tasks_done, batched state, history as NumPy).

    Raises:
        ValueError: missing, corrupt or incompatible checkpoint, naming what differs
            (never a silent restart).
    """
    learner = _checked_learner(learner)
    header = read_checkpoint_header(path)
    if header.get("x64") is not _x64():
        modes = {True: "on", False: "off"}
        written = modes.get(header.get("x64"), "in a mode it does not record")
        raise ValueError(f"{path}: the checkpoint was written with 64-bit JAX (x64) "
                         f"{written}, and x64 is {modes[_x64()]} now: resume it in the x64 "
                         "mode it was written in (JAX_ENABLE_X64)")
    _check_same(path, "learner", header["learner"], learner_identity(learner))
    found = differences(header["meta"], _header_data("meta", meta))
    if found:
        raise ValueError(f"{path}: checkpoint is of another run: " + "; ".join(found))
    _, arrays = read_archive(path, "header", "checkpoint")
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


REFERENCE_FORMAT = "jaxps-reference-v2"  # v2: n_rollouts counts home's start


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
    _check_reference_values(path, fields)
    return done, fields


def _check_reference_values(path, fields: dict) -> None:
    """A reference's results as a search makes them: counts are non-negative integers,
    rollouts at least the generations, θ finite, rewards and objectives not NaN (−inf is
    a search that found nothing finite); else ValueError naming the file and field."""
    def bad(field, why):
        return ValueError(f"{path}: reference file whose {field} {why}")

    for field in ("n_rollouts", "n_generations"):
        v = fields.get(field)
        if v is None or v.dtype.kind not in "iu" or np.any(v < 0):
            raise bad(field, "are not non-negative integers")
    if np.any(fields["n_rollouts"] < fields["n_generations"]):
        raise bad("n_rollouts", "are fewer than its generations")
    for field, finite in (("theta", True), ("reward", False), ("objective", False),
                          ("best_reward_history", False)):
        v = fields.get(field)
        if v is None:
            continue
        if v.dtype.kind != "f":
            raise bad(field, "are not floats")
        if finite and not np.all(np.isfinite(v)):
            raise bad(field, "are not finite")
        if np.any(np.isnan(v)):
            raise bad(field, "are NaN")
    if "solved" in fields and fields["solved"].dtype != bool:
        raise bad("solved", "is not boolean")
