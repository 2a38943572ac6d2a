"""An ELM whose ridge γ the data choose: generalized cross-validation on all pairs so far.

The ELM's features (``jaxps.elm``: h(τ) = σ(W_inp τ̂ + b), N_H fixed random units), but
the readout is refit after every consolidation from the pairs so far (a memory of the
last ``capacity``: H (n, N_H), Y (n, F)) by ridge regression

    W_out(γ)ᵀ = (HᵀH + γI)⁻¹ HᵀY = V diag(s_i / (s_i² + γ)) Uᵀ Y,   H = U diag(s) Vᵀ,

at the γ of a log grid that minimizes Golub, Heath & Wahba's (1979)

    GCV(γ) = n · RSS(γ) / (n − df(γ))²,   n − df(γ) = n − r + Σ_{i≤r} g_i,
    RSS(γ) = ‖Y − U_r C‖² + Σ_{i≤r} g_i² ‖C_i‖²,   C = U_rᵀ Y,   g_i = γ / (s_i² + γ),

with r the rank of H and g_i = 1 − f_i, f_i = s_i²/(s_i² + γ) the hat matrix's
eigenvalues, all from one SVD of H (better conditioned than HᵀH; g_i rather than 1 − f_i
and n − r as an integer, so that a γ far below the OS-ELM's float32 floor of 1e-6 is
scored without cancellation). So the readout's capacity follows the
data: a small γ where the labels are a smooth function of τ, a large one where they are
noisy. Uncertainty is hᵀ(HᵀH + γ_u I)⁻¹h = Σ_i (v_iᵀh)² / (s_i² + γ_u) at a fixed γ_u
(``uncertainty_ridge``, the ELM's γ), so that its scale does not follow the chosen γ;
count is n.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.elm import make_elm, readout_norm
from jaxps.skills.base import Skill
from jaxps.tasks.base import Task

RANK_TOLERANCE = 32  # s_i ≤ 32 ε s_1 counts as 0 (rounding); smaller s_i are resolved


class GCVState(NamedTuple):
    """The features, the memory of pairs and the readout fit to them."""

    w_inp: jax.Array  # (N_H, E) fixed random input projection
    b: jax.Array  # (N_H,) fixed random biases
    taus: jax.Array  # (C, E) consolidated tasks (the first min(count, C) rows valid)
    offsets: jax.Array  # (C, F) their θ* − θ_home
    count: jax.Array  # () int32, pairs consolidated so far
    w_out: jax.Array  # (F, N_H) readout at the chosen γ
    v: jax.Array  # (N_H, N_H) right singular vectors of H (columns)
    s2: jax.Array  # (N_H,) squared singular values of H
    ridge: jax.Array  # () the chosen γ (the grid's largest while empty)


class GCVParams(NamedTuple):
    """The GCV skill has no hyperparameters: γ is chosen from ``ridges``."""


def ridge_grid(min_ridge: float, max_ridge: float, n_ridges: int) -> np.ndarray:
    """(n_ridges,) γ log-spaced from ``min_ridge`` to ``max_ridge``."""
    return np.geomspace(min_ridge, max_ridge, n_ridges)


def gcv_readout(h, ys, valid, ridges):
    """Ridge readouts of features H (C, N_H) and targets Y (C, F), rows where ``valid``
    (C,): (W_out (F, N_H) at the GCV-best γ, V (N_H, N_H), s² (N_H,), γ ())."""
    h = jnp.where(valid[:, None], h, 0.0)
    ys = jnp.where(valid[:, None], ys, 0.0)
    n = jnp.sum(valid).astype(h.dtype)
    u, s, vt = jnp.linalg.svd(h, full_matrices=False)
    kept = s > RANK_TOLERANCE * s[0] * jnp.finfo(h.dtype).eps  # H's rank r: f_i = 0 beyond
    c = jnp.where(kept[:, None], u.T @ ys, 0.0)  # (N_H, F)
    s2 = s**2
    g = jnp.where(kept, ridges[:, None] / (s2 + ridges[:, None]), 0.0)  # (G, N_H), 1 − f_i
    rss = jnp.sum((ys - u @ c) ** 2) + jnp.sum(g**2 * jnp.sum(c**2, axis=1), axis=1)
    left = n - jnp.sum(kept) + jnp.sum(g, axis=1)  # n − df(γ) = (n − r) + Σ_{i≤r} g_i
    gcv = jnp.where(left > 0, n * rss / jnp.maximum(left, 1e-30) ** 2, jnp.inf)
    ridge = ridges[jnp.argmin(gcv)]
    w_out = (vt.T * (s / (s2 + ridge))) @ c
    return w_out.T, vt.T, s2, ridge


def _checked(n_hidden, capacity, min_ridge, max_ridge, n_ridges, uncertainty_ridge) -> float:
    """``gcv_skill``'s settings validated (ValueError naming one); returns γ_u."""
    n_hidden = validation.positive_int("gcv n_hidden", n_hidden, maximum=4096)
    capacity = validation.positive_int("gcv capacity", capacity, maximum=100_000)
    if capacity < n_hidden:
        raise ValueError(f"gcv capacity must be >= n_hidden = {n_hidden} (the SVD of H "
                         f"spans every feature direction), got {capacity}")
    low = validation.positive_float("gcv min_ridge", min_ridge)
    high = validation.positive_float("gcv max_ridge", max_ridge)
    validation.positive_int("gcv n_ridges", n_ridges, maximum=1000)
    if not low <= high:
        raise ValueError(f"gcv min_ridge must be <= max_ridge, got {min_ridge}, {max_ridge}")
    if low < 1e-30:
        raise ValueError(f"gcv min_ridge must be >= 1e-30 (float32), got {min_ridge}")
    return validation.positive_float("gcv uncertainty_ridge", uncertainty_ridge)


def _empty(features, capacity: int, task: Task, ridge) -> GCVState:
    """The empty skill on the ELM's random ``features`` (W_inp, b): predicts 0 (home)."""
    n_hidden, f = features.b.shape[0], task.num_params
    zeros = functools.partial(jnp.zeros, dtype=jnp.float32)
    return GCVState(features.w_inp, features.b, zeros((capacity, task.task_dim)),
                    zeros((capacity, f)), jnp.int32(0), zeros((f, n_hidden)),
                    jnp.eye(n_hidden, dtype=jnp.float32), zeros(n_hidden), ridge)


def gcv_skill(task: Task, n_hidden: int = 50, input_scale: float = 2.0,
              bias_scale: float = 1.0, capacity: int = 1000, min_ridge: float = 1e-8,
              max_ridge: float = 1.0, n_ridges: int = 33,
              uncertainty_ridge: float = 1e-5) -> Skill:
    """The GCV ridge ELM over ``task``'s task space (see the module doc): Skill ``gcv``
    with state ``GCVState`` and no params.

    Args:
        task: the Task (bounds scale τ; F sizes the readout).
        n_hidden, input_scale, bias_scale: the ELM's features (``elm_skill``'s).
        capacity: pairs kept, >= n_hidden; when full, the oldest is overwritten.
        min_ridge, max_ridge, n_ridges: the grid of γ (log-spaced; float32 holds it).
        uncertainty_ridge: γ_u of the uncertainty.
    """
    ridge_u = _checked(n_hidden, capacity, min_ridge, max_ridge, n_ridges, uncertainty_ridge)
    elm = make_elm(task.task_low, task.task_high, n_hidden, task.num_params, input_scale,
                   bias_scale)
    ridges = jnp.asarray(ridge_grid(min_ridge, max_ridge, n_ridges), jnp.float32)
    config = dict(n_hidden=n_hidden, input_scale=input_scale, bias_scale=bias_scale,
                  capacity=capacity, min_ridge=min_ridge, max_ridge=max_ridge,
                  n_ridges=n_ridges, uncertainty_ridge=uncertainty_ridge)

    def init(key, params) -> GCVState:
        del params
        return _empty(elm.init(key, 1.0), capacity, task, ridges[-1])

    def update(state: GCVState, tau, offset, params) -> GCVState:
        del params
        i = state.count % capacity
        state = state._replace(taus=state.taus.at[i].set(tau.astype(jnp.float32)),
                               offsets=state.offsets.at[i].set(offset.astype(jnp.float32)),
                               count=state.count + 1)
        h = jax.vmap(lambda t: elm.features(state, t))(state.taus)
        valid = jnp.arange(capacity) < state.count
        w_out, v, s2, ridge = gcv_readout(h, state.offsets, valid, ridges)
        return state._replace(w_out=w_out, v=v, s2=s2, ridge=ridge)

    def predict(state: GCVState, tau):
        return state.w_out @ elm.features(state, tau)

    def uncertainty(state: GCVState, tau):
        proj = state.v.T @ elm.features(state, tau)
        return jnp.sum(proj**2 / (state.s2 + ridge_u))

    return Skill("gcv", config, GCVParams(), init, predict, update, uncertainty,
                 readout_norm, count=lambda state, tau: jnp.minimum(state.count, capacity))
