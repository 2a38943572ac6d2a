"""The polynomial skill: PS(τ) = W φ(τ̂), φ the monomials of τ̂ up to a degree, by RLS.

Degree 1 is an affine map of the task, φ(τ̂) = (1, τ̂₁, …, τ̂_E); degree 2 adds the
products τ̂_a τ̂_b (a ≤ b), and so on: P = C(E + degree, degree) features. Where the
solutions of a family are close to a smooth map of τ over a small box (an inverse
kinematics over a few centimetres, one cell of a tiled skill), a low degree has far fewer
coefficients to learn from a dozen pairs than an ELM's N_H and no random features to
interpolate between them. W (F, P) is the ridge solution with γ, learned one pair at a
time by the OS-ELM's recursive least squares (``jaxps.elm.rls_update``; λ = 1: the
batch ridge solution on the pairs so far):

    W = Yᵀ Φ (ΦᵀΦ + γ I)⁻¹,   uncertainty u(τ) = φᵀ P φ with P = (ΦᵀΦ + γ I)⁻¹.

τ̂ is τ scaled from the task's bounds to [-1, 1]. The params are the ELM's (ridge γ,
forgetting λ) with its ranges.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.elm import as_task, rls_update, scale_to_unit
from jaxps.skills.base import Skill
from jaxps.skills.elm import DTYPES, ELMParams, check_defaults, param_ranges
from jaxps.tasks.base import Task

MAX_FEATURES = 4096  # P is a (features × features) matrix


class PolynomialState(NamedTuple):
    """Learnable state of the polynomial skill (the fields ``rls_update`` steps)."""

    w_out: jax.Array  # (F, P) coefficients of the monomials
    p: jax.Array  # (P, P) RLS inverse correlation matrix, (ΦᵀΦ + γI)⁻¹ for λ = 1
    n_updates: jax.Array  # () int32, pairs consolidated so far


def monomials(n_inputs: int, degree: int) -> list[tuple[int, ...]]:
    """Every monomial up to ``degree`` in ``n_inputs`` variables as the tuple of the
    variables it multiplies, by degree: (), (0,), (1,), …, (0, 0), (0, 1), …"""
    return [combo for d in range(degree + 1)
            for combo in itertools.combinations_with_replacement(range(n_inputs), d)]


def checked_offset(offset, n_params: int) -> jax.Array:
    """``offset`` as an array of shape (F,) = (``n_params``,); ValueError otherwise."""
    offset = jnp.asarray(offset)
    if offset.shape != (n_params,):
        raise ValueError(f"offset must have shape ({n_params},), got {offset.shape}")
    return offset


def scaled_task(tau, low: jax.Array, high: jax.Array) -> jax.Array:
    """τ̂ (E,): a task of the box's shape, checked (``as_task``), scaled from [low, high]
    to [-1, 1] in the bounds' dtype."""
    tau = as_task(tau)
    if tau.shape != low.shape:
        raise ValueError(f"tau must have shape {low.shape}, got {tau.shape}")
    return scale_to_unit(tau.astype(low.dtype), low, high)


def monomial_features(t: jax.Array, terms: list[tuple[int, ...]]) -> jax.Array:
    """φ (P,): the products of ``t`` (E,) over each of ``terms`` (``monomials``)."""
    return jnp.stack([jnp.prod(t[jnp.asarray(c, jnp.int32)]) if c else jnp.ones((), t.dtype)
                      for c in terms])


def _checked(task_dim: int, degree, dtype, ridge, forgetting):
    """``polynomial_skill``'s settings validated (ValueError naming one): (the state's
    dtype, the degree as an int, the monomials)."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    dt = validation.available_dtype("dtype", DTYPES[dtype])
    degree = validation.positive_int("degree", degree)
    check_defaults(dtype, ridge=ridge, forgetting=forgetting)
    validation.positive_int("number of monomials", math.comb(task_dim + degree, degree),
                            maximum=MAX_FEATURES)
    return dt, degree, monomials(task_dim, degree)


def polynomial_skill(task: Task, degree: int = 1, dtype: str = "float32",
                     ridge: float = 1e-5, forgetting: float = 1.0) -> Skill:
    """A polynomial of ``degree`` in τ̂ per policy parameter, F = ``task.num_params``.

    Args:
        task: the Task (its bounds scale τ to [-1, 1]).
        degree: the highest total degree of a monomial (1: affine).
        dtype: "float32", or "float64" (inside ``jax.enable_x64``).
        ridge, forgetting: the default params (γ > 0, λ in (0, 1]).

    Returns:
        Skill ``polynomial`` with state ``PolynomialState`` and params ``ELMParams``.
    """
    dt, degree, terms = _checked(task.task_dim, degree, dtype, ridge, forgetting)
    n_features = len(terms)
    low, high = jnp.asarray(task.task_low, dt), jnp.asarray(task.task_high, dt)
    config = dict(degree=degree, dtype=dtype, ridge=ridge, forgetting=forgetting)

    def features(tau):
        """φ(τ̂) (P,): the monomials of τ scaled to [-1, 1]."""
        return monomial_features(scaled_task(tau, low, high), terms)

    def init(key, params: ELMParams) -> PolynomialState:
        del key
        p = jnp.eye(n_features, dtype=dt) / jnp.asarray(params.ridge, dt)
        return PolynomialState(jnp.zeros((task.num_params, n_features), dt), p, jnp.int32(0))

    def predict(state: PolynomialState, tau):
        return state.w_out @ features(tau)

    def update(state: PolynomialState, tau, offset, params: ELMParams) -> PolynomialState:
        offset = checked_offset(offset, task.num_params).astype(dt)
        return rls_update(state, features(tau), offset, jnp.asarray(params.forgetting, dt),
                          jnp.asarray(params.ridge, dt))

    def uncertainty(state: PolynomialState, tau):
        phi = features(tau)
        return phi @ state.p @ phi

    default = ELMParams(jnp.float32(ridge), jnp.float32(forgetting))
    return Skill("polynomial", config, default, init, predict, update, uncertainty,
                 lambda state: jnp.linalg.norm(state.w_out), param_ranges=param_ranges(dtype),
                 count=lambda state, tau: state.n_updates)
