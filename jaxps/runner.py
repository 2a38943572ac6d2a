"""Run a batch of learners (seeds × conditions) as one vmapped, jitted computation.

The task loop is a ``lax.scan``; it is cut into chunks of ``chunk_size`` tasks so that
the host can print progress (and save checkpoints) between chunks without a host
callback inside the compiled loop. Every chunk has the same shape, so it compiles once;
a chunked run gives the same history as one scan over all tasks.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxps import validation
from jaxps.learner import (
    Learner,
    LearnerParams,
    LearnerState,
    TaskRecord,
    sample_tasks,
    scratch,
    scratch_tasks,
)
from jaxps.search import SearchResult


class Batch(NamedTuple):
    """Inputs of a batch of B learners; leading axis B everywhere."""

    keys: jax.Array  # (B,) learner keys (ELM init, CMA-ES sampling)
    taus: jax.Array  # (B, N, E) training tasks
    eval_taus: jax.Array  # (B, M, E) held-out tasks
    params: LearnerParams  # fields (B,)


def tile_params(params, n_seeds: int):
    """Per-condition params (fields (C,) or ()) for every learner of a batch (fields
    (n_seeds·C,)), in ``make_batch``'s order: learner b = (seed b // C, condition b % C)."""
    return jax.tree.map(lambda p: jnp.tile(jnp.atleast_1d(p), n_seeds), params)


def make_batch(learner: Learner, seed: int, n_seeds: int, params: LearnerParams) -> Batch:
    """Seeds × conditions: learner b = (seed s, condition c), B = n_seeds * C.

    ``params`` fields have shape (C,) (or ()); all conditions of one seed share its task
    sequence, so conditions are compared on the same tasks.
    """
    n_seeds = validation.positive_int("n_seeds", n_seeds, maximum=validation.MAX_LEARNERS)
    seed = validation.positive_int("seed", seed, minimum=0, maximum=2**31 - 1)
    if not isinstance(params, LearnerParams):
        raise TypeError(f"params must be LearnerParams (from make_params), got "
                        f"{type(params).__name__}")
    params = jax.tree.map(jnp.atleast_1d, params)
    n_cond = params.alpha.shape[0]
    shapes = {tuple(p.shape) for p in jax.tree.leaves(params)}
    if shapes != {(n_cond,)} or n_cond == 0:
        raise ValueError(f"params must hold one or more conditions, every field of one shape "
                         f"(C,) (or ()), got shapes {sorted(shapes)}")
    root = jax.random.key(seed)
    seed_keys = jax.random.split(root, n_seeds)
    task_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(seed_keys)
    taus, eval_taus = jax.vmap(lambda k: sample_tasks(learner, k))(task_keys)  # (S, N/M, E)
    learner_keys = jax.vmap(
        lambda k: jax.random.split(jax.random.fold_in(k, 1), n_cond))(seed_keys)  # (S, C)

    def per_learner(x):  # (S, ...) -> (S * C, ...)
        return jnp.repeat(x, n_cond, axis=0)

    return Batch(
        keys=learner_keys.reshape(-1),
        taus=per_learner(taus),
        eval_taus=per_learner(eval_taus),
        params=tile_params(params, n_seeds),
    )


def select_devices(devices="all") -> list:
    """``"all"`` (every visible device), an int N (the first N) or a list of devices."""
    visible = jax.devices()
    if devices is None or devices == "all":
        return visible
    if isinstance(devices, (list, tuple)):
        if not devices:
            raise ValueError("devices: an empty list of devices")
        return list(devices)
    n = validation.positive_int("devices", devices, maximum=None)
    if n > len(visible):
        raise ValueError(f"devices={n} but only {len(visible)} are visible: {visible}")
    return visible[:n]


def pad_learners(tree, n_total: int):
    """Pad every leaf's leading (learner) axis to ``n_total`` with copies of learner 0."""

    def pad(x):
        n_pad = n_total - x.shape[0]
        return x if n_pad == 0 else jnp.concatenate([x, jnp.repeat(x[:1], n_pad, axis=0)])

    return jax.tree.map(pad, tree)


def learner_sharding(devices) -> NamedSharding:
    """Sharding of the leading (learner) axis over ``devices``."""
    return NamedSharding(Mesh(np.asarray(devices), ("learners",)), PartitionSpec("learners"))


def to_global(tree, sharding: NamedSharding):
    """Put host values (the same on every process) on the devices of ``sharding``.

    One process: ``jax.device_put``. Several (``jax.distributed``): each process supplies
    the shards its own devices hold (``jax.make_array_from_callback``); PRNG keys travel as
    their key data.
    """
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def one(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(one(jax.random.key_data(x)))
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(one, tree)


def to_host(tree):
    """The whole of every array on every process (a collective with several processes:
    every process must call it); one process: unchanged."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    def one(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(jnp.asarray(one(jax.random.key_data(x))))
        return multihost_utils.process_allgather(x, tiled=True)

    return jax.tree.map(one, tree)


def learners_per_device(n_real: int, n_devices: int) -> int:
    """The learners each device holds when ``n_real`` are sharded over ``n_devices``.

    XLA compiles a vmapped loop into float code that depends on the batch size (a batch
    of 1 drops the vmapped axis altogether), so while the learners are no more than the
    devices each device holds the whole batch's shape: device 0 runs the real learners
    in the single-device run's shape, the others run copies of learner 0. With more
    learners than devices each device holds ⌈B / D⌉ ≥ 2 (README, "Many devices").
    """
    return n_real if n_real <= n_devices else -(-n_real // n_devices)


def shard_batch(batch: Batch, devices) -> tuple[Batch, int]:
    """Pad the learner axis to ``learners_per_device`` × the device count and shard it
    over devices.

    Padding learners are copies of learner 0 (valid inputs, results dropped later).
    Returns (sharded batch, number of real learners).
    """
    n_real = batch.keys.shape[0]
    n_total = learners_per_device(n_real, len(devices)) * len(devices)
    return to_global(pad_learners(batch, n_total), learner_sharding(devices)), n_real


def _real(state: LearnerState, n_real: int) -> LearnerState:
    """The real learners' state, whole on every process."""
    return jax.tree.map(lambda x: x[:n_real], to_host(state))


_SCRATCH: dict[tuple, Callable] = {}


def _scratch_fn(learner: Learner, fn=scratch) -> Callable:
    """One ``fn`` (``scratch``, ``scratch_tasks``) closure per learner (so that its jit is
    reused across calls)."""
    if (learner.run_tasks, fn) not in _SCRATCH:
        _SCRATCH[learner.run_tasks, fn] = functools.partial(fn, learner)
    return _SCRATCH[learner.run_tasks, fn]


@functools.lru_cache(maxsize=32)
def _batched(fn: Callable, sharding: NamedSharding | None):
    """jit(vmap(fn)) with fixed output shardings, one per (function, sharding): a second
    ``run_batch`` of the same learner and shapes reuses the first one's compile."""
    return jax.jit(jax.vmap(fn), out_shardings=sharding)


def concat_tasks(parts: list):
    """Chunks of per-task results (fields (B, n_i, ...)) joined along the task axis."""
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *parts)


def _starting_point(learner: Learner, batch: Batch, start, sharding):
    """(tasks done, state laid out like the batch, history parts) of a new or resumed run."""
    if start is None:
        return 0, _batched(learner.init, sharding)(batch.keys, batch.params), []
    done, state, history = start
    state = pad_learners(state, batch.keys.shape[0])  # resume on a padded batch
    if sharding is not None:
        state = to_global(state, sharding)
    return done, state, [] if history is None else [history]


def run_batch(learner: Learner, batch: Batch, chunk_size: int | None = None,
              progress: Callable[[str], None] | None = print,
              on_chunk: Callable[[int, LearnerState, TaskRecord], None] | None = None,
              start: tuple[int, LearnerState, TaskRecord | None] | None = None,
              devices=None) -> tuple[LearnerState, TaskRecord, dict]:
    """Run all learners of ``batch`` over their tasks.

    Args:
        learner: from ``make_learner``.
        batch: from ``make_batch``.
        chunk_size: tasks per compiled chunk; must divide N. None: all tasks at once.
        progress: called with one line per chunk (None: silent).
        on_chunk: called after every chunk with (tasks done, state, history so far),
            e.g. to write a checkpoint.
        start: (tasks done, state, history) to resume from, as ``on_chunk`` received them.
        devices: None (default device), ``"all"``, an int N or a list: the learners are
            sharded over them (``shard_batch``), results are the real learners'. With
            several processes "all" spans every host's devices; every process calls this
            with the same batch (and ``on_chunk`` on all or none) and gets the results.

    Returns:
        (final state, history with fields (B, N, ...) as NumPy, timing dict with
        ``wall_s`` (all of it), ``compile_s`` (the chunk's compile) and ``first_chunk_s``
        (compile + first chunk)).
    """
    n_tasks = batch.taus.shape[1]
    chunk = n_tasks if chunk_size is None else validation.positive_int("chunk_size", chunk_size)
    if n_tasks % chunk:
        raise ValueError(f"chunk_size must divide the {n_tasks} training tasks, got {chunk_size}")
    _check_start(learner, batch, start, chunk)
    batch, n_real, sharding = _placed(batch, devices)
    t0 = time.perf_counter()
    done, state, parts = _starting_point(learner, batch, start, sharding)
    compiled, compile_s = _compiled_chunk(learner, batch, state, chunk, sharding, done, progress,
                                          n_real)
    first_chunk_s = None
    while done < n_tasks:
        t_chunk = time.perf_counter()
        state, record = compiled(state, batch.taus[:, done:done + chunk], batch.eval_taus,
                                 batch.params)
        parts.append(jax.tree.map(lambda x: np.asarray(x)[:n_real], to_host(record)))
        first_chunk_s = first_chunk_s or time.perf_counter() - t0
        done += chunk
        if progress is not None:
            progress(_chunk_line(parts[-1], done, n_tasks, t_chunk, t0))
        if on_chunk is not None:
            on_chunk(done, _real(state, n_real), concat_tasks(parts))
    timing = {"wall_s": time.perf_counter() - t0, "first_chunk_s": first_chunk_s,
              "compile_s": compile_s}
    return _real(state, n_real), concat_tasks(parts), timing


def _check_start(learner: Learner, batch: Batch, start, chunk: int) -> None:
    """``start`` = (tasks done, state, history) fits the batch: tasks done a multiple of
    the chunk in [0, N], the state of ``vmap(learner.init)``'s shapes and dtypes for this
    batch, the history a TaskRecord of (B, tasks done, ...) (None only before any task);
    else TypeError/ValueError naming the part of ``start``."""
    if start is None:
        return
    if not isinstance(start, (tuple, list)) or len(start) != 3:
        raise TypeError(f"start must be (tasks done, state, history) as on_chunk receives "
                        f"them, got {type(start).__name__} {start!r:.60}")
    done, state, history = start
    n_learners, n_tasks = batch.keys.shape[0], batch.taus.shape[1]
    done = validation.positive_int("start's tasks done", done, minimum=0, maximum=n_tasks)
    if done % chunk:
        raise ValueError(f"start's tasks done must be a multiple of chunk_size {chunk}, got "
                         f"{done}")
    if not isinstance(state, LearnerState):
        raise TypeError(f"start's state must be a LearnerState, got {type(state).__name__}")
    want = jax.eval_shape(jax.vmap(learner.init), batch.keys, batch.params)
    _check_like("start's state", state, want)
    if history is None:
        if done:
            raise ValueError(f"start's history is None after {done} tasks; pass the history "
                             "so far, as on_chunk receives it")
        return
    if not isinstance(history, TaskRecord) or np.shape(history.rollouts) != (n_learners, done):
        got = (np.shape(history.rollouts) if isinstance(history, TaskRecord)
               else type(history).__name__)
        raise ValueError(f"start's history must be a TaskRecord with fields (B, tasks done, "
                         f"...) = ({n_learners}, {done}, ...), got {got}")


def _check_like(name: str, state: LearnerState, want: LearnerState) -> None:
    """``state``'s arrays have ``want``'s shapes and dtypes (keys as their key data)."""
    def described(tree):
        tree = tree._replace(key=jax.eval_shape(jax.random.key_data, tree.key))
        return [(tuple(x.shape), np.dtype(x.dtype)) for x in jax.tree.leaves(tree)]

    got, expected = described(state), described(want)
    if len(got) != len(expected):
        raise ValueError(f"{name} has {len(got)} arrays where this learner's has "
                         f"{len(expected)} (another learner's state)")
    for i, (g, w) in enumerate(zip(got, expected, strict=True)):
        if g != w:
            raise ValueError(f"{name} does not fit this learner and batch: its array {i} is "
                             f"{g[0]} {g[1]} where {w[0]} {w[1]} is expected (a state of "
                             "another learner or batch)")


def _placed(batch: Batch, devices):
    """(the batch, sharded over ``devices`` where given; its real learners; the sharding or
    None)."""
    if devices is None:
        return batch, batch.keys.shape[0], None
    chosen = select_devices(devices)
    batch, n_real = shard_batch(batch, chosen)
    return batch, n_real, learner_sharding(chosen)


def _compiled_chunk(learner, batch, state, chunk, sharding, done, progress, n_real):
    """(the chunk's compiled ``run_tasks``, its compile time): fixed output shardings keep
    every chunk's inputs laid out like the first one's, so the chunk compiled ahead of
    time (to time the compile) runs for all chunks; a resumed run whose tasks are all done
    compiles nothing."""
    if done >= batch.taus.shape[1]:
        return None, 0.0
    t_compile = time.perf_counter()
    compiled = _batched(learner.run_tasks, sharding).lower(
        state, batch.taus[:, :chunk], batch.eval_taus, batch.params).compile()
    compile_s = time.perf_counter() - t_compile
    if progress is not None:
        progress(f"  compiled a chunk of {chunk} tasks for {n_real} learners in "
                 f"{compile_s:.1f} s")
    return compiled, compile_s


def _chunk_line(record, done, n_tasks, t_chunk, t0) -> str:
    """The progress line after a chunk."""
    now = time.perf_counter()
    return (f"  tasks {done:4d}/{n_tasks} | median rollouts/task "
            f"{np.median(record.rollouts):7.1f} | held-out success "
            f"{np.median(record.eval_success_rate[:, -1]):.2f} | chunk "
            f"{now - t_chunk:6.1f} s | total {now - t0:6.1f} s")


def run_scratch(learner: Learner, batch: Batch, n_conditions: int, seed: int) -> SearchResult:
    """The reference: the learner's search from home on every task of every seed, one call.

    ``batch`` from ``make_batch`` with ``n_conditions`` conditions per seed (they share the
    seed's tasks, so each seed's sequence is run once). The keys come from ``seed + 10000``,
    apart from the learners' keys. Returns a SearchResult as NumPy with fields (S, N, ...).
    """
    taus, params = _seed_rows(batch, n_conditions)
    result = _batched(_scratch_fn(learner), None)(_reference_keys(seed, taus.shape[0]), taus,
                                                  params)
    return jax.tree.map(np.asarray, result)


def run_scratch_tasks(learner: Learner, batch: Batch, n_conditions: int, seed: int,
                      start: int, stop: int) -> SearchResult:
    """``run_scratch`` on the tasks [start, stop) of every seed: the reference in chunks.

    Task i of a seed draws from the same key as in ``run_scratch`` (``scratch``'s
    ``split(seed's reference key, N)[i]``), whatever the chunks; every chunk of one size
    compiles once. Returns a SearchResult as NumPy with fields (S, stop - start, ...).
    """
    fn, args = _scratch_tasks_call(learner, batch, n_conditions, seed, start, stop)
    return jax.tree.map(np.asarray, fn(*args))


def compile_scratch_tasks(learner: Learner, batch: Batch, n_conditions: int, seed: int,
                          chunk: int) -> None:
    """Compile what ``run_scratch_tasks`` on a chunk of ``chunk`` tasks runs (its first
    call then finds the program compiled): for a thread, while the learners run."""
    fn, args = _scratch_tasks_call(learner, batch, n_conditions, seed, 0, chunk)
    fn.lower(*args).compile()


def _scratch_tasks_call(learner: Learner, batch: Batch, n_conditions: int, seed: int,
                        start: int, stop: int):
    """(the jitted ``scratch_tasks`` of every seed, its arguments for tasks [start, stop))."""
    taus, params = _seed_rows(batch, n_conditions)
    n_tasks = taus.shape[1]
    keys = jax.vmap(lambda k: jax.random.split(k, n_tasks)[start:stop])(
        _reference_keys(seed, taus.shape[0]))
    return (_batched(_scratch_fn(learner, scratch_tasks), None),
            (keys, taus[:, start:stop], params))


def _seed_rows(batch: Batch, n_conditions: int):
    """(taus (S, N, E), params (S,)) of each seed's first learner: the conditions of a seed
    share its tasks, so the reference runs each seed's sequence once."""
    def per_seed(x):
        return x[::n_conditions]

    return per_seed(batch.taus), jax.tree.map(per_seed, batch.params)


def _reference_keys(seed: int, n_seeds: int) -> jax.Array:
    """The reference's key of every seed, from ``seed + 10000`` (apart from the learners')."""
    return jax.random.split(jax.random.key(seed + 10_000), n_seeds)
