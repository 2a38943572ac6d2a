"""The ELM skill (the thesis's Eq. 3.2): PS(τ) = W_out σ(W_inp τ̂ + b), by regularized OS-ELM.

Uncertainty is the predictive variance factor hᵀPh of the recursive least squares it
keeps (P = (γI + Σ h hᵀ)⁻¹ with forgetting 1): 1/γ·‖h‖² for an empty skill, falling as
tasks near τ are consolidated. The equations are in ``jaxps.elm``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.elm import ELMState, make_elm, readout_norm
from jaxps.skills.base import Skill
from jaxps.tasks.base import Task

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


class ELMParams(NamedTuple):
    """Hyperparameters of the ELM skill (vmappable)."""

    ridge: jax.Array  # () γ of the ridge regression; P₀ = I/γ
    forgetting: jax.Array  # () OS-ELM forgetting factor λ in (0, 1]


def elm_skill(task: Task, n_hidden: int = 30, input_scale: float = 2.0,
              bias_scale: float = 1.0, dtype: str = "float32", ridge: float = 1e-5,
              forgetting: float = 1.0) -> Skill:
    """An ELM readout over ``task``'s task space, F = ``task.num_params`` outputs.

    Args:
        task: the Task (its bounds scale τ to [-1, 1]; its F sizes the readout).
        n_hidden: hidden units N_H.
        input_scale, bias_scale: W_inp ~ U(±input_scale), b ~ U(±bias_scale).
        dtype: "float32", or "float64" (inside ``jax.enable_x64``) for tiny γ or very
            many updates.
        ridge, forgetting: the default params (γ > 0, λ in (0, 1]).

    Returns:
        Skill ``elm`` with state ``ELMState`` and params ``ELMParams``.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    validation.available_dtype("dtype", DTYPES[dtype])
    check_defaults(dtype, ridge=ridge, forgetting=forgetting)
    elm = make_elm(task.task_low, task.task_high, n_hidden, task.num_params, input_scale,
                   bias_scale, dtype=DTYPES[dtype])
    config = dict(n_hidden=n_hidden, input_scale=input_scale, bias_scale=bias_scale,
                  dtype=dtype, ridge=ridge, forgetting=forgetting)

    def init(key, params: ELMParams) -> ELMState:
        return elm.init(key, params.ridge)

    def update(state: ELMState, tau, offset, params: ELMParams) -> ELMState:
        return elm.update(state, tau, offset, params.forgetting, params.ridge)

    def uncertainty(state: ELMState, tau):
        h = elm.features(state, tau)
        return h @ state.p @ h

    default = ELMParams(jnp.float32(ridge), jnp.float32(forgetting))
    return Skill("elm", config, default, init, elm.predict, update, uncertainty, readout_norm,
                 param_ranges=param_ranges(dtype), count=lambda state, tau: state.n_updates)


def check_defaults(dtype: str, **params) -> None:
    """ValueError (TypeError) naming a default param outside ``param_ranges(dtype)``."""
    for name, value in params.items():
        low, high, why = param_ranges(dtype)[name]
        if not low <= validation.finite_float(name, value) <= high:
            raise ValueError(f"{name} must be in [{low}, {high}], got {value!r}: {why}")


MIN_RIDGE = {"float32": 1e-6, "float64": 1e-12}
MIN_FORGETTING = 0.5


def param_ranges(dtype: str) -> dict:
    """What the OS-ELM update keeps finite and positive definite (tested in
    tests/test_reliability.py): below these, P₀ = I/γ or its growth by 1/λ per update
    outruns the float type."""
    return {
        "ridge": (MIN_RIDGE[dtype], 1e6, f"in {dtype} the RLS matrix P₀ = I/γ loses "
                  "positive definiteness for smaller γ (use dtype='float64' inside "
                  "jax.enable_x64 for γ down to 1e-12)"),
        "forgetting": (MIN_FORGETTING, 1.0, "below 0.5 a sample's weight halves with every "
                       "update, and the skill forgets faster than a task sequence teaches it"),
    }
