"""Where and how wide a task's search starts, from what the skill knows (beyond the seed).

The seed starts every search at θ_PS with the task's σ₀. Two options here:

* **σ₀ from what PS knows** (``sigma0_rule``): ``"residual"`` sets
  σ₀ = 2·s, with s² an exponential moving average (rate 0.3) of the per-parameter squared
  correction ‖θ* − θ_PS‖²/F of earlier searches; ``"uncertainty"`` scales that by the
  skill's uncertainty at τ relative to its average at the earlier searches,
  σ₀ = 2·s·sqrt(u(τ)/ū). Both are clipped to [``min_fraction``·σ_task, σ_task] and fall
  back to σ_task until a search has been consolidated. A skill that misses by a little
  then pays a small search instead of a full one.
* **a better start** (``start_from_home``): when PS fails, the home θ is rolled out too
  and the search starts from whichever has the higher task reward (from home with the
  task's σ₀). The home rollout is counted (only when PS failed: a sequential algorithm
  would not run it otherwise).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps.tasks.base import finite_or_worst

SIGMA0_RULES = ("task", "residual", "uncertainty")
RATE = 0.3  # of the moving averages
SCALE = 2.0  # σ₀ = SCALE · s


class StartStats(NamedTuple):
    """Moving averages over the tasks whose search result was consolidated."""

    residual2: jax.Array  # () EMA of ‖θ* − θ_PS‖² / F
    uncertainty: jax.Array  # () EMA of the skill's uncertainty u(τ) at those tasks
    count: jax.Array  # () int32, searches averaged so far


def init_stats() -> StartStats:
    return StartStats(jnp.float32(0.0), jnp.float32(0.0), jnp.int32(0))


def initial_sigma(rule: str, stats: StartStats, u_tau, sigma_task, min_fraction: float):
    """σ₀ of a task's search: () from the rule, the stats and u(τ); the task's σ₀ if none."""
    if rule == "task":
        return sigma_task
    sigma = SCALE * jnp.sqrt(stats.residual2)
    if rule == "uncertainty":
        ratio = u_tau / jnp.maximum(stats.uncertainty, jnp.finfo(jnp.float32).tiny)
        sigma = sigma * jnp.sqrt(jnp.where(jnp.isfinite(ratio), ratio, 1.0))
    sigma = jnp.clip(sigma, min_fraction * sigma_task, sigma_task)
    return jnp.where((stats.count > 0) & jnp.isfinite(sigma), sigma, sigma_task)


def update_stats(stats: StartStats, searched, theta_opt, theta_ps, u_tau) -> StartStats:
    """Average in a task whose search (``searched``: () bool) was consolidated."""
    r2 = jnp.mean((theta_opt - theta_ps) ** 2).astype(stats.residual2.dtype)
    u = jnp.asarray(u_tau, stats.uncertainty.dtype)
    first = stats.count == 0
    # an infinite uncertainty (an empty nearest-neighbour memory) says nothing about scale
    u = jnp.where(jnp.isfinite(u), u, jnp.where(first, jnp.nan, stats.uncertainty))
    new = StartStats(jnp.where(first, r2, (1 - RATE) * stats.residual2 + RATE * r2),
                     jnp.where(first | jnp.isnan(stats.uncertainty), u,
                               (1 - RATE) * stats.uncertainty + RATE * u),
                     stats.count + 1)
    return jax.tree.map(lambda a, b: jnp.where(searched, a, b), new, stats)


def choose_start(start_from_home: bool, rollout_reward, tau, theta_ps, home, threshold):
    """Roll out θ_PS (and home, in the same call); returns (r_PS, start θ, its reward,
    started at home). Home is chosen only when PS fails (r_PS < r_th) and home's task
    reward is higher; rewards are finite or −inf."""
    if not start_from_home:
        r_ps = finite_or_worst(rollout_reward(theta_ps[None], tau)[0][0])
        return r_ps, theta_ps, r_ps, jnp.bool_(False)
    r_ps, r_home = finite_or_worst(rollout_reward(jnp.stack([theta_ps, home]), tau)[0])
    at_home = (r_ps < threshold) & (r_home > r_ps)
    return r_ps, jnp.where(at_home, home, theta_ps), jnp.where(at_home, r_home, r_ps), at_home
