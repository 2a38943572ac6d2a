"""The task protocol every task family implements.

A task family fixes the task space (bounds of τ), the policy space (θ of size F, a home
θ and an initial CMA-ES step size) and how a batch of policies is scored on one task.
Everything is a pure function of arrays so that learners can ``jit`` and ``vmap`` it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class RolloutInfo(NamedTuple):
    """Per-rollout diagnostics returned next to the reward; each field (N,)."""

    error: jax.Array  # task error, e.g. final end-effector distance in metres
    success: jax.Array  # bool, the task's own success test


class Task(NamedTuple):
    """A family of tasks τ and the policies θ that solve them.

    Attributes:
        name: short identifier.
        task_low, task_high: (E,) declared bounds of τ (the ELM scales τ from them).
        theta_home: (F,) the home policy (CMA-ES start without a skill; PS offset).
        sigma0: default initial CMA-ES step size.
        reward_threshold: r_th; a search stops, and a result is consolidated, at reward >= r_th.
        rollout_reward: (thetas (N, F), tau (E,)) -> (reward (N,), RolloutInfo).
            All N rollouts in one vmapped call; non-finite rollouts must give -inf reward.
        sample_train: (key, n) -> (n, E) training tasks.
        sample_eval: (key, n) -> (n, E) held-out tasks.
        simulate: optional (theta (F,)) -> a trace of one rollout (for plots); families
            with a simulator (reaching) provide it.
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
