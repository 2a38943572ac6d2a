"""Sine tube: the thesis's 1-D toy problem for the regularization of reward (Fig. 3.4/3.5).

For a task τ in [0, 1] every θ with |θ − sin(40 τ)| ≤ ω solves it: a tube of half-width ω
around the sine stands in for the many valid solutions of a redundant robot. The error of
a solution is its distance to the tube (0 inside):

    e(θ; τ) = max(|θ − sin(40 τ)| − ω, 0)

As a Task the reward is −e², success e = 0, and r_th = 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.tasks.base import Task, make_task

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

    def reward(theta, tau):
        err = tube_error(theta[0], tau[0], omega)
        return -(err**2), (err, err <= 0.0)

    return make_task("sine-tube", [TAU_LOW], [TAU_HIGH], np.zeros(1), 0.0, sigma0,
                     reward=reward, config=dict(omega=omega, sigma0=sigma0))
