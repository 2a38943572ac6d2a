"""Rollouts outside JAX: a host (Python/NumPy) function called ONCE per batch of rollouts.

``host_map`` wraps a NumPy function in ``jax.pure_callback`` with a batched
``vmap_method``: under any nesting of ``vmap`` (learners × population, a vmapped
``while_loop``) the function receives every row of the batch in one call, so the task loop
stays one jitted ``lax.scan`` and a simulator (MuJoCo's C engine, PyBullet, a robot behind
ROS) sees one batch per generation instead of one call per rollout.

``from_callback`` turns a batched NumPy reward into a Task the learner runs unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.tasks.base import RolloutInfo, Task, make_task, returned_array

RETURNS = ("rewards (R,) or a tuple (rewards (R,), errors (R,), successes (R,)) of NumPy "
           "arrays: real rewards and errors, bool successes")


def host_rollouts(out, n: int, reward_threshold: float):
    """What a host ``fn`` returned for R = ``n`` rows, checked: (rewards, errors, successes)
    as NumPy (float32, float32, bool), each (R,); TypeError/ValueError naming ``fn``."""
    if isinstance(out, tuple):
        if len(out) != 3:
            raise TypeError(f"fn must return {RETURNS}; it returned a tuple of {len(out)}")
        reward, error, success = out
    else:
        reward, error, success = out, None, None
    reward = returned_array("fn", "rewards", reward, (n,), False, RETURNS, xp=np)
    if error is None:
        error, success = -reward, reward >= reward_threshold
    error = returned_array("fn", "errors", error, (n,), False, RETURNS, xp=np)
    success = returned_array("fn", "successes", success, (n,), True, RETURNS, xp=np)
    return reward.astype(np.float32), error.astype(np.float32), success


def _live_rows(fn: Callable, rows: list, out_shapes) -> tuple:
    """``fn`` on the rows whose first argument is finite; a row with NaN or ±inf there is
    not due (a search that has stopped, a start that is not tried: the learner masks them
    so) and is not passed on: its outputs are NaN (False, 0 for bool and integer ones)."""
    live = np.all(np.isfinite(rows[0].reshape(rows[0].shape[0], -1)), axis=1)
    if live.all():
        return fn(*rows)
    outs = [np.full((live.size, *s.shape), np.nan if np.issubdtype(s.dtype, np.inexact)
                    else 0, s.dtype) for s in out_shapes]
    if live.any():
        for out, part in zip(outs, fn(*[r[live] for r in rows]), strict=True):
            out[live] = np.asarray(part, out.dtype)
    return tuple(outs)


def host_map(fn: Callable, out_shapes, args, core_ndims):
    """Call ``fn`` on all rows of ``args`` at once, from inside jit/vmap (but those whose
    first argument is not finite: ``_live_rows``).

    Args:
        fn: NumPy function ``fn(*rows) -> tuple of arrays``; each row array has a leading
            axis R (all rows of the batch) followed by the argument's core shape, and each
            output a leading axis R followed by its core shape in ``out_shapes``.
        out_shapes: tuple of ``jax.ShapeDtypeStruct``, the core (per-row) output shapes.
        args: the JAX arguments, each of shape (*batch, *core).
        core_ndims: number of core dimensions of each argument.

    Returns:
        The outputs, each of shape (*batch, *core) of its ``out_shapes`` entry.
    """

    def leading(xs):
        return np.broadcast_shapes(*[x.shape[:x.ndim - c] for x, c in zip(xs, core_ndims,
                                                                             strict=True)])

    def host(*xs):
        lead = leading(xs)
        rows = [np.broadcast_to(x, lead + x.shape[x.ndim - c:]).reshape(
            (-1,) + x.shape[x.ndim - c:]) for x, c in zip(xs, core_ndims, strict=True)]
        outs = _live_rows(fn, rows, out_shapes)
        return tuple(np.asarray(o, s.dtype).reshape(lead + s.shape)
                     for o, s in zip(outs, out_shapes, strict=True))

    lead = leading(args)  # the unbatched leading shape, as traced
    shapes = tuple(jax.ShapeDtypeStruct(lead + s.shape, s.dtype) for s in out_shapes)
    return jax.pure_callback(host, shapes, *args, vmap_method="expand_dims")


def from_callback(name: str, fn: Callable, task_low, task_high, theta_home,
                  reward_threshold: float, sigma0: float, **kwargs) -> Task:
    """A Task whose rollouts run in a Python/NumPy function of a whole batch.

    Args:
        name: identifier.
        fn: ``fn(thetas (R, F), taus (R, E)) -> rewards (R,)`` or ``(rewards, errors,
            successes)``, NumPy in and out (real rewards and errors, bool successes; with
            bare rewards, errors = −rewards and successes = rewards >= r_th); row r is θ_r on
            task τ_r. One call receives every rollout of a generation, for every learner of
            a vmapped batch. ``from_callback`` calls it once itself, on two rows (home θ at
            the middle of the task box), and checks what it returns; at run time a wrong
            return raises inside the callback (a ``JaxRuntimeError`` quoting the message).
        task_low, task_high, theta_home, reward_threshold, sigma0, **kwargs: as for
            ``make_task`` (samplers, simulate, config, outcome; these are JAX functions,
            traced with the learner: a NumPy ``outcome`` needs ``host_map`` like ``fn``).

    Returns:
        Task; its ``rollout_reward`` works under ``jit`` and ``vmap`` like any other.

    Raises:
        TypeError, ValueError: bad arguments, or ``fn`` returns the wrong shape or type.
    """
    threshold = validation.finite_float("reward_threshold", reward_threshold)
    if not callable(fn):
        raise TypeError(f"fn of task {name!r} must be callable, got {type(fn).__name__}")

    def rows(thetas, taus):
        return host_rollouts(fn(thetas, taus), thetas.shape[0], threshold)

    def batch_reward(thetas, tau):
        n = thetas.shape[0]
        shapes = (jax.ShapeDtypeStruct((), jnp.float32), jax.ShapeDtypeStruct((), jnp.float32),
                  jax.ShapeDtypeStruct((), jnp.bool_))
        taus = jnp.broadcast_to(tau, (n, tau.shape[0]))
        reward, error, success = host_map(rows, shapes, (thetas, taus), (1, 1))
        return reward, RolloutInfo(error, success)

    task = make_task(name, task_low, task_high, theta_home, threshold, sigma0,
                     batch_reward=batch_reward, **kwargs)
    home = np.asarray(task.theta_home)  # the probe: one call of fn on 2 rows, on the host
    mid = np.asarray((task.task_low + task.task_high) / 2)
    rows(np.stack([home, home]), np.stack([mid, mid]))
    return task
