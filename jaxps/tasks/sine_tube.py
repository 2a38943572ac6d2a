"""Sine tube: the seed's 1-D toy problem for the regularization of reward (Fig. 3.4/3.5).

For a task τ in [0, 1] every θ with |θ − sin(40 τ)| ≤ ω solves it: a tube of half-width ω
around the sine stands in for the many valid solutions of a redundant robot. The error of
a solution is its distance to the tube (0 inside):

    e(θ; τ) = max(|θ − sin(40 τ)| − ω, 0)

As a Task the reward is −e², success e = 0, and r_th = 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.tasks.base import RolloutInfo, Task, finite_or_worst, uniform_box_sampler

FREQUENCY = 40.0
TAU_LOW, TAU_HIGH = 0.0, 1.0


def tube_center(tau: jax.Array) -> jax.Array:
    """sin(40 τ), elementwise."""
    return jnp.sin(FREQUENCY * tau)


def tube_error(theta: jax.Array, tau: jax.Array, omega) -> jax.Array:
    """Distance of θ to the tube [sin(40τ) − ω, sin(40τ) + ω], elementwise (0 inside)."""
    return jnp.maximum(jnp.abs(theta - tube_center(tau)) - omega, 0.0)


def random_in_tube(key: jax.Array, tau: jax.Array, omega) -> jax.Array:
    """Condition (a): a uniformly random valid solution for τ."""
    return tube_center(tau) + omega * jax.random.uniform(key, jnp.shape(tau), minval=-1, maxval=1)


def closest_in_tube(estimate: jax.Array, tau: jax.Array, omega) -> jax.Array:
    """Condition (b): the valid solution closest to the current estimate (projection)."""
    center = tube_center(tau)
    return jnp.clip(estimate, center - omega, center + omega)


def make_sine_tube(omega: float = 0.1, sigma0: float = 0.3) -> Task:
    """The sine tube as a Task: τ (1,) in [0, 1], θ (1,), home θ = 0."""
    omega = validation.positive_float("omega", omega)
    sigma0 = validation.positive_float("sigma0", sigma0)

    def rollout_reward(thetas, tau):
        if thetas.ndim != 2 or thetas.shape[1] != 1:
            raise ValueError(f"thetas must have shape (N, 1), got {thetas.shape}")
        if tau.shape != (1,):
            raise ValueError(f"tau must have shape (1,), got {tau.shape}")
        err = tube_error(thetas[:, 0], tau[0], omega)
        return finite_or_worst(-(err**2)), RolloutInfo(error=err, success=err <= 0.0)

    sampler = uniform_box_sampler([TAU_LOW], [TAU_HIGH])
    return Task("sine-tube", jnp.array([TAU_LOW]), jnp.array([TAU_HIGH]), jnp.zeros(1),
                sigma0, 0.0, rollout_reward, sampler, sampler)
