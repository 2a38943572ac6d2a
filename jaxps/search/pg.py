"""Likelihood-ratio policy search (REINFORCE / PGPE-style) on a Gaussian over θ.

The search distribution is N(μ, diag σ²) with σ = exp(s). A generation samples
θ_i = μ + σ ⊙ ε_i (antithetic pairs ±ε when Nλ is even), scores them, and shapes the
objective into centred ranks u_i ∈ [−½, ½] (Wierstra et al. 2014). The likelihood-ratio
gradients of J = E[u] in the coordinates z = (θ − μ)/σ and s = log σ are (Williams 1992;
Sehnke et al. 2010)

    g_z = (1/N) Σ u_i ε_i,        g_s = (1/N) Σ u_i (ε_i² − 1),

Any ``optax.GradientTransformation`` turns −g_z (optax minimizes) into a step Δz and the
mean moves by σ ⊙ Δz, so its steps shrink with the distribution as it contracts; log σ
takes the plain step s ← s + η_s g_s. (One adaptive optimizer for both would shrink σ at
its fixed step length per generation, faster than the mean can travel: premature
convergence on a sphere started far away.)
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxps import validation
from jaxps.search.base import Optimizer, Search, make_search


class PGState(NamedTuple):
    """The search distribution and the optax state."""

    mean: jax.Array  # (F,) μ
    log_std: jax.Array  # (F,) s = log σ
    opt_state: Any  # optax state of the (Δz, Δs) transformation


def centered_ranks(objective: jax.Array) -> jax.Array:
    """Ranks of ``objective`` (N,) scaled to [−½, ½]; ties broken by position."""
    n = objective.shape[0]
    ranks = jnp.zeros((n,), objective.dtype).at[jnp.argsort(objective)].set(
        jnp.arange(n, dtype=objective.dtype))
    return ranks / (n - 1) - 0.5


def pg_optimizer(num_dims: int, pop_size: int, optimizer: optax.GradientTransformation,
                 std_learning_rate: float, antithetic: bool = True) -> Optimizer:
    """The ask-tell core of ``pg_search``."""
    half = pop_size // 2 if antithetic else pop_size

    def init(key, mean, params) -> PGState:
        del key
        mean = jnp.asarray(mean)
        log_std = jnp.full((num_dims,), jnp.log(params.sigma0), mean.dtype)
        return PGState(mean, log_std, optimizer.init(jnp.zeros_like(mean)))

    def ask(key, state: PGState, params):
        del params
        eps = jax.random.normal(key, (half, num_dims))
        if antithetic:
            eps = jnp.concatenate([eps, -eps])
        return state.mean + jnp.exp(state.log_std) * eps, state

    def tell(key, thetas, objective, state: PGState, params) -> PGState:
        del key
        std = jnp.exp(state.log_std)
        eps = (thetas - state.mean) / std
        u = centered_ranks(objective)
        g_z = u @ eps / thetas.shape[0]
        g_s = u @ (eps**2 - 1.0) / thetas.shape[0]
        dz, opt_state = optimizer.update(-g_z, state.opt_state, state.mean)
        return PGState(state.mean + std * dz, state.log_std + std_learning_rate * g_s, opt_state)

    return Optimizer(init, ask, tell)


def pg_search(num_dims: int, pop_size: int = 16, max_generations: int = 100,
              optimizer: optax.GradientTransformation | None = None,
              learning_rate: float = 0.2, std_learning_rate: float = 0.3,
              sigma0: float | None = None, antithetic: bool = True,
              polish_generations: int = 0, solved_first: bool = False) -> Search:
    """REINFORCE / PGPE-style search with a diagonal Gaussian, updated by optax.

    Args:
        num_dims: F.
        pop_size: Nλ (even when ``antithetic``).
        max_generations: generation cap.
        optimizer: any optax transformation of the mean's step Δz (log σ takes the plain
            step below); default ``optax.adam(learning_rate)``.
        learning_rate: used by the default optimizer only (steps in units of σ).
        std_learning_rate: η_s of the log-σ step s ← s + η_s g_s.
        sigma0: the search's initial σ (``SearchParams.sigma0``); None: the task's.
        antithetic: sample mirrored pairs ±ε (lower-variance gradients).
        polish_generations, solved_first: see ``jaxps.search.base.make_search``.

    Returns:
        Search named ``pg``.
    """
    validation.switch("solved_first", solved_first, allow_none=False)
    validation.switch("antithetic", antithetic, allow_none=False)
    if sigma0 is not None:  # make_search checks it too, after the optimizer is built
        validation.positive_float("sigma0", sigma0)
    num_dims = validation.positive_int("search num_dims", num_dims)
    pop_size = validation.positive_int("search pop_size", pop_size, minimum=2, maximum=100_000)
    if antithetic and pop_size % 2:
        raise ValueError(f"pop_size must be even for antithetic sampling, got {pop_size}")
    std_learning_rate = validation.positive_float("std_learning_rate", std_learning_rate)
    config = dict(pop_size=pop_size, max_generations=max_generations, sigma0=sigma0,
                  std_learning_rate=std_learning_rate, antithetic=antithetic,
                  polish_generations=polish_generations)
    if optimizer is None:
        optimizer = optax.adam(validation.positive_float("learning_rate", learning_rate))
        config["learning_rate"] = learning_rate
    elif not (callable(getattr(optimizer, "init", None))
              and callable(getattr(optimizer, "update", None))):
        raise TypeError(f"optimizer must be an optax.GradientTransformation (e.g. "
                        f"optax.adam(0.2)) or None, got {type(optimizer).__name__} "
                        f"{optimizer!r:.60}")
    else:
        config["optimizer"] = "custom"  # not rebuildable from the config alone
    core = pg_optimizer(num_dims, pop_size, optimizer, std_learning_rate, antithetic)
    return make_search("pg", config, core, num_dims, pop_size, max_generations, sigma0,
                       polish_generations, solved_first)
