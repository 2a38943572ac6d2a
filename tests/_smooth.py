"""A task whose solution is an exact smooth function of τ: θ*(τ) = (sin τ₁ + τ₂², cos τ₂,
τ₁ τ₂, tanh(τ₁ − τ₂)), τ ∈ [−1, 1]², R(θ; τ) = −‖θ − θ*(τ)‖², tolerance 0.02.

θ* is unique for every τ, so PS's miss on a new τ is its fit's error plus the blur of its
labels (a label is the first θ a search finds within the tolerance of θ*).
"""

import jax.numpy as jnp
import numpy as np

import jaxps

TOLERANCE = 0.02


def solution(tau):
    t1, t2 = tau[..., 0], tau[..., 1]
    return jnp.stack([jnp.sin(t1) + t2**2, jnp.cos(t2), t1 * t2, jnp.tanh(t1 - t2)], -1)


def solution_numpy(tau):
    t1, t2 = np.asarray(tau, np.float64)
    return np.array([np.sin(t1) + t2**2, np.cos(t2), t1 * t2, np.tanh(t1 - t2)])


def reward(theta, tau):
    error = jnp.linalg.norm(theta - solution(tau))
    return -(error**2), (error, error <= TOLERANCE)


def make_smooth():
    return jaxps.make_task("smooth", task_low=[-1.0, -1.0], task_high=[1.0, 1.0],
                           theta_home=jnp.zeros(4), reward_threshold=-(TOLERANCE**2),
                           sigma0=0.3, reward=reward)
