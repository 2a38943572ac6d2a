"""A 1-D throw: θ = (release angle (rad), speed (m/s)), τ = the target distance (m).

The landing distance d(θ) = v² sin(2φ) / g has two angles for every distance (and a speed
for every angle): solutions are redundant, which is where α matters.
"""

import jax.numpy as jnp
import numpy as np

import jaxps

G = 9.81
TOLERANCE = 0.03


def distance(theta):
    return theta[..., 1] ** 2 * jnp.sin(2 * theta[..., 0]) / G


def reward(theta, tau):
    error = jnp.abs(distance(theta) - tau[0])
    return -(error**2), (error, error <= TOLERANCE)


def make_throw(sigma0=0.3):
    return jaxps.make_task("throw", task_low=[1.0], task_high=[3.0],
                           theta_home=jnp.array([0.5, 4.0]), reward_threshold=-(TOLERANCE**2),
                           sigma0=sigma0, reward=reward)


def distance_gradient_numpy(theta):
    """∇d (2,) in plain NumPy: (2 v² cos 2φ / g, 2 v sin 2φ / g)."""
    angle, speed = np.asarray(theta, np.float64)
    return np.array([2 * speed**2 * np.cos(2 * angle) / G, 2 * speed * np.sin(2 * angle) / G])
