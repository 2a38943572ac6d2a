"""Locally weighted regression: a polynomial fit around each query task.

Where the map τ → θ* bends (an inverse kinematics over a whole opening), one low-degree
polynomial is biased and a high-degree one needs many pairs; a local fit is both: at a
query τ, the pairs of a memory (the last ``capacity``) are weighted by their distance to
τ in the scaled task space τ̂ ∈ [-1, 1]^E and a polynomial of ``degree`` (1: affine) in τ̂
is fit by weighted ridge regression with a Gaussian kernel of fixed bandwidth (locally
weighted regression, Atkeson, Moore & Schaal 1997; Cleveland's LOESS takes a
nearest-neighbour span instead):

    w_i = exp(−‖τ̂_i − τ̂‖² / (2 h²)),   W = diag(w),   A(τ) = Φᵀ W Φ + γ I,
    PS(τ) = φ(τ̂)ᵀ A(τ)⁻¹ Φᵀ W Y,          u(τ) = φ(τ̂)ᵀ A(τ)⁻¹ φ(τ̂),

Φ (n, P) the monomials of the remembered tasks (``jaxps.skills.polynomial``), Y (n, F)
their offsets, h the ``bandwidth``. Near many pairs PS follows their local trend; where
none are near, A → γI, u grows to ‖φ‖²/γ and PS falls back to home (offset 0). An update
only stores the pair; predict solves one P × P system. Count is the pairs remembered.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.skills.base import Skill
from jaxps.skills.polynomial import (
    MAX_FEATURES,
    checked_offset,
    monomial_features,
    monomials,
    scaled_task,
)
from jaxps.tasks.base import Task

MIN_BANDWIDTH = 1e-6
MAX_ENTRIES = 2**24  # capacity × P: Φ (C, P) is built at every query


class LocalState(NamedTuple):
    """The memory of pairs."""

    taus: jax.Array  # (C, E) consolidated tasks scaled to [-1, 1] (min(count, C) rows valid)
    offsets: jax.Array  # (C, F) their θ* − θ_home
    count: jax.Array  # () int32, pairs consolidated so far


class LocalParams(NamedTuple):
    """The local skill has no vmappable hyperparameters (h, γ are settings)."""


def _checked(degree, bandwidth, ridge, capacity, task_dim) -> list[tuple[int, ...]]:
    """``local_skill``'s settings validated (ValueError naming one); the monomials."""
    degree = validation.positive_int("local degree", degree)
    n_terms = validation.positive_int("number of monomials",
                                      math.comb(task_dim + degree, degree), maximum=MAX_FEATURES)
    if validation.positive_float("local bandwidth", bandwidth) < MIN_BANDWIDTH:
        raise ValueError(f"local bandwidth must be >= {MIN_BANDWIDTH} (2h² underflows "
                         f"float32 below), got {bandwidth!r}")
    validation.positive_float("local ridge", ridge)
    validation.positive_int("local capacity", capacity, maximum=MAX_ENTRIES // n_terms)
    return monomials(task_dim, degree)


def local_system(state: LocalState, t, terms, bandwidth: float, ridge: float):
    """(A (P, P), ΦᵀW (P, C), φ(τ̂) (P,)) of the weighted fit at τ̂ = ``t`` (E,)."""
    phi = jax.vmap(lambda x: monomial_features(x, terms))(state.taus)
    valid = jnp.arange(state.taus.shape[0]) < state.count
    w = jnp.where(valid, jnp.exp(-jnp.sum((state.taus - t) ** 2, axis=1)
                                 / (2 * bandwidth**2)), 0.0)
    phi_w = (phi * w[:, None]).T
    a = phi_w @ phi + ridge * jnp.eye(len(terms), dtype=phi.dtype)
    return a, phi_w, monomial_features(t, terms)


def local_skill(task: Task, degree: int = 1, bandwidth: float = 0.3, ridge: float = 1e-3,
                capacity: int = 500) -> Skill:
    """Locally weighted regression over ``task``'s scaled task space (see the module doc):
    Skill ``local`` with state ``LocalState`` and no params.

    Args:
        task: the Task (its bounds scale τ to [-1, 1]; F sizes the output).
        degree: the local polynomial's degree (1: a local affine map).
        bandwidth: h, the weights' length scale in τ̂ (the task box is 2 wide).
        ridge: γ > 0 of the weighted ridge regression.
        capacity: pairs kept; when full, the oldest is overwritten.

    Returns:
        Skill ``local``; ValueError naming a bad setting, a τ or offset of the wrong shape.
    """
    terms = _checked(degree, bandwidth, ridge, capacity, task.task_dim)
    low = jnp.asarray(task.task_low, jnp.float32)
    high = jnp.asarray(task.task_high, jnp.float32)
    config = dict(degree=degree, bandwidth=bandwidth, ridge=ridge, capacity=capacity)

    def scaled(tau):
        return scaled_task(tau, low, high)

    def init(key, params) -> LocalState:
        del key, params
        return LocalState(jnp.zeros((capacity, task.task_dim), jnp.float32),
                          jnp.zeros((capacity, task.num_params), jnp.float32), jnp.int32(0))

    def predict(state: LocalState, tau):
        a, phi_w, phi = local_system(state, scaled(tau), terms, bandwidth, ridge)
        return jnp.linalg.solve(a, phi) @ (phi_w @ state.offsets)

    def update(state: LocalState, tau, offset, params) -> LocalState:
        del params
        offset = checked_offset(offset, task.num_params)
        i = state.count % capacity
        return LocalState(state.taus.at[i].set(scaled(tau)),
                          state.offsets.at[i].set(offset.astype(jnp.float32)),
                          state.count + 1)

    def uncertainty(state: LocalState, tau):
        a, _, phi = local_system(state, scaled(tau), terms, bandwidth, ridge)
        return phi @ jnp.linalg.solve(a, phi)

    return Skill("local", config, LocalParams(), init, predict, update, uncertainty,
                 lambda state: jnp.float32(0.0),  # no readout
                 count=lambda state, tau: jnp.minimum(state.count, capacity))
