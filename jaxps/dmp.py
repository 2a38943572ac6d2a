"""Point-to-point Dynamic Movement Primitives (Ijspeert et al., 2013), one trajectory per call.

Transformation system per DOF (time constant tau, spring-damper gains alpha_z, beta_z):

    tau * dz/dt = alpha_z * (beta_z * (g - y) - z) + alpha_z * beta_z * f(x(t))
    tau * dy/dt = z

The forcing term is scaled by ``alpha_z * beta_z`` so that weights are in units of
position (a weight of 0.1 rad bends the attractor by about 0.1 rad):

    f(x(t)) = gate(x(t)) * sum_i psi_i(t) w_i / sum_i psi_i(t)          # = Phi @ W

with K Gaussians ``psi_i`` equally spaced over the movement (fixed, equal widths) and
the phase ``x`` from one of two canonical systems (movement time t_m = ``move_fraction``
of the duration, rounded to a whole step):

* ``"linear"`` (the thesis's Eq. 3.1, after Kulvicius et al. 2012): x(t) = max(1 - t/t_m, 0),
  which in steps of dt is the thesis's "x decreases by a constant step while x >= step,
  then stays 0"; ``gate(x) = x``.
* ``"exponential"`` (classic): ``x(t) = exp(-alpha_x * t / t_m)``;
  ``gate(x) = max(x - x_end, 0) / (1 - x_end)`` with ``x_end = exp(-alpha_x)``.

Both gates reach exactly 0 at t_m, so the forcing vanishes and the critically damped
spring pulls y to the goal in the remaining time.

Integration is exact for a forcing that is linear between steps (first-order hold). The
state s = (y, z) obeys ds/dt = M s + b u(t) with u = g + f, and over one step h = dt

    s_{k+1} = E_ss s_k + E_su u_k + E_sd (u_{k+1} - u_k),
    [[E_ss, E_su, E_sd], [0, 1, 1], [0, 0, 1]] = expm([[M h, b h, 0], [0, 0, 1], [0, 0, 0]]).

The only error left is f's curvature between two steps: at T = 60 steps (the reaching
task) the positions are within 0.08 % (linear) and 0.17 % (exponential) of the movement's
amplitude of the continuous DMP (``scipy.integrate.solve_ivp``, rtol 1e-10; worst of 5
random problems of the reaching shape, falling at second order in dt; test in
``tests/test_dmp.py``, table in ``benchmarks/dmp_accuracy.py``), where the semi-implicit
Euler step used before was 18 % off. Because the system is linear and its basis fixed,
the whole trajectory is a constant linear map of (y0, g, W), precomputed in float64 at
build time: a rollout is three (T, K) @ (K, D) matmuls and no scan (half the time of the
Euler scan on a CPU: 1.6 against 3.4 ms for 4,096 rollouts at T = 60, 2 cores).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from jaxps import validation

HIGHEST = jax.lax.Precision.HIGHEST

CANONICAL_SYSTEMS = ("linear", "exponential")


class DMPConfig(NamedTuple):
    """Static DMP settings (they fix shapes; never traced).

    Attributes:
        n_dof: number of degrees of freedom D.
        n_kernels: Gaussians per DOF, K.
        n_steps: integration steps T.
        duration: seconds covered by the T steps (dt = duration / T).
        move_fraction: fraction of the steps during which the forcing acts.
        canonical: "linear" (the thesis's Eq. 3.1) or "exponential".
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


def _phase_gate_time(cfg: DMPConfig, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Phase x, gate and normalised movement time s at step times ``t`` (in steps)."""
    n_move = max(1, int(round(cfg.move_fraction * cfg.n_steps)))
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


def phase_and_gate(cfg: DMPConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Canonical phase, forcing gate and normalised movement time, each (T,), in NumPy.

    Step t = 1..T (the state after step t). The movement lasts ``n_move`` steps.
    """
    return _phase_gate_time(cfg, np.arange(1, cfg.n_steps + 1, dtype=np.float64))


def basis_at(cfg: DMPConfig, t: np.ndarray) -> np.ndarray:
    """Gated, normalised Gaussian kernels at times ``t`` (in steps, any reals), (len(t), K).

    psi_i(t) = exp(-(s_t - c_i)^2 / (2 (width * spacing)^2)), c_i equally spaced in [0, 1]
    of the movement time s; Phi[t, i] = gate_t * psi_i(t) / sum_j psi_j(t). The
    continuous forcing is ``basis_at(cfg, t_seconds / dt) @ W`` (NumPy references).
    """
    _, gate, s = _phase_gate_time(cfg, np.asarray(t, np.float64))
    k = cfg.n_kernels
    centers = np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5])
    spacing = 1.0 / (k - 1) if k > 1 else 1.0
    sigma = cfg.width * spacing
    psi = np.exp(-((s[:, None] - centers[None, :]) ** 2) / (2.0 * sigma**2))
    return gate[:, None] * psi / psi.sum(axis=1, keepdims=True)


def basis_matrix(cfg: DMPConfig, with_start: bool = False) -> np.ndarray:
    """Phi at steps 1..T, (T, K) (or 0..T, (T + 1, K)), NumPy float64."""
    return basis_at(cfg, np.arange(0 if with_start else 1, cfg.n_steps + 1))


def step_matrices(cfg: DMPConfig, fraction: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact maps over a step (E_ss (2, 2), E_su (2,), E_sd (2,)) for a first-order-hold input.

    s_{k+φ} = E_ss s_k + E_su u_k + E_sd (u_{k+1} - u_k) for s = (y, z), u = g + f linear
    between steps k and k + 1, and φ = ``fraction`` in [0, 1] of the step (1: the whole
    step, the map the rollout uses; less: the state between two steps).
    """
    h, tau = fraction * cfg.duration / cfg.n_steps, cfg.duration
    a, b = cfg.alpha_z, cfg.beta_z
    m = np.array([[0.0, 1.0 / tau], [-a * b / tau, -a / tau]])
    aug = np.zeros((4, 4))
    aug[:2, :2] = m * h
    aug[:2, 2] = np.array([0.0, a * b / tau]) * h
    aug[2, 3] = fraction  # the ramp u_{k+1} - u_k over the whole step
    e = scipy.linalg.expm(aug)
    return e[:2, :2], e[:2, 2], e[:2, 3]


def split_theta(cfg: DMPConfig, theta):
    """The parts of θ (F,), NumPy or JAX: weights (K, D) (θ holds the K weights of DOF 0,
    then those of DOF 1, ...) and the D goal offsets after them (None without
    ``learn_goal``)."""
    k, d = cfg.n_kernels, cfg.n_dof
    return theta[: k * d].reshape(d, k).T, (theta[k * d :] if cfg.learn_goal else None)


class TrajectoryMaps(NamedTuple):
    """Linear maps from (y0, g, W) to a trajectory at steps 1..T (float64, NumPy).

    For each of pos, vel, acc: value (T, D) = c_y0[:, None] * y0 + c_g[:, None] * g + Q @ W.
    """

    c_y0: np.ndarray  # (3, T) for pos, vel, acc
    c_g: np.ndarray  # (3, T)
    q: np.ndarray  # (3, T, K)


def trajectory_maps(cfg: DMPConfig) -> TrajectoryMaps:
    """Run the exact recurrence once on unit inputs: y0 = 1, g = 1, and each kernel."""
    e_ss, e_su, e_sd = step_matrices(cfg)
    tau, a, b = cfg.duration, cfg.alpha_z, cfg.beta_z
    phi = basis_matrix(cfg, with_start=True)  # (T + 1, K)
    k = cfg.n_kernels
    # inputs u_j (T + 1, 2 + K): column 0 y0 (u = 0), column 1 goal (u = 1), then kernels
    u = np.concatenate([np.zeros((cfg.n_steps + 1, 1)), np.ones((cfg.n_steps + 1, 1)), phi],
                       axis=1)
    state = np.zeros((2, 2 + k))
    state[0, 0] = 1.0  # y0 = 1 for the first column
    out = np.zeros((3, cfg.n_steps, 2 + k))
    for j in range(cfg.n_steps):
        state = e_ss @ state + np.outer(e_su, u[j]) + np.outer(e_sd, u[j + 1] - u[j])
        y, z = state
        out[:, j] = (y, z / tau, (a * b * (u[j + 1] - y) - a * z) / tau**2)
    return TrajectoryMaps(out[:, :, 0], out[:, :, 1], out[:, :, 2:])


def _split(cfg: DMPConfig, theta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(forcing weights (K, D), goal offsets (D,), zeros without ``learn_goal``) of θ."""
    weights, offset = split_theta(cfg, theta)
    return weights, jnp.zeros((cfg.n_dof,), theta.dtype) if offset is None else offset


def _exact_rollout(cfg: DMPConfig, maps: TrajectoryMaps, theta, y0, goal) -> Trajectory:
    """Positions, velocities, accelerations (T, D), each c_y0 y0 + c_g g + Q W."""
    weights, offset = _split(cfg, theta)
    dtype = theta.dtype
    g = goal.astype(dtype) + offset

    def linear_map(i: int) -> jax.Array:
        c_y0, c_g = (jnp.asarray(c[i], dtype)[:, None] for c in (maps.c_y0, maps.c_g))
        q_w = jnp.matmul(jnp.asarray(maps.q[i], dtype), weights, precision=HIGHEST)
        return c_y0 * y0.astype(dtype) + c_g * g + q_w

    return Trajectory(linear_map(0), linear_map(1), linear_map(2))


def make_dmp(config: DMPConfig) -> DMP:
    """Build a DMP for ``config``.

    Args:
        config: static DMPConfig.

    Returns:
        DMP whose ``rollout(theta (F,), y0 (D,), goal (D,))`` returns positions,
        velocities and accelerations (T, D) at steps 1..T of the exact solution.

    Raises:
        ValueError: for non-positive sizes or an unknown canonical system.
    """
    _check_config(config)
    cfg = config
    d, k = cfg.n_dof, cfg.n_kernels
    num_params = k * d + (d if cfg.learn_goal else 0)
    phi_np = basis_matrix(cfg)
    maps = trajectory_maps(cfg)
    x_np, _, _ = phase_and_gate(cfg)

    def phase() -> jax.Array:
        return jnp.asarray(x_np)

    def basis() -> jax.Array:
        return jnp.asarray(phi_np)

    def forcing(theta: jax.Array) -> jax.Array:
        weights, _ = _split(cfg, theta)
        return jnp.matmul(jnp.asarray(phi_np, theta.dtype), weights, precision=HIGHEST)

    def rollout(theta: jax.Array, y0: jax.Array, goal: jax.Array) -> Trajectory:
        if theta.shape != (num_params,):
            raise ValueError(f"theta must have shape ({num_params},), got {theta.shape}")
        if y0.shape != (d,) or goal.shape != (d,):
            raise ValueError(f"y0 and goal must have shape ({d},), got {y0.shape}, {goal.shape}")
        return _exact_rollout(cfg, maps, theta, y0, goal)

    return DMP(cfg, num_params, phase, basis, forcing, rollout)
