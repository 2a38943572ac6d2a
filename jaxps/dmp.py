"""Point-to-point Dynamic Movement Primitives (Ijspeert et al., 2013), one trajectory per call.

Transformation system per DOF (semi-implicit Euler, step dt, time constant tau):

    tau * dz/dt = alpha_z * (beta_z * (g - y) - z) + alpha_z * beta_z * f(x)
    tau * dy/dt = z

The forcing term is scaled by ``alpha_z * beta_z`` so that weights are in units of
position (a weight of 0.1 rad bends the attractor by about 0.1 rad):

    f(x_t) = gate(x_t) * sum_i psi_i(t) w_i / sum_i psi_i(t)          # (T, DOF) = Phi @ W

with K Gaussians ``psi_i`` equally spaced over the movement (fixed, equal widths) and
the phase ``x`` from one of two canonical systems:

* ``"linear"`` (seed Eq. 3.1, after Kulvicius et al. 2012): x decreases by a constant
  step every time step while x >= step, then stays 0; ``gate(x) = x``.
* ``"exponential"`` (classic): ``x_t = exp(-alpha_x * t / n_move)``;
  ``gate(x) = max(x - x_end, 0) / (1 - x_end)`` with ``x_end = exp(-alpha_x)``.

Both gates reach exactly 0 when the movement phase ends (``move_fraction`` of the
steps), so the forcing vanishes and the critically damped spring pulls y to the goal in
the remaining steps. Because the basis ``Phi`` does not depend on the state it is a
constant (T, K) matrix, and a whole forcing profile is one matmul.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation

CANONICAL_SYSTEMS = ("linear", "exponential")


class DMPConfig(NamedTuple):
    """Static DMP settings (they fix shapes; never traced).

    Attributes:
        n_dof: number of degrees of freedom D.
        n_kernels: Gaussians per DOF, K.
        n_steps: integration steps T.
        duration: seconds covered by the T steps (dt = duration / T).
        move_fraction: fraction of the steps during which the forcing acts.
        canonical: "linear" (seed Eq. 3.1) or "exponential".
        alpha_z, beta_z: spring-damper gains (critically damped when beta_z = alpha_z/4).
        alpha_x: decay rate of the exponential canonical system.
        width: kernel standard deviation in units of the kernel spacing.
        learn_goal: if True, theta also carries D goal offsets after the weights.
    """

    n_dof: int
    n_kernels: int
    n_steps: int
    duration: float = 1.0
    move_fraction: float = 0.6
    canonical: str = "linear"
    alpha_z: float = 48.0
    beta_z: float = 12.0
    alpha_x: float = 4.0
    width: float = 0.7
    learn_goal: bool = False


class Trajectory(NamedTuple):
    """Output of one DMP rollout; every field has shape (T, D)."""

    pos: jax.Array
    vel: jax.Array
    acc: jax.Array


class DMP(NamedTuple):
    """A DMP as pure functions closed over its static config.

    Attributes:
        config: the DMPConfig.
        num_params: F = K * D (+ D with learn_goal).
        phase: () -> (T,) canonical phase x_t.
        basis: () -> (T, K) gated, normalised kernel matrix Phi.
        forcing: (theta (F,)) -> (T, D) forcing f(x_t) in position units.
        rollout: (theta (F,), y0 (D,), goal (D,)) -> Trajectory; vmap it for populations.
    """

    config: DMPConfig
    num_params: int
    phase: Callable[[], jax.Array]
    basis: Callable[[], jax.Array]
    forcing: Callable[[jax.Array], jax.Array]
    rollout: Callable[[jax.Array, jax.Array, jax.Array], Trajectory]


def _check_config(cfg: DMPConfig) -> None:
    for name in ("n_dof", "n_kernels", "n_steps"):
        validation.positive_int(f"DMP {name}", getattr(cfg, name))
    for name in ("duration", "alpha_z", "beta_z", "alpha_x", "width"):
        validation.positive_float(f"DMP {name}", getattr(cfg, name))
    if not 0.0 < validation.finite_float("DMP move_fraction", cfg.move_fraction) <= 1.0:
        raise ValueError(f"DMP move_fraction must be in (0, 1], got {cfg.move_fraction!r}")
    if cfg.canonical not in CANONICAL_SYSTEMS:
        raise ValueError(
            f"DMP canonical must be one of {CANONICAL_SYSTEMS}, got {cfg.canonical!r}"
        )


def phase_and_gate(cfg: DMPConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Canonical phase, forcing gate and normalised movement time, each (T,), in NumPy.

    Step t = 1..T (the state after step t). The movement lasts ``n_move`` steps.
    """
    n_move = max(1, int(round(cfg.move_fraction * cfg.n_steps)))
    t = np.arange(1, cfg.n_steps + 1, dtype=np.float64)
    s = np.minimum(t / n_move, 1.0)  # normalised movement time in [0, 1]
    if cfg.canonical == "linear":
        # Eq. (3.1): x <- x - a while x >= a, else 0, with a = 1 / n_move, x_0 = 1.
        x = np.maximum(1.0 - t / n_move, 0.0)
        gate = x
    else:
        x = np.exp(-cfg.alpha_x * t / n_move)
        x_end = np.exp(-cfg.alpha_x)
        gate = np.maximum(x - x_end, 0.0) / (1.0 - x_end)
    return x, gate, s


def basis_matrix(cfg: DMPConfig) -> np.ndarray:
    """Gated, normalised Gaussian kernels Phi, (T, K), NumPy float64.

    psi_i(t) = exp(-(s_t - c_i)^2 / (2 (width * spacing)^2)), c_i equally spaced in [0, 1]
    of the movement time s; Phi[t, i] = gate_t * psi_i(t) / sum_j psi_j(t).
    """
    _, gate, s = phase_and_gate(cfg)
    k = cfg.n_kernels
    centers = np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5])
    spacing = 1.0 / (k - 1) if k > 1 else 1.0
    sigma = cfg.width * spacing
    psi = np.exp(-((s[:, None] - centers[None, :]) ** 2) / (2.0 * sigma**2))
    return gate[:, None] * psi / psi.sum(axis=1, keepdims=True)


def make_dmp(config: DMPConfig) -> DMP:
    """Build a DMP for ``config``.

    Args:
        config: static DMPConfig.

    Returns:
        DMP whose ``rollout(theta (F,), y0 (D,), goal (D,))`` integrates T steps with
        ``lax.scan`` and returns positions, velocities and accelerations (T, D).

    Raises:
        ValueError: for non-positive sizes or an unknown canonical system.
    """
    _check_config(config)
    cfg = config
    d, k, n_steps = cfg.n_dof, cfg.n_kernels, cfg.n_steps
    num_params = k * d + (d if cfg.learn_goal else 0)
    dt = cfg.duration / n_steps
    tau = cfg.duration  # time constant of the transformation system
    phi_np = basis_matrix(cfg)
    x_np, _, _ = phase_and_gate(cfg)

    def phase() -> jax.Array:
        return jnp.asarray(x_np)

    def basis() -> jax.Array:
        return jnp.asarray(phi_np)

    def _split(theta: jax.Array) -> tuple[jax.Array, jax.Array]:
        weights = theta[: k * d].reshape(d, k).T  # (K, D): DOF-major layout of theta
        offset = theta[k * d :] if cfg.learn_goal else jnp.zeros((d,), theta.dtype)
        return weights, offset

    def forcing(theta: jax.Array) -> jax.Array:
        weights, _ = _split(theta)
        return jnp.asarray(phi_np, theta.dtype) @ weights  # (T, D)

    def rollout(theta: jax.Array, y0: jax.Array, goal: jax.Array) -> Trajectory:
        if theta.shape != (num_params,):
            raise ValueError(f"theta must have shape ({num_params},), got {theta.shape}")
        if y0.shape != (d,) or goal.shape != (d,):
            raise ValueError(f"y0 and goal must have shape ({d},), got {y0.shape}, {goal.shape}")
        _, offset = _split(theta)
        g = goal + offset
        f = forcing(theta)
        stiffness = cfg.alpha_z * cfg.beta_z

        def step(carry, f_t):
            y, z = carry
            zdot = (cfg.alpha_z * (cfg.beta_z * (g - y) - z) + stiffness * f_t) / tau
            z = z + dt * zdot
            y = y + dt * z / tau
            return (y, z), (y, z / tau, zdot / tau)

        z0 = jnp.zeros_like(y0)
        _, (pos, vel, acc) = jax.lax.scan(step, (y0, z0), f)
        return Trajectory(pos, vel, acc)

    return DMP(cfg, num_params, phase, basis, forcing, rollout)
