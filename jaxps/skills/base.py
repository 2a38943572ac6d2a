"""The skill protocol: a parameterized skill PS as a NamedTuple of pure functions.

A skill maps a task τ (E,) to an offset of the policy parameters from the task's home θ
(F,), and learns from (τ, θ* − θ_home) pairs. Like optax's ``GradientTransformation`` it
is data in, data out: the state is an explicit pytree (the scan carry), the
hyperparameters ``params`` a pytree of arrays (vmappable, ``default_params`` gives them),
and every shape-fixing setting lives in the factory's closure.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax


class Skill(NamedTuple):
    """A parameterized skill.

    Attributes:
        name: registry name (``jaxps.skills.make(name, task, **config)`` rebuilds it).
        config: JSON-able settings of the factory (saved with a skill file).
        default_params: hyperparameters (a NamedTuple of () arrays), e.g. ridge γ.
        init: (key, params) -> state, the empty skill (predicts offset 0: home).
        predict: (state, tau (E,)) -> (F,) offset PS(τ) from home. The built-in skills
            check a concrete τ (finite, real: ValueError/TypeError naming ``tau``); a
            traced τ (under ``jit``/``vmap``) is not checked, and NaN in it gives NaN.
        update: (state, tau (E,), offset (F,), params) -> state, consolidate one pair.
        uncertainty: (state, tau (E,)) -> () how little the skill knows about τ
            (larger = less known; e.g. the ELM's predictive variance factor hᵀPh).
        complexity: (state) -> () model complexity (‖W_out‖ for the ELM).
        param_ranges: {param name: (low, high, why)}: the values ``make_params`` accepts
            (closed interval), with the reason given when it refuses one.
        count: optional (state, tau (E,)) -> () int32, the consolidated pairs that the
            prediction at τ rests on (0: PS predicts home there); a tiled skill counts τ's
            cell. None: the learner counts its consolidated searches instead.
        form: optional (state) -> () int32, which of its forms the skill predicts with
            (``select_skill``'s base), recorded as ``TaskRecord.skill_form`` (None: -1).
    """

    name: str
    config: dict
    default_params: Any
    init: Callable[[jax.Array, Any], Any]
    predict: Callable[[Any, jax.Array], jax.Array]
    update: Callable[[Any, jax.Array, jax.Array, Any], Any]
    uncertainty: Callable[[Any, jax.Array], jax.Array]
    complexity: Callable[[Any], jax.Array]
    param_ranges: dict = {}
    count: Callable[[Any, jax.Array], jax.Array] | None = None
    form: Callable[[Any], jax.Array] | None = None
