"""Extreme Learning Machine readout and its regularized online-sequential update (OS-ELM).

The parameterized skill (the thesis's Eq. 3.2):

    PS_i(tau) = sum_j W_out[i, j] * sigmoid(sum_k W_inp[j, k] * tau_hat_k + b_j)

with tau_hat the task scaled from its declared bounds to [-1, 1]. W_inp and b are a fixed
random projection; only W_out (F, N_H) is learned, by ridge regression

    W_out = Y^T H (H^T H + gamma I)^-1                           (batch, ``fit``)

or by recursive least squares started from P_0 = I / gamma, W_0 = 0 (regularized OS-ELM,
Huynh & Won), one sample (h, y) at a time, with forgetting factor lam in (0, 1]:

    k = P h / (lam + h^T P h)
    W <- W + (y - W h) k^T
    P <- (P - k h^T P) / lam                                      (``update``)

With lam = 1, after k updates W equals the batch ridge solution on the same k samples
(P_k = (gamma I + sum h h^T)^-1). With lam < 1, past samples and the regularization decay
by lam per update (Zhao et al. 2012); in the directions the tasks do not excite P then
grows by 1/lam per update without bound (float32 overflows within ~1000 updates at
lam = 0.95), so given gamma the update rescales P to keep trace(P) <= trace(P_0) = N_H/gamma
(constant-trace forgetting, Lozano-Leal & Goodwin): the gain stays bounded by the prior's.
P is re-symmetrized after every update so that float32 runs of many thousands of updates
keep it symmetric.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation


class ELMState(NamedTuple):
    """Learnable state of an ELM readout."""

    w_inp: jax.Array  # (N_H, E) fixed random input projection
    b: jax.Array  # (N_H,) fixed random biases
    w_out: jax.Array  # (F, N_H) readout weights
    p: jax.Array  # (N_H, N_H) RLS inverse correlation matrix
    n_updates: jax.Array  # () int32, samples consolidated so far


class ELM(NamedTuple):
    """ELM as pure functions closed over static sizes and task bounds.

    Attributes:
        init: (key, gamma) -> ELMState with W_out = 0 and P = I / gamma.
        features: (state, tau (E,)) -> (N_H,) hidden activations h(tau).
        predict: (state, tau (E,)) -> (F,) PS(tau), Eq. (3.2). A concrete tau must be
            finite (ValueError); a traced one is not checked, and NaN in it gives NaN.
        update: (state, tau (E,), y (F,), forgetting, gamma=None) -> state, one RLS step
            (with gamma and forgetting < 1: trace(P) capped at N_H / gamma).
        fit: (state, taus (N, E), ys (N, F), gamma) -> state, batch ridge regression.
    """

    n_hidden: int
    n_out: int
    init: Callable
    features: Callable
    predict: Callable
    update: Callable
    fit: Callable


def _check_gamma(gamma):
    if not isinstance(gamma, jax.Array):  # traced/array gammas are the caller's job
        validation.positive_float("ridge gamma", gamma)


def as_task(tau) -> jax.Array:
    """A task as an array, checked where that costs nothing on the hot path.

    A traced τ (inside ``jit``, ``vmap``, ``scan``) passes unchecked: a NaN or ±inf in it
    gives a NaN prediction. A concrete τ (a JAX array outside a trace, NumPy, a list or
    tuple of numbers) must be real and finite (None, strings, bools, NaN, ±inf raise
    naming ``tau``); a JAX array keeps its dtype."""
    if isinstance(tau, jax.core.Tracer):
        return tau
    if isinstance(tau, jax.Array):
        validation.real_array("tau", np.asarray(tau), validation.default_float())
        return tau
    return jnp.asarray(validation.real_array("tau", tau), jnp.float32)


def scale_to_unit(tau: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Affine map of tau from [low, high] to [-1, 1] (elementwise)."""
    return 2.0 * (tau - low) / (high - low) - 1.0


def _checked(task_low, task_high, n_hidden, n_out, input_scale, bias_scale, dtype):
    """``make_elm``'s arguments, validated: the task box (low, high) as NumPy."""
    low, high = validation.bounds("task bounds", task_low, task_high, dtype)
    validation.positive_int("ELM n_hidden", n_hidden, maximum=4096)  # P is N_H x N_H
    validation.positive_int("ELM n_out", n_out)
    validation.positive_float("ELM input_scale", input_scale)
    validation.positive_float("ELM bias_scale", bias_scale, allow_zero=True)
    return low, high


def make_elm(task_low, task_high, n_hidden: int, n_out: int, input_scale: float = 1.0,
             bias_scale: float = 1.0, dtype=jnp.float32) -> ELM:
    """Build an ELM readout for tasks inside the box [task_low, task_high].

    Args:
        task_low, task_high: (E,) declared task bounds, low < high elementwise.
        n_hidden: hidden units N_H.
        n_out: output dimension F (policy parameters).
        input_scale: W_inp entries ~ U(-input_scale, input_scale).
        bias_scale: b entries ~ U(-bias_scale, bias_scale).
        dtype: float dtype of the state (use float64 under ``jax.enable_x64`` for tiny gamma).

    Returns:
        ELM (init, features, predict, update, fit); ValueError for bad sizes or bounds.
    """
    dtype = validation.available_dtype("ELM dtype", dtype)
    low, high = _checked(task_low, task_high, n_hidden, n_out, input_scale, bias_scale, dtype)
    n_in = low.size
    low_j, high_j = jnp.asarray(low, dtype), jnp.asarray(high, dtype)

    def init(key: jax.Array, gamma) -> ELMState:
        _check_gamma(gamma)
        return _empty_state(key, gamma, (n_hidden, n_in, n_out), input_scale, bias_scale,
                            dtype)

    def features(state: ELMState, tau: jax.Array) -> jax.Array:
        tau = as_task(tau)
        if tau.shape != (n_in,):
            raise ValueError(f"tau must have shape ({n_in},), got {tau.shape}")
        tau_hat = scale_to_unit(tau.astype(dtype), low_j, high_j)
        return jax.nn.sigmoid(state.w_inp @ tau_hat + state.b)

    def predict(state: ELMState, tau: jax.Array) -> jax.Array:
        return state.w_out @ features(state, tau)  # Eq. (3.2)

    def update(state: ELMState, tau: jax.Array, y: jax.Array, forgetting=1.0,
               gamma=None) -> ELMState:
        if y.shape != (n_out,):
            raise ValueError(f"target y must have shape ({n_out},), got {y.shape}")
        return rls_update(state, features(state, tau), y.astype(dtype), forgetting, gamma)

    def fit(state: ELMState, taus: jax.Array, ys: jax.Array, gamma) -> ELMState:
        _check_gamma(gamma)
        if taus.ndim != 2 or ys.ndim != 2 or taus.shape[0] != ys.shape[0]:
            raise ValueError(f"taus (N, E) and ys (N, F) expected, got {taus.shape}, {ys.shape}")
        h = jax.vmap(lambda t: features(state, t))(taus)  # (N, N_H)
        w_out, p = ridge_readout(h, ys.astype(dtype), gamma)
        return state._replace(w_out=w_out, p=p, n_updates=jnp.int32(taus.shape[0]))

    return ELM(n_hidden, n_out, init, features, predict, update, fit)


def _empty_state(key, gamma, sizes, input_scale, bias_scale, dtype) -> ELMState:
    """Random W_inp ~ U(±input_scale) (N_H, E) and b ~ U(±bias_scale) (N_H,), W_out = 0
    (F, N_H), P₀ = I/γ; ``sizes`` = (N_H, E, F)."""
    n_hidden, n_in, n_out = sizes
    k_w, k_b = jax.random.split(key)
    w_inp = jax.random.uniform(k_w, (n_hidden, n_in), dtype, -input_scale, input_scale)
    b = jax.random.uniform(k_b, (n_hidden,), dtype, -bias_scale, bias_scale)
    p = jnp.eye(n_hidden, dtype=dtype) / jnp.asarray(gamma, dtype)
    return ELMState(w_inp, b, jnp.zeros((n_out, n_hidden), dtype), p, jnp.int32(0))


def rls_update(state: ELMState, h: jax.Array, y: jax.Array, forgetting=1.0,
               gamma=None) -> ELMState:
    """One regularized OS-ELM step (recursive least squares with forgetting λ) for the
    features h (N_H,) of a task and its target y (F,):

        g = P h / (λ + hᵀ P h),  W_out ← W_out + (y − W_out h) gᵀ,  P ← (P − g hᵀ P) / λ,

    P re-symmetrized; with λ < 1 and γ given, trace(P) is capped at N_H/γ."""
    ph = state.p @ h
    gain = ph / (forgetting + h @ ph)
    w_out = state.w_out + jnp.outer(y - state.w_out @ h, gain)
    p = (state.p - jnp.outer(gain, ph)) / forgetting
    p = 0.5 * (p + p.T)
    if gamma is not None:
        p = jnp.where(forgetting < 1.0, capped_trace(p, h.shape[0] / gamma), p)
    return state._replace(w_out=w_out, p=p, n_updates=state.n_updates + 1)


def ridge_readout(h: jax.Array, ys: jax.Array, gamma) -> tuple[jax.Array, jax.Array]:
    """Batch ridge regression of the readout on features H (N, N_H) and targets Y (N, F):
    (W_out (F, N_H), P (N_H, N_H)) with W_out = argmin ‖H Wᵀ − Y‖² + γ‖W‖² (solved as least
    squares on [H; √γ I], better conditioned than the normal equations) and
    P = (HᵀH + γI)⁻¹."""
    n_hidden = h.shape[1]
    eye = jnp.eye(n_hidden, dtype=h.dtype)
    h_aug = jnp.concatenate([h, jnp.sqrt(jnp.asarray(gamma, h.dtype)) * eye])
    y_aug = jnp.concatenate([ys, jnp.zeros((n_hidden, ys.shape[1]), h.dtype)])
    w_out = jnp.linalg.lstsq(h_aug, y_aug)[0].T
    p = jnp.linalg.inv(h.T @ h + gamma * eye)
    return w_out, 0.5 * (p + p.T)


def capped_trace(p: jax.Array, max_trace) -> jax.Array:
    """P scaled down to trace(P) <= max_trace (constant-trace forgetting)."""
    return p * jnp.minimum(1.0, max_trace / jnp.trace(p))


def readout_norm(state: ELMState) -> jax.Array:
    """Frobenius norm ||W_out|| (the thesis's measure of model complexity)."""
    return jnp.linalg.norm(state.w_out)
