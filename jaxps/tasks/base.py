"""The task protocol, and ``make_task``, which turns the reward of ONE θ into a Task.

A task family fixes the task space (bounds of τ), the policy space (θ of size F, a home
θ and a natural exploration scale σ₀) and how a batch of policies is scored on one task.
A user writes the reward of one θ for one τ; ``make_task`` vmaps it over the batch, maps
NaN/±inf rewards to −inf (the worst) and checks shapes at the boundary. Simulators that
want the whole batch at once (MJX, MuJoCo's C engine, a Python callback) pass
``batch_reward`` instead.

``make_task`` probes the user's functions once before it returns: the reward is traced
with ``jax.eval_shape`` on a batch of two θ (nothing runs) and what it returns must have
the documented shapes and dtypes (a real reward and error, a bool success); each sampler
is called once for 2 tasks, which must be (2, E) and finite. A wrong return is a
TypeError or ValueError naming the function and saying what it must return. The probe
cannot see values that only occur at run time: a sampler that returns NaN for some keys
only, or a reward that is NaN for some θ (those rollouts count as failed, reward −inf).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation

RETURNS = {
    "reward": "a real scalar reward () or a tuple (reward (), (error (), success ())) of a "
              "real reward and error and a bool success",
    "batch_reward": "a tuple (reward (N,), RolloutInfo(error (N,), success (N,))) of a real "
                    "reward and error and a bool success",
}


class RolloutInfo(NamedTuple):
    """Per-rollout diagnostics returned next to the reward; each field (N,)."""

    error: jax.Array  # task error, e.g. final end-effector distance in metres
    success: jax.Array  # bool, the task's own success test


class Task(NamedTuple):
    """A family of tasks τ and the policies θ that solve them.

    Attributes:
        name: short identifier (the registry name for built-in families).
        task_low, task_high: (E,) declared bounds of τ (the ELM scales τ from them).
        theta_home: (F,) the home policy (search start without a skill; PS offset).
        sigma0: the task's exploration scale: default initial step size of a search.
        reward_threshold: r_th; a search stops, and a result is consolidated, at reward >= r_th.
        rollout_reward: (thetas (N, F), tau (E,)) -> (reward (N,), RolloutInfo).
            All N rollouts in one call; non-finite rollouts give reward -inf.
        sample_train: (key, n) -> (n, E) training tasks.
        sample_eval: (key, n) -> (n, E) held-out tasks.
        simulate: optional (theta (F,)) -> a trace of one rollout (for plots).
        config: JSON-able keyword arguments that rebuild the task with
            ``jaxps.tasks.make(name, **config)`` (empty for a user's own task).
        outcome: optional (theta (F,)) -> τ′ (E,), the task a rollout of θ achieves (for
            hindsight labels, ``jaxps.stages.hindsight_label``): the task it serves best,
            R(θ; τ′) ≥ R(θ; τ) for every τ (planar arm: the hand's position; reaching:
            the hand's final (y, z)).
        subspace: optional indices of the parameters of θ that set where a policy ends
            up (reaching: the DMP's goal offsets), which a subspace search tries first
            (``jaxps.stages.subspace_search``).
        one_call_site: the rollout is a large program to compile (a simulator inside XLA:
            MJX), so a chunk of tasks calls it from one place: the held-out evaluation
            rides in the next task's PS-check generation (``jaxps.stages.loop.HeldOut``),
            which widens every generation to max(Nλ, 1 + M) rows. False: the evaluation
            is a call of its own (cheaper where the simulator skips NaN rows or a row costs little
            to compile but something to compute).
    """

    name: str
    task_low: jax.Array
    task_high: jax.Array
    theta_home: jax.Array
    sigma0: float
    reward_threshold: float
    rollout_reward: Callable[[jax.Array, jax.Array], tuple[jax.Array, RolloutInfo]]
    sample_train: Callable[[jax.Array, int], jax.Array]
    sample_eval: Callable[[jax.Array, int], jax.Array]
    simulate: Callable | None = None
    config: dict = {}
    outcome: Callable | None = None
    subspace: tuple[int, ...] | None = None
    one_call_site: bool = False

    @property
    def task_dim(self) -> int:
        return int(self.task_low.shape[0])

    @property
    def num_params(self) -> int:
        return int(self.theta_home.shape[0])


def uniform_box_sampler(low, high) -> Callable[[jax.Array, int], jax.Array]:
    """Sampler of n tasks uniformly in the box [low, high]: (key, n) -> (n, E)."""
    low = jnp.asarray(low, jnp.float32)
    high = jnp.asarray(high, jnp.float32)

    def sample(key: jax.Array, n: int) -> jax.Array:
        return jax.random.uniform(key, (n, low.shape[0]), jnp.float32, low, high)

    return sample


def finite_or_worst(reward: jax.Array) -> jax.Array:
    """Map NaN / ±inf rewards to -inf, the worst reward."""
    return jnp.where(jnp.isfinite(reward), reward, -jnp.inf)


def returned_array(arg: str, field: str, value, shape: tuple[int, ...], boolean: bool,
                   returns: str, xp=jnp):
    """``value`` (the ``field`` of what the user's function ``arg`` returned) as an ``xp``
    array (``jnp``, or ``np`` on the host) of ``shape``, bool if ``boolean`` else real
    (floating or integer); else a TypeError/ValueError naming ``arg`` and ``returns``."""
    def wrong_type():
        got = (f"a {type(value).__name__} of {len(value)}" if isinstance(value, (list, tuple))
               else f"{type(value).__name__} {value!r:.80}")
        return TypeError(f"{arg} must return {returns}; its {field} is {got}")

    if value is None or isinstance(value, (str, bytes, list, tuple, dict)):
        raise wrong_type()
    try:
        value = value if isinstance(value, jax.ShapeDtypeStruct) else xp.asarray(value)
    except (TypeError, ValueError):
        raise wrong_type() from None
    dtype = np.dtype(value.dtype)
    if not (dtype.kind == "b" if boolean else dtype.kind in "fiu"):
        raise TypeError(f"{arg} must return {returns}; its {field} is of dtype {dtype}")
    if value.shape != shape:
        raise ValueError(f"{arg} must return {returns}; its {field} has shape {value.shape}, "
                         f"not {shape}")
    return value


def _one_rollout(out, reward_threshold) -> tuple[jax.Array, RolloutInfo]:
    """(reward (), RolloutInfo of () fields) from what a reward of one θ returned."""
    if isinstance(out, tuple):
        if len(out) != 2 or not isinstance(out[1], tuple) or len(out[1]) != 2:
            parts = ", ".join(type(x).__name__ for x in out)
            raise TypeError(f"reward must return {RETURNS['reward']}; it returned a tuple "
                            f"({parts})")
        reward, (error, success) = out
    else:
        reward, error, success = out, None, None
    reward = returned_array("reward", "reward", reward, (), False, RETURNS["reward"])
    if error is None:
        return reward, RolloutInfo(error=-reward, success=reward >= reward_threshold)
    error = returned_array("reward", "error", error, (), False, RETURNS["reward"])
    success = returned_array("reward", "success", success, (), True, RETURNS["reward"])
    return reward, RolloutInfo(error, success)


def _batch_rollouts(out, n: int) -> tuple[jax.Array, RolloutInfo]:
    """What a batch reward of N rollouts returned, checked: (reward (N,), RolloutInfo)."""
    returns = RETURNS["batch_reward"]
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], RolloutInfo)):
        parts = (f" ({', '.join(type(x).__name__ for x in out)})"
                 if isinstance(out, tuple) else "")
        raise TypeError(f"batch_reward must return {returns}; it returned a "
                        f"{type(out).__name__}{parts}")
    reward = returned_array("batch_reward", "reward", out[0], (n,), False, returns)
    error = returned_array("batch_reward", "error", out[1].error, (n,), False, returns)
    success = returned_array("batch_reward", "success", out[1].success, (n,), True, returns)
    return reward, RolloutInfo(error, success)


def _per_theta(reward_fn, reward_threshold):
    """Batch a reward of one θ: (θ (F,), τ) -> reward () or (reward (), (error, success))."""

    def one(theta, tau):
        return _one_rollout(reward_fn(theta, tau), reward_threshold)

    def batch(thetas, tau):
        return jax.vmap(one, in_axes=(0, None))(thetas, tau)

    return batch


def checked_batch_reward(batch_reward, num_params: int, task_dim: int):
    """Wrap a batched reward with shape checks and the non-finite → worst rule."""

    def rollout_reward(thetas, tau):
        thetas, tau = jnp.asarray(thetas), jnp.asarray(tau)
        if thetas.ndim != 2 or thetas.shape[1] != num_params:
            raise ValueError(f"thetas must have shape (N, {num_params}), got {thetas.shape}")
        if tau.shape != (task_dim,):
            raise ValueError(f"tau must have shape ({task_dim},), got {tau.shape}")
        reward, info = _batch_rollouts(batch_reward(thetas, tau), thetas.shape[0])
        reward = finite_or_worst(reward)
        error = jnp.where(jnp.isfinite(info.error), info.error, jnp.inf)
        return reward, RolloutInfo(error, info.success & jnp.isfinite(reward))

    return rollout_reward


def check_sampler(name: str, sampler, task_dim: int) -> None:
    """Call ``sampler(key, 2)`` once: it must return (2, E) real, finite tasks (tasks
    outside the declared bounds are allowed: skills extrapolate there)."""
    if not callable(sampler):
        raise TypeError(f"{name} must be callable (key, n) -> (n, E), got "
                        f"{type(sampler).__name__}")
    out = sampler(jax.random.key(0), 2)
    arr = returned_array(name, "output", out, (2, task_dim), False,
                         f"(n, E) = (n, {task_dim}) real tasks for (key, n)", xp=np)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must return finite tasks; for (key(0), 2) it returned {arr}")


def probe(task: Task) -> Task:
    """Check once, on the host, what the task's functions return (module docstring): the
    rollout reward and the outcome by ``jax.eval_shape`` on two home θ, the samplers by a
    call for two tasks. Returns ``task``; raises TypeError/ValueError naming the function."""
    f, e = task.num_params, task.task_dim
    thetas = jax.ShapeDtypeStruct((2, f), task.theta_home.dtype)
    tau = jax.ShapeDtypeStruct((e,), task.task_low.dtype)
    jax.eval_shape(task.rollout_reward, thetas, tau)
    check_sampler("sample_train", task.sample_train, e)
    if task.sample_eval is not task.sample_train:
        check_sampler("sample_eval", task.sample_eval, e)
    if task.outcome is not None:
        if not callable(task.outcome):
            raise TypeError(f"outcome must be callable, got {type(task.outcome).__name__}")
        theta = jax.ShapeDtypeStruct((f,), task.theta_home.dtype)
        returned_array("outcome", "output", jax.eval_shape(task.outcome, theta), (e,), False,
                       f"the task τ′ (E,) = ({e},) that θ (F,) achieves")
    return task


def make_task(name: str, task_low, task_high, theta_home, reward_threshold: float,
              sigma0: float, reward: Callable | None = None,
              batch_reward: Callable | None = None, sample_train: Callable | None = None,
              sample_eval: Callable | None = None, simulate: Callable | None = None,
              config: dict[str, Any] | None = None, outcome: Callable | None = None,
              subspace=None, one_call_site: bool = False) -> Task:
    """Build a Task from the reward of one θ (or a batched reward).

    Args:
        name: identifier.
        task_low, task_high: (E,) bounds of τ, low < high.
        theta_home: (F,) home policy.
        reward_threshold: r_th.
        sigma0: exploration scale (default initial step size of searches), > 0.
        reward: (theta (F,), tau (E,)) -> reward () or (reward (), (error (), success ()));
            with a bare reward, error = −reward and success = reward >= r_th. Vmapped here.
        batch_reward: instead of ``reward``: (thetas (N, F), tau (E,)) -> (reward (N,),
            RolloutInfo), for simulators that take the whole batch.
        sample_train, sample_eval: (key, n) -> (n, E); default uniform in the bounds.
        simulate: optional (theta (F,)) -> trace of one rollout.
        config: keyword arguments that rebuild a registered task.
        outcome: optional (theta (F,)) -> τ′ (E,), the task θ achieves (``Task.outcome``).
        subspace: optional distinct indices into θ (``Task.subspace``).
        one_call_site: the rollout is a large program to compile (``Task.one_call_site``).

    Returns:
        Task whose ``rollout_reward`` checks shapes and maps non-finite rewards to −inf;
        TypeError/ValueError for a bad argument or a function whose ``probe`` (one trace
        of the reward, one call of each sampler) returns the wrong shape or type.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"task name must be a non-empty string, got {name!r}")
    low, high = validation.bounds(f"{name} task bounds", task_low, task_high)
    home = validation.real_array("theta_home", theta_home)
    if home.ndim != 1 or home.size == 0:
        raise ValueError(f"theta_home must be a non-empty 1-D array, got shape {home.shape}")
    threshold = validation.finite_float("reward_threshold", reward_threshold)
    sigma0 = validation.positive_float("sigma0", sigma0)
    if (reward is None) == (batch_reward is None):
        raise ValueError("give exactly one of reward (one θ) and batch_reward (a batch)")
    for arg, fn, returns in (("reward", reward, "(theta (F,), tau (E,)) -> reward"),
                             ("batch_reward", batch_reward,
                              "(thetas (N, F), tau (E,)) -> (reward, RolloutInfo)"),
                             ("simulate", simulate, "(theta (F,)) -> a trace")):
        if fn is not None and not callable(fn):
            raise TypeError(f"{arg} must be a function {returns}, got {type(fn).__name__} "
                            f"{fn!r:.60}")
    batched = batch_reward if reward is None else _per_theta(reward, threshold)
    sampler = uniform_box_sampler(low, high)
    return probe(Task(
        name=name, task_low=jnp.asarray(low, jnp.float32),
        task_high=jnp.asarray(high, jnp.float32), theta_home=jnp.asarray(home, jnp.float32),
        sigma0=sigma0, reward_threshold=threshold,
        rollout_reward=checked_batch_reward(batched, home.size, low.size),
        sample_train=sample_train or sampler, sample_eval=sample_eval or sample_train or sampler,
        simulate=simulate, config=dict(config or {}), outcome=outcome,
        subspace=None if subspace is None else validation.indices(
            "subspace", subspace, home.size), one_call_site=bool(one_call_site)))
