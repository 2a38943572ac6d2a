"""Where and how wide a task's search starts, from what the skill knows (beyond the seed).

The seed starts every search at θ_PS with the task's σ₀. Two options here:

* **σ₀ from what PS knows** (``sigma0_rule``): ``"residual"`` sets
  σ₀ = 2·s, with s² an exponential moving average (rate 0.3) of the per-parameter squared
  correction ‖θ* − θ_PS‖²/F of earlier searches; ``"uncertainty"`` scales that by the
  skill's uncertainty at τ relative to its average at the earlier searches,
  σ₀ = 2·s·sqrt(u(τ)/ū). Both are clipped to [``min_fraction``·σ_task, σ_task] and fall
  back to σ_task until a search has been consolidated. A skill that misses by a little
  then pays a small search instead of a full one.
* **a better start** (``start_from_home``, ``start_from_nearest``): when PS fails, the
  home θ and/or the θ* of the nearest task solved so far (in τ; in τ's cell for a tiled
  skill) are rolled out too, and the search starts from whichever has the highest task
  reward (from home with the search's σ₀, ``params.search.sigma0``; from the nearest θ*
  with the rule's σ₀); a start
  that already reaches r_th is the task's solution (no search). These rollouts are
  counted where a search is due (PS failed, or mode "always": a sequential algorithm
  would not run them otherwise).
* **a search shaped by earlier corrections** (``search_shape`` w): the search starts with
  the covariance C₀ = (1 − β)·I + β·F·M/n instead of I, where M = Σ d̂ d̂ᵀ sums the unit
  directions d̂ = (θ* − start)/‖θ* − start‖ that the n earlier consolidated searches moved,
  and β = w·n/(n + n₀), n₀ = 5; it applies, and learns, only where PS knows something at
  τ (a search from an empty PS moves from home to a solution, not along PS's errors;
  where PS knows something, a search from home, or restarted there, is shaped and
  learned from too). CMA-ES learns a covariance at rates of order 1/F² per generation
  (a few percent over a short search); this hands it what earlier tasks taught. It is
  run as a search over u with θ = start + A u, A = C₀^½ (CMA-ES is invariant under this
  change of variables: this is CMA-ES from C₀); any other search runs preconditioned
  by A the same way.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps.tasks.base import finite_or_worst

SIGMA0_RULES = ("task", "residual", "uncertainty")
# where a task's search started (``TaskRecord.from_home`` / ``from_nearest``)
START_PS, START_HOME, START_NEAREST, START_MANIFOLD = 0, 1, 2, 3
RATE = 0.3  # of the moving averages
SCALE = 2.0  # σ₀ = SCALE · s
SHAPE_PRIOR_COUNT = 5.0  # n₀ of the search shape's β = w·n/(n + n₀)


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


class SearchShape(NamedTuple):
    """The directions earlier consolidated searches moved (``search_shape``)."""

    moments: jax.Array  # (F, F) M = Σ d̂ d̂ᵀ
    count: jax.Array  # () int32, n


def init_shape(num_params: int) -> SearchShape:
    return SearchShape(jnp.zeros((num_params, num_params), jnp.float32), jnp.int32(0))


def update_shape(shape: SearchShape, searched, theta_opt, start) -> SearchShape:
    """Add the direction d̂ = (θ* − start)/‖θ* − start‖ of a consolidated search
    (``searched``: () bool; a search that did not move adds nothing)."""
    d = (theta_opt - start).astype(shape.moments.dtype)
    norm = jnp.linalg.norm(d)
    add = searched & (norm > 0)
    d = d / jnp.where(add, norm, 1.0)
    return SearchShape(jnp.where(add, shape.moments + jnp.outer(d, d), shape.moments),
                       shape.count + add)


def shape_transform(shape: SearchShape, weight: float, apply=True):
    """(A, A⁻¹), both (F, F) symmetric, with A = C₀^½ and C₀ = (1 − β)·I + β·F·M/n,
    β = weight·n/(n + n₀) (C₀ = I while n = 0 or where not ``apply``; tr C₀ = F, so σ₀
    keeps its scale)."""
    f = shape.moments.shape[0]
    n = shape.count.astype(shape.moments.dtype)
    beta = jnp.where(apply, weight * n / (n + SHAPE_PRIOR_COUNT), 0.0)
    cov = (1 - beta) * jnp.eye(f) + beta * f * shape.moments / jnp.maximum(n, 1)
    eigval, eigvec = jnp.linalg.eigh(cov)
    root = jnp.sqrt(jnp.maximum(eigval, (1 - weight) * 1e-3))  # C₀ ≥ (1 − β)·I anyway
    return (eigvec * root) @ eigvec.T, (eigvec / root) @ eigvec.T


def choose_start(rollout_reward, tau, theta_ps, threshold, alternatives=()):
    """Roll out θ_PS and the alternative starts in one call; pick where the search starts.

    Args:
        theta_ps: (F,) the skill's prediction.
        alternatives: ((θ (F,), source, available () bool), ...): e.g. home
            (``START_HOME``) and the nearest solved task's θ* (``START_NEAREST``); one
            not available is never chosen.

    Returns:
        (r_PS, start θ, its task reward, source ``START_*``). An alternative is chosen only
        when PS fails (r_PS < r_th) and its task reward is higher (the first of the best);
        rewards are finite or −inf.
    """
    thetas = jnp.stack([theta_ps, *(alt[0] for alt in alternatives)])
    rewards = finite_or_worst(rollout_reward(thetas, tau)[0])
    r_ps = rewards[0]
    if not alternatives:
        return r_ps, theta_ps, r_ps, jnp.int32(START_PS)
    available = jnp.stack([jnp.asarray(alt[2]) for alt in alternatives])
    r_alt = jnp.where(available, rewards[1:], -jnp.inf)
    i = jnp.argmax(r_alt)
    switch = (r_ps < threshold) & (r_alt[i] > r_ps)
    source = jnp.asarray([alt[1] for alt in alternatives], jnp.int32)[i]
    return (r_ps, jnp.where(switch, thetas[1 + i], theta_ps), jnp.where(switch, r_alt[i], r_ps),
            jnp.where(switch, source, START_PS))
