"""The task protocol, and ``make_task``, which turns the reward of ONE θ into a Task.

A task family fixes the task space (bounds of τ), the policy space (θ of size F, a home
θ and a natural exploration scale σ₀) and how a batch of policies is scored on one task.
A user writes the reward of one θ for one τ; ``make_task`` vmaps it over the batch, maps
NaN/±inf rewards to −inf (the worst) and checks shapes at the boundary. Simulators that
want the whole batch at once (MJX, MuJoCo's C engine, a Python callback) pass
``batch_reward`` instead.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation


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


def _per_theta(reward_fn, reward_threshold):
    """Batch a reward of one θ: (θ (F,), τ) -> reward () or (reward (), RolloutInfo)."""

    def one(theta, tau):
        out = reward_fn(theta, tau)
        if isinstance(out, tuple):
            reward, info = out
            return reward, RolloutInfo(*info)
        reward = jnp.asarray(out)
        return reward, RolloutInfo(error=-reward, success=reward >= reward_threshold)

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
        reward, info = batch_reward(thetas, tau)
        reward = finite_or_worst(reward)
        error = jnp.where(jnp.isfinite(info.error), info.error, jnp.inf)
        return reward, RolloutInfo(error, info.success & jnp.isfinite(reward))

    return rollout_reward


def make_task(
    name: str,
    task_low,
    task_high,
    theta_home,
    reward_threshold: float,
    sigma0: float,
    reward: Callable | None = None,
    batch_reward: Callable | None = None,
    sample_train: Callable | None = None,
    sample_eval: Callable | None = None,
    simulate: Callable | None = None,
    config: dict[str, Any] | None = None,
    outcome: Callable | None = None,
    subspace=None,
) -> Task:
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

    Returns:
        Task whose ``rollout_reward`` checks shapes and maps non-finite rewards to −inf.
    """
    low, high = validation.bounds(f"{name} task bounds", task_low, task_high)
    home = validation.real_array("theta_home", theta_home)
    if home.ndim != 1 or home.size == 0:
        raise ValueError(f"theta_home must be a non-empty 1-D array, got shape {home.shape}")
    threshold = validation.finite_float("reward_threshold", reward_threshold)
    sigma0 = validation.positive_float("sigma0", sigma0)
    if not isinstance(name, str) or not name:
        raise TypeError(f"task name must be a non-empty string, got {name!r}")
    if (reward is None) == (batch_reward is None):
        raise ValueError("give exactly one of reward (one θ) and batch_reward (a batch)")
    batched = batch_reward if reward is None else _per_theta(reward, threshold)
    sampler = uniform_box_sampler(low, high)
    return Task(
        name=name,
        task_low=jnp.asarray(low, jnp.float32),
        task_high=jnp.asarray(high, jnp.float32),
        theta_home=jnp.asarray(home, jnp.float32),
        sigma0=sigma0,
        reward_threshold=threshold,
        rollout_reward=checked_batch_reward(batched, home.size, low.size),
        sample_train=sample_train or sampler,
        sample_eval=sample_eval or sample_train or sampler,
        simulate=simulate,
        config=dict(config or {}),
        outcome=outcome,
        subspace=None if subspace is None else validation.indices(
            "subspace", subspace, home.size),
    )
