"""10-DOF planar arm: static postures reaching 2-D targets (the thesis's Fig. 3.6/3.7, Table 3.1).

As in the thesis, the policy is a static posture, π_τ = θ: θ are the joint angles (rad).
Forward kinematics of a serial planar chain with its base at the origin:

    φ_i = θ_1 + ... + θ_i,   p(θ) = Σ_i l_i (cos φ_i, sin φ_i)

Reward (the thesis's Eq. 3.3a; the learner adds the regularization −α‖θ − θ_PS‖ of Eq. 3.3b):

    R(θ; v) = −‖p(θ) − v‖²

A posture succeeds when ‖p(θ) − v‖ ≤ ``tolerance`` (default 1 cm), i.e. the reward
threshold is r_th = −tolerance². Default targets lie in the box x ∈ [0.45, 0.75] m,
y ∈ [0.0, 0.3] m in front of the curled home posture (every joint at 0.15 rad, which puts
the hand at about (0.62, 0.67) m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.tasks.base import Task, make_task

DEFAULT_TARGET_LOW = (0.45, 0.0)
DEFAULT_TARGET_HIGH = (0.75, 0.3)


def forward_kinematics(theta: jax.Array, link_lengths: jax.Array) -> jax.Array:
    """End-effector position (2,) of joint angles theta (n,) for link lengths (n,)."""
    phi = jnp.cumsum(theta)
    return jnp.stack([link_lengths @ jnp.cos(phi), link_lengths @ jnp.sin(phi)])


def joint_positions(theta: jax.Array, link_lengths: jax.Array) -> jax.Array:
    """Positions of the base and every joint/end of link, (n + 1, 2); for drawing."""
    phi = jnp.cumsum(theta)
    steps = link_lengths[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=1)
    return jnp.concatenate([jnp.zeros((1, 2), steps.dtype), jnp.cumsum(steps, axis=0)])


def _lengths(n_links: int, link_lengths) -> np.ndarray:
    """The links' lengths (n_links,), positive; default equal links of 1 m in all."""
    if link_lengths is None:
        link_lengths = np.full(n_links, 1.0 / n_links)
    lengths = validation.array_shape("link_lengths", link_lengths, (n_links,))
    if np.any(lengths <= 0):
        raise ValueError(f"link_lengths must be positive, got {lengths}")
    return lengths


def make_planar_arm(
    n_links: int = 10,
    link_lengths=None,
    target_low=DEFAULT_TARGET_LOW,
    target_high=DEFAULT_TARGET_HIGH,
    home_angle: float = 0.15,
    tolerance: float = 0.01,
    sigma0: float = 0.03,
) -> Task:
    """Build the planar-arm task family.

    Args:
        n_links: number of links and joints (F = n_links).
        link_lengths: (n_links,) metres; default equal links of total length 1 m.
        target_low, target_high: (2,) box of reaching targets (m).
        home_angle: every joint of the home posture (rad).
        tolerance: success radius (m); r_th = −tolerance².
        sigma0: default initial CMA-ES step size (rad).

    Returns:
        Task with rollout_reward(thetas (N, n_links), tau (2,)) and outcome(theta) = p(θ),
        the hand position (the target θ reaches exactly; hindsight labels).
    """
    n_links = validation.positive_int("n_links", n_links)
    lengths = _lengths(n_links, link_lengths)
    low, high = validation.bounds("target bounds", target_low, target_high)
    if low.shape != (2,):
        raise ValueError(f"target bounds must be 2-D points, got shape {low.shape}")
    tolerance = validation.positive_float("tolerance", tolerance)
    if tolerance > 1e18:  # r_th = -tolerance² must fit float32
        raise ValueError(f"tolerance must be <= 1e18 m (r_th = -tolerance² overflows float32), "
                         f"got {tolerance!r}")
    sigma0 = validation.positive_float("sigma0", sigma0)
    home_angle = validation.finite_float("home_angle", home_angle)
    lengths_j = jnp.asarray(lengths, jnp.float32)

    def reward(theta: jax.Array, tau: jax.Array):
        hand = forward_kinematics(theta, lengths_j)
        error = jnp.linalg.norm(hand - tau)
        return -jnp.sum((hand - tau) ** 2), (error, error <= tolerance)  # Eq. (3.3a)

    config = dict(n_links=n_links, link_lengths=[float(x) for x in lengths],
                  target_low=[float(x) for x in low], target_high=[float(x) for x in high],
                  home_angle=home_angle, tolerance=tolerance, sigma0=sigma0)
    return make_task("planar-arm", low, high, np.full(n_links, home_angle), -(tolerance**2),
                     sigma0, reward=reward, config=config,
                     outcome=lambda theta: forward_kinematics(theta, lengths_j))
