"""A skill that picks its form from its data: several fits side by side, the best so far
predicts.

Which regression generalizes best depends on the family: an affine map where θ* is
linear in τ, a quadratic where it bends once, a local fit or an ELM where it bends over
the box. This skill keeps every base fit of ``bases`` (default: the ELM, polynomials of
degree 1 and 2, locally weighted regression) learning the same pairs, and scores each by
its prequential error, the error of predicting a pair before learning it (Dawid 1984; an
online estimate of generalization error that needs no held-out pairs):

    e_b ← λ_e e_b + (1 − λ_e) · mean_f (PS_b(τ_i) − y_i)²_f,    PS(τ) = PS_{b*}(τ),
    b* = argmin_b e_b   (the first of equals: an empty skill predicts with the first base),

y_i = θ*_i − θ_home the pair's offset (F,), e_b the first pair's error at the first
update, λ_e = ``error_decay`` (recent pairs count more, so a flexible fit takes over once
it has the data to). ``uncertainty`` and ``complexity``
are b*'s; ``form(state)`` is b*, recorded per task as ``TaskRecord.skill_form``. Bases that
take the ELM's params (ridge γ, forgetting λ) share this skill's; others keep their own
defaults.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.skills.base import Skill
from jaxps.skills.elm import ELMParams, check_defaults, param_ranges
from jaxps.tasks.base import Task

DEFAULT_BASES = ({"name": "elm"}, {"name": "polynomial", "degree": 1},
                 {"name": "polynomial", "degree": 2}, {"name": "local"})


class SelectState(NamedTuple):
    """The base fits and their scores."""

    bases: tuple  # each base's state, in the order of ``bases``
    errors: jax.Array  # (B,) e_b, the discounted prequential squared error of each base
    n_updates: jax.Array  # () int32, pairs consolidated so far


def _built(task: Task, bases, ridge: float, forgetting: float) -> list[Skill]:
    """The base skills from their specs (the skill registry), checked."""
    from jaxps import skills  # (the registry imports this module)

    if isinstance(bases, (str, dict)) or len(bases) < 1:
        raise ValueError(f"select bases must be a list of skill specs {{'name': ...}}, got "
                         f"{bases!r}")
    built = []
    for spec in bases:
        if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
            raise ValueError(f"select bases: each is a skill spec {{'name': ...}}, got {spec!r}")
        if spec["name"] in ("select", "tiled"):
            raise ValueError(f"select bases: {spec['name']!r} cannot be a base")
        options = {k: v for k, v in spec.items() if k != "name"}
        base = skills.make(spec["name"], task, **options)
        if isinstance(base.default_params, ELMParams):
            base = base._replace(default_params=ELMParams(jnp.float32(ridge),
                                                          jnp.float32(forgetting)))
        built.append(base)
    return built


def select_skill(task: Task, bases=DEFAULT_BASES, error_decay: float = 0.7,
                 ridge: float = 1e-5, forgetting: float = 1.0) -> Skill:
    """The skill of the module doc over ``bases``.

    Args:
        task: the Task.
        bases: skill specs ``{"name": ..., **config}`` of the registry.
        error_decay: λ_e in [0, 1) of the prequential error (0: the last pair alone).
        ridge, forgetting: the default params, passed to the bases that take ELMParams.

    Returns:
        Skill ``select`` with state ``SelectState`` and params ``ELMParams``.
    """
    decay = validation.finite_float("select error_decay", error_decay)
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"select error_decay must be in [0, 1), got {error_decay!r}")
    check_defaults("float32", ridge=ridge, forgetting=forgetting)
    if not isinstance(bases, (str, dict)):
        bases = [dict(spec) if isinstance(spec, dict) else spec for spec in bases]
    built = _built(task, bases, ridge, forgetting)
    config = dict(bases=bases, error_decay=decay, ridge=ridge, forgetting=forgetting)

    def params_of(base: Skill, params: ELMParams) -> Any:
        return params if isinstance(base.default_params, ELMParams) else base.default_params

    def init(key, params: ELMParams) -> SelectState:
        keys = jax.random.split(key, len(built))
        fits = tuple(b.init(k, params_of(b, params))
                     for b, k in zip(built, keys, strict=True))
        return SelectState(fits,
                           jnp.zeros((len(built),), jnp.float32), jnp.int32(0))

    def form(state: SelectState) -> jax.Array:
        """() int32, b*: the base of the least error so far (the first of equals)."""
        return jnp.argmin(state.errors).astype(jnp.int32)

    def each(state: SelectState, fn) -> jax.Array:
        return jnp.stack([jnp.asarray(fn(b, s), jnp.float32)
                          for b, s in zip(built, state.bases, strict=True)])

    def predict(state: SelectState, tau):
        return each(state, lambda b, s: b.predict(s, tau))[form(state)]

    def update(state: SelectState, tau, offset, params: ELMParams) -> SelectState:
        predictions = each(state, lambda b, s: b.predict(s, tau))  # (B, F), before learning
        offset = jnp.asarray(offset, jnp.float32)
        error = jnp.mean((predictions - offset) ** 2, axis=-1)
        error = jnp.where(jnp.isfinite(error), error, jnp.inf)
        errors = jnp.where(state.n_updates == 0, error, decay * state.errors
                           + (1 - decay) * error)
        new = tuple(b.update(s, tau, offset, params_of(b, params))
                    for b, s in zip(built, state.bases, strict=True))
        return SelectState(new, errors, state.n_updates + 1)

    def uncertainty(state: SelectState, tau):
        return each(state, lambda b, s: b.uncertainty(s, tau))[form(state)]

    def complexity(state: SelectState):
        return each(state, lambda b, s: b.complexity(s))[form(state)]

    return Skill("select", config, ELMParams(jnp.float32(ridge), jnp.float32(forgetting)),
                 init, predict, update, uncertainty, complexity,
                 param_ranges=param_ranges("float32"),
                 count=lambda state, tau: state.n_updates, form=form)
