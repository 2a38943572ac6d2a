"""σ₀ from what PS knows: a near miss pays a small search, not a full one.

For the searches that follow, where the start is not home,

    σ₀ = 2 · s · sqrt(u(τ) / ū),   clipped to [``min_fraction`` · σ_s, σ_s],

with s² an exponential moving average (rate 0.3) of the per-parameter squared correction
‖θ* − θ_PS‖²/F of the earlier consolidated searches, u(τ) the skill's uncertainty at τ
(OS-ELM: hᵀPh), ū its moving average at those searches and σ_s the search's σ₀. Until a
search has been consolidated, and where the start is home, σ₀ is σ_s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.stages.base import Job, Stage, TaskContext, masked
from jaxps.stages.steps import no_rollout_step

RATE = 0.3  # of the moving averages
SCALE = 2.0  # σ₀ = SCALE · s · sqrt(u / ū)


class Corrections(NamedTuple):
    """Moving averages over the tasks whose search result PS learned (all finite)."""

    residual2: jax.Array  # () EMA of ‖θ* − θ_PS‖² / F
    uncertainty: jax.Array  # () EMA of the skill's finite uncertainties u(τ) at those tasks
    count: jax.Array  # () int32, searches averaged so far
    uncertainty_count: jax.Array  # () int32, of those with a finite u(τ)


def sigma_from(stats: Corrections, u_tau, sigma_search, min_fraction: float):
    """() σ₀ of the module doc (u(τ)/ū taken as 1 where either is not known)."""
    ratio = u_tau / jnp.maximum(stats.uncertainty, jnp.finfo(jnp.float32).tiny)
    known = (stats.uncertainty_count > 0) & jnp.isfinite(ratio)
    sigma = SCALE * jnp.sqrt(stats.residual2) * jnp.sqrt(jnp.where(known, ratio, 1.0))
    sigma = jnp.clip(sigma, min_fraction * sigma_search, sigma_search)
    return jnp.where((stats.count > 0) & jnp.isfinite(sigma), sigma, sigma_search)


def _ema(old, new, first):
    return jnp.where(first, new, (1 - RATE) * old + RATE * new)


def averaged_in(stats: Corrections, theta_opt, theta_ps, u_tau) -> Corrections:
    """The averages with one more consolidated search (θ* (F,), θ_PS (F,), u(τ) ()); an
    infinite u(τ) (an empty nearest-neighbour memory) says nothing about scale."""
    r2 = jnp.mean((theta_opt - theta_ps) ** 2).astype(stats.residual2.dtype)
    u = jnp.asarray(u_tau, stats.uncertainty.dtype)
    finite = jnp.isfinite(u)
    uncertainty = jnp.where(finite, _ema(stats.uncertainty, jnp.where(finite, u, 0.0),
                                         stats.uncertainty_count == 0), stats.uncertainty)
    return Corrections(_ema(stats.residual2, r2, stats.count == 0), uncertainty,
                       stats.count + 1, stats.uncertainty_count + finite)


def uncertainty_sigma0(min_fraction: float = 0.05) -> Stage:
    """The stage ``sigma0`` (see the module doc): it sets ``Job.sigma0``, no rollout.

    Args:
        min_fraction: the lower clip of σ₀, as a fraction of the search's σ₀, in (0, 1].
    """
    if not 0.0 < validation.positive_float("sigma0 min_fraction", min_fraction) <= 1.0:
        raise ValueError(f"sigma0 min_fraction must be in (0, 1], got {min_fraction!r}")

    def init(key, parts):
        del key, parts
        return Corrections(jnp.float32(0.0), jnp.float32(0.0), jnp.int32(0), jnp.int32(0))

    def update(key, job: Job, ctx: TaskContext, state: Corrections):
        del key
        sigma = sigma_from(state, ctx.uncertainty, ctx.search_params.sigma0, min_fraction)
        return job._replace(sigma0=jnp.where(job.from_home, job.sigma0, sigma))

    def learn(state: Corrections, job: Job, ctx: TaskContext, into_ps):
        new = averaged_in(state, job.theta, ctx.theta_ps, ctx.uncertainty)
        return masked(into_ps & (job.generations > 0), new, state)

    return Stage("sigma0", options={"min_fraction": min_fraction}, init=init, learn=learn,
                 steps=lambda parts: (no_rollout_step(update),))
