"""Sine-tube study (the thesis's Fig. 3.5): ‖W_out‖ and tube MAE over (condition, ω, γ, seed).

Each learner is an OS-ELM (N_H = 300) trained incrementally on N_train = 100 random τ.
For every τ the "optimizer" returns a valid solution from the tube, either

* condition ``random``: a uniformly random point of the tube (no regularization of
  reward), or
* condition ``closest``: the point of the tube closest to the current PS estimate (what
  the regularization of reward −α‖θ − θ_PS‖ converges to).

Metrics: ‖W_out‖ and the mean absolute error with respect to the tube,
mean_τ max(|PS(τ) − sin(40τ)| − ω, 0), on a dense grid of τ.

Numerics: γ down to 1e-9 means P₀ = I/γ = 1e9 I, which float32 RLS cannot carry; the
study runs in float64 (``jax.enable_x64``) by default.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.elm import make_elm, readout_norm
from jaxps.tasks.sine_tube import TAU_HIGH, TAU_LOW, closest_in_tube, random_in_tube, tube_error

CONDITIONS = ("random", "closest")
GAMMAS = (1e-1, 1e-3, 1e-5, 1e-7, 1e-9)
OMEGAS = (0.4, 0.2, 0.1, 0.01)


class SineTubeConfig(NamedTuple):
    """Static settings. ``input_scale`` 60 lets the sigmoids resolve 6.4 periods of sin(40τ).

    ``tau_high``: tasks τ ∈ [0, tau_high] (the thesis does not give the range; 1 covers 6.4
    periods of sin(40τ)); the ELM scales τ from this range to [-1, 1].
    """

    n_hidden: int = 300
    n_train: int = 100
    n_grid: int = 1000
    input_scale: float = 60.0
    bias_scale: float = 60.0
    tau_high: float = TAU_HIGH


class SineTubeResult(NamedTuple):
    """Per learner; a grid has leading axes (condition, ω, γ, seed)."""

    w_out_norm: jax.Array
    mae: jax.Array


def _learner_fn(config: SineTubeConfig, dtype):
    high = validation.positive_float("tau_high", config.tau_high)
    elm = make_elm([TAU_LOW], [high], config.n_hidden, 1, config.input_scale,
                   config.bias_scale, dtype=dtype)
    grid = jnp.linspace(TAU_LOW, high, config.n_grid, dtype=dtype)

    def learner(key, closest, gamma, omega) -> SineTubeResult:
        """One learner. closest: () bool; gamma, omega: () floats."""
        k_tau, k_pick, k_elm = jax.random.split(key, 3)
        taus = jax.random.uniform(k_tau, (config.n_train, 1), dtype, TAU_LOW, high)
        pick_keys = jax.random.split(k_pick, config.n_train)

        def consolidate(state, inputs):
            tau, k = inputs
            estimate = elm.predict(state, tau)[0]
            target = jnp.where(closest, closest_in_tube(estimate, tau[0], omega),
                               random_in_tube(k, tau[0], omega).astype(dtype))
            return elm.update(state, tau, target[None]), None

        state, _ = jax.lax.scan(consolidate, elm.init(k_elm, gamma), (taus, pick_keys))
        pred = jax.vmap(lambda t: elm.predict(state, t[None])[0])(grid)
        return SineTubeResult(readout_norm(state), jnp.mean(tube_error(pred, grid, omega)))

    return learner


def run_cell(key, condition: str, gamma: float, omega: float,
             config: SineTubeConfig = SineTubeConfig(), x64: bool = True) -> SineTubeResult:
    """One learner alone (for checking a cell of the grid)."""
    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
    with jax.enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        fn = jax.jit(_learner_fn(config, dtype))
        out = fn(key, jnp.bool_(condition == "closest"), jnp.asarray(gamma, dtype),
                 jnp.asarray(omega, dtype))
        return jax.tree.map(np.asarray, out)


def seed_keys(seed: int, n_seeds: int):
    """Keys of the seeds; a seed's τ sequence is shared by all cells (fair comparison)."""
    return jax.random.split(jax.random.key(seed), n_seeds)


def run_grid(seed: int = 0, n_seeds: int = 5, gammas=GAMMAS, omegas=OMEGAS,
             config: SineTubeConfig = SineTubeConfig(), x64: bool = True) -> SineTubeResult:
    """All 2 × |ω| × |γ| × seeds learners in one jitted, vmapped call.

    Returns:
        SineTubeResult of NumPy arrays with shape (2, |ω|, |γ|, n_seeds).
    """
    validation.positive_int("n_seeds", n_seeds)
    for g in gammas:
        validation.positive_float("gamma", g)
    for w in omegas:
        validation.positive_float("omega", w)
    with jax.enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        c, o, g, s = np.meshgrid(np.arange(2), np.asarray(omegas), np.asarray(gammas),
                                 np.arange(n_seeds), indexing="ij")
        keys = seed_keys(seed, n_seeds)[s.ravel()]
        fn = jax.jit(jax.vmap(_learner_fn(config, dtype)))
        out = fn(keys, jnp.asarray(c.ravel() == 1), jnp.asarray(g.ravel(), dtype),
                 jnp.asarray(o.ravel(), dtype))
        return jax.tree.map(lambda x: np.asarray(x).reshape(c.shape), out)
