"""Policy search: CMA-ES (Hansen 2016) through evosax, maximizing a reward.

One search is a ``lax.while_loop`` over generations. Each generation asks evosax for Nλ
candidates, scores all of them in one call of ``objective_fn`` and tells evosax the
negated objective (evosax minimizes). The search stops when the best candidate so far
reaches the reward threshold or after ``max_generations``. Under ``vmap`` JAX runs the
loop until every search in the batch has stopped and freezes the state of those that
stopped (the batched while-loop selects the old carry for them), so a finished search
neither changes nor counts rollouts: rollouts = generations × Nλ, per search.

Non-finite objectives (a blown-up simulation, an extreme θ) are ranked worst.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from evosax.algorithms import CMA_ES

from jaxps import validation

# Fitness given to evosax for a non-finite objective; evosax minimizes.
WORST_FITNESS = 1e30


class SearchResult(NamedTuple):
    """Outcome of one search."""

    theta: jax.Array  # (F,) best candidate by objective (the start point if none beat it)
    objective: jax.Array  # () its objective (regularized reward)
    reward: jax.Array  # () its task reward
    solved: jax.Array  # () bool, reward >= threshold
    n_generations: jax.Array  # () int32
    n_rollouts: jax.Array  # () int32, n_generations * pop_size
    best_reward_history: jax.Array  # (G,) task reward of the best-so-far after each generation


class SearchCarry(NamedTuple):
    """State of one search between generations (the while-loop carry)."""

    generation: jax.Array  # () int32, generations run
    es_state: object  # evosax CMA-ES state
    key: jax.Array
    best_theta: jax.Array  # (F,)
    best_objective: jax.Array  # ()
    best_reward: jax.Array  # ()
    history: jax.Array  # (G,) best reward after each generation
    done: jax.Array  # () bool


class CMASearch(NamedTuple):
    """A CMA-ES search closed over its static sizes.

    ``run(key, objective_fn, mean, sigma0, reward_threshold, start, start_done)``:
        key: PRNG key.
        objective_fn: thetas (N, F) -> (objective (N,), reward (N,)); maximized.
        mean: (F,) initial mean (θ_PS, or the home posture).
        sigma0: () initial step size.
        reward_threshold: () stop once the best candidate's reward reaches it.
        start: (objective, reward) of ``mean`` itself, the initial best.
        start_done: () bool, skip the search (0 generations, 0 rollouts).

    ``init(key, mean, sigma0, start, start_done) -> SearchCarry`` and
    ``generation(carry, objective_fn, sigma0, reward_threshold) -> SearchCarry`` are the
    two halves of ``run`` (one generation = ask, score Nλ rollouts, tell, bookkeeping).
    """

    num_dims: int
    pop_size: int
    max_generations: int
    init: Callable[..., SearchCarry]
    generation: Callable[..., SearchCarry]
    run: Callable[..., SearchResult]


def default_pop_size(num_dims: int) -> int:
    """Hansen's default population size 4 + floor(3 ln F)."""
    return 4 + int(math.floor(3 * math.log(num_dims)))


def make_cma_search(num_dims: int, pop_size: int | None = None, max_generations: int = 100):
    """Build a CMA-ES search for F = ``num_dims`` parameters.

    Args:
        num_dims: F.
        pop_size: Nλ; default 4 + floor(3 ln F).
        max_generations: generation cap G.

    Returns:
        CMASearch; its ``run`` works under ``jit`` and ``vmap``.
    """
    num_dims = validation.positive_int("search num_dims", num_dims)
    max_generations = validation.positive_int("search max_generations", max_generations)
    if pop_size is None:
        pop_size = default_pop_size(num_dims)
    pop_size = validation.positive_int("search pop_size", pop_size, minimum=2)
    strategy = CMA_ES(population_size=pop_size, solution=jnp.zeros((num_dims,)))
    base_params = strategy.default_params

    def es_params(sigma0):
        return base_params.replace(std_init=jnp.asarray(sigma0, jnp.float32))

    def init(key, mean, sigma0, start, start_done=False) -> SearchCarry:
        key, k_init = jax.random.split(key)
        es_state = strategy.init(k_init, mean, es_params(sigma0))
        start_obj, start_rew = (jnp.asarray(v, jnp.float32) for v in start)
        start_obj = jnp.where(jnp.isfinite(start_obj), start_obj, -jnp.inf)
        start_rew = jnp.where(jnp.isfinite(start_rew), start_rew, -jnp.inf)
        return SearchCarry(jnp.int32(0), es_state, key, mean, start_obj, start_rew,
                           jnp.full((max_generations,), start_rew), jnp.asarray(start_done))

    def generation(carry: SearchCarry, objective_fn, sigma0, reward_threshold) -> SearchCarry:
        params = es_params(sigma0)
        key, k_ask, k_tell = jax.random.split(carry.key, 3)
        thetas, es_state = strategy.ask(k_ask, carry.es_state, params)
        objective, reward = objective_fn(thetas)
        objective = jnp.where(jnp.isfinite(objective), objective, -jnp.inf)
        reward = jnp.where(jnp.isfinite(reward), reward, -jnp.inf)
        fitness = jnp.where(jnp.isfinite(objective), -objective, WORST_FITNESS)
        es_state, _ = strategy.tell(k_tell, thetas, fitness, es_state, params)
        i = jnp.argmax(objective)
        better = objective[i] > carry.best_objective
        best_theta = jnp.where(better, thetas[i], carry.best_theta)
        best_obj = jnp.where(better, objective[i], carry.best_objective)
        best_rew = jnp.where(better, reward[i], carry.best_reward)
        history = jnp.where(jnp.arange(max_generations) >= carry.generation, best_rew,
                            carry.history)
        return SearchCarry(carry.generation + 1, es_state, key, best_theta, best_obj, best_rew,
                           history, best_rew >= reward_threshold)

    def run(
        key, objective_fn, mean, sigma0, reward_threshold, start, start_done=False
    ) -> SearchResult:
        carry = init(key, mean, sigma0, start, start_done)
        carry = jax.lax.while_loop(
            lambda c: (c.generation < max_generations) & ~c.done,
            lambda c: generation(c, objective_fn, sigma0, reward_threshold),
            carry,
        )
        return SearchResult(
            theta=carry.best_theta,
            objective=carry.best_objective,
            reward=carry.best_reward,
            solved=carry.best_reward >= reward_threshold,
            n_generations=carry.generation,
            n_rollouts=carry.generation * pop_size,
            best_reward_history=carry.history,
        )

    return CMASearch(num_dims, pop_size, max_generations, init, generation, run)
