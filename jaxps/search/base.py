"""The policy-search protocol and the loop every search shares.

A search maximizes an objective over θ (F,) with a distribution-based optimizer, one
generation at a time: ask Nλ candidates, score all of them in ONE call of
``objective_fn``, tell the optimizer. ``make_search`` wraps an ask-tell ``Optimizer`` in
the bookkeeping every search needs, so that any optimizer gets the same accounting:

* it stops when the best candidate's *task reward* reaches r_th (after
  ``polish_generations`` more, if set), after ``max_generations``, or where a caller's
  ``stop(carry)`` holds (``run_search``); the best is the candidate of the highest
  objective (once the best solves the task, only another that solves it replaces it), or
  (``solved_first``) of the highest objective among those that solve the task, if any do;
* rollouts = generations × Nλ; non-finite objectives rank worst (−inf);
* under ``vmap`` the ``lax.while_loop`` runs until every search of the batch stopped and
  keeps the carry of a stopped one unchanged, so it neither changes nor counts rollouts.

σ₀ is ``SearchParams.sigma0``; ``search_params`` resolves it in one place (a value given,
else the search's ``sigma0`` option, else the task's).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation


class SearchParams(NamedTuple):
    """Hyperparameters every search takes (vmappable)."""

    sigma0: jax.Array  # () initial step size, in the units of the space searched


class Optimizer(NamedTuple):
    """Ask-tell core of a distribution-based search; it maximizes the objective.

    Attributes:
        init: (key, mean (F,), params) -> opt_state.
        ask: (key, opt_state, params) -> (thetas (N, F), opt_state).
        tell: (key, thetas (N, F), objective (N,), opt_state, params) -> opt_state;
            the objective is finite or −inf (the worst).
    """

    init: Callable[..., Any]
    ask: Callable[..., tuple[jax.Array, Any]]
    tell: Callable[..., Any]


class SearchResult(NamedTuple):
    """Outcome of one search."""

    theta: jax.Array  # (F,) best candidate (see the module doc; the start if none beat it)
    objective: jax.Array  # () its objective
    reward: jax.Array  # () its task reward
    solved: jax.Array  # () bool, reward >= threshold
    n_generations: jax.Array  # () int32
    n_rollouts: jax.Array  # () int32, n_generations × pop_size
    best_reward_history: jax.Array  # (G,) task reward of the best so far after each generation


class SearchCarry(NamedTuple):
    """State of one search between generations (the while-loop carry)."""

    generation: jax.Array  # () int32, generations run
    opt_state: Any  # the optimizer's state
    key: jax.Array
    best_theta: jax.Array  # (F,)
    best_objective: jax.Array  # ()
    best_reward: jax.Array  # ()
    history: jax.Array  # (G,) best reward after each generation
    done: jax.Array  # () bool
    solved_at: jax.Array  # () int32, generation at which r_th was first reached (-1: not yet)
    tell_key: jax.Array  # the key of the next ``tell`` (set by ``ask``)


class Search(NamedTuple):
    """A policy search closed over its static sizes.

    ``run(key, objective_fn, mean, params, reward_threshold, start, start_done=False)
    -> SearchResult``:
        objective_fn: thetas (N, F) -> (objective (N,), reward (N,)); maximized.
        mean: (F,) initial mean (θ_PS, or the home posture).
        params: SearchParams (σ₀).
        reward_threshold: () stop once the best candidate's task reward reaches it.
        start: (objective, reward) of ``mean`` itself, the initial best.
        start_done: () bool, skip the search (0 generations, 0 rollouts).

    ``init(key, mean, params, start, start_done) -> SearchCarry`` and
    ``generation(carry, objective_fn, params, reward_threshold) -> SearchCarry`` are the
    two halves of ``run``; a generation is ``ask(carry, params) -> (carry, thetas (N, F))``,
    the caller's rollouts, then ``tell(carry, thetas, objective (N,), reward (N,), params,
    reward_threshold) -> carry`` (the plan's loop rolls out every stage's candidates in
    one call, ``jaxps.stages.loop``). ``sigma0`` is the search's own σ₀ option (None: the
    task's).
    """

    name: str
    config: dict
    num_dims: int
    pop_size: int
    max_generations: int
    sigma0: float | None
    init: Callable[..., SearchCarry]
    generation: Callable[..., SearchCarry]
    run: Callable[..., SearchResult]
    ask: Callable[..., tuple[SearchCarry, jax.Array]]
    tell: Callable[..., SearchCarry]


def search_params(search: Search, task=None, sigma0=None) -> SearchParams:
    """The search's params with σ₀ resolved: ``sigma0`` if given, else the search's own
    option, else ``task.sigma0`` (a search without either needs one of them)."""
    for value in (sigma0, search.sigma0, None if task is None else task.sigma0):
        if value is not None:
            return SearchParams(jnp.float32(value))
    raise ValueError(f"search {search.name!r} has no sigma0 option: give sigma0 or a task")


def _finite_or_worst(x):
    return jnp.where(jnp.isfinite(x), x, -jnp.inf)


def search_result(carry: SearchCarry, pop_size: int, reward_threshold) -> SearchResult:
    """The SearchResult of a carry (rollouts = generations × Nλ)."""
    return SearchResult(
        theta=carry.best_theta,
        objective=carry.best_objective,
        reward=carry.best_reward,
        solved=carry.best_reward >= reward_threshold,
        n_generations=carry.generation,
        n_rollouts=carry.generation * pop_size,
        best_reward_history=carry.history,
    )


def _best_candidate(objective, reward, carry: SearchCarry, reward_threshold, solved_first):
    """(index i, ranked (N,), candidate i replaces the best) of one generation."""
    solves, best_solves = reward >= reward_threshold, carry.best_reward >= reward_threshold
    if solved_first:  # rank by (solves the task, objective)
        ranked = jnp.where(solves | ~jnp.any(solves), objective, -jnp.inf)
        i = jnp.argmax(ranked)
        return i, ranked, jnp.where(solves[i] == best_solves,
                                    ranked[i] > carry.best_objective, solves[i])
    # once the best solves the task (polishing, or a start that solves it), a new best must
    # solve it too: with α > 0 a candidate nearer the anchor can have a higher objective
    # and a task reward below r_th
    ranked = jnp.where(~best_solves | solves, objective, -jnp.inf)
    i = jnp.argmax(ranked)
    return i, ranked, ranked[i] > carry.best_objective


def _init_carry(optimizer: Optimizer, max_generations: int, key, mean, params, start,
                start_done) -> SearchCarry:
    """The carry before the first generation: the start (its (objective, reward)) is the
    best so far."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float64 under jax.enable_x64
    mean = jnp.asarray(mean, dtype)
    key, k_init = jax.random.split(key)
    opt_state = optimizer.init(k_init, mean, params)
    start_obj, start_rew = (_finite_or_worst(jnp.asarray(v, dtype)) for v in start)
    history = jnp.full((max_generations,), start_rew)
    return SearchCarry(jnp.int32(0), opt_state, key, mean, start_obj, start_rew, history,
                       jnp.asarray(start_done), jnp.int32(-1), k_init)


def _ask(optimizer: Optimizer, carry: SearchCarry, params) -> tuple[SearchCarry, jax.Array]:
    """The first half of a generation: (the carry with its keys advanced, Nλ candidates
    thetas (N, F)); the key of the matching ``_tell`` is kept in ``carry.tell_key``."""
    key, k_ask, k_tell = jax.random.split(carry.key, 3)
    thetas, opt_state = optimizer.ask(k_ask, carry.opt_state, params)
    return carry._replace(opt_state=opt_state, key=key, tell_key=k_tell), thetas


def _tell(optimizer: Optimizer, polish: int, solved_first: bool, carry: SearchCarry, thetas,
          objective, reward, params, reward_threshold) -> SearchCarry:
    """The second half: tell the optimizer the candidates' (objective (N,), task reward
    (N,)), keep the best (``_best_candidate``), and stop ``polish`` generations after
    r_th."""
    objective, reward = _finite_or_worst(objective), _finite_or_worst(reward)
    opt_state = optimizer.tell(carry.tell_key, thetas, objective, carry.opt_state, params)
    i, ranked, better = _best_candidate(objective, reward, carry, reward_threshold,
                                        solved_first)
    best_rew = jnp.where(better, reward[i], carry.best_reward)
    g = carry.generation + 1
    history = jnp.where(jnp.arange(carry.history.shape[0]) >= carry.generation, best_rew,
                        carry.history)
    solved_at = jnp.where((carry.solved_at < 0) & (best_rew >= reward_threshold), g,
                          carry.solved_at)
    return carry._replace(
        generation=g, opt_state=opt_state,
        best_theta=jnp.where(better, thetas[i], carry.best_theta),
        best_objective=jnp.where(better, ranked[i], carry.best_objective),
        best_reward=best_rew, history=history,
        done=(solved_at >= 0) & (g - solved_at >= polish), solved_at=solved_at)


def _generation(optimizer: Optimizer, polish: int, solved_first: bool, carry: SearchCarry,
                objective_fn, params, reward_threshold) -> SearchCarry:
    """One generation: ask Nλ candidates, score them in one call, tell the optimizer."""
    carry, thetas = _ask(optimizer, carry, params)
    objective, reward = objective_fn(thetas)
    return _tell(optimizer, polish, solved_first, carry, thetas, objective, reward, params,
                 reward_threshold)


def searching(carry: SearchCarry, max_generations: int, stop=None):
    """() bool, the search goes on: below its cap, not done and (with ``stop``) not
    stopped by the caller (``stop(carry)``)."""
    on = (carry.generation < max_generations) & ~carry.done
    return on if stop is None else on & ~stop(carry)


def _loop(generation, max_generations: int, carry: SearchCarry, objective_fn, params,
          reward_threshold, stop=None) -> SearchCarry:
    """Generations until the cap, the search is done, or ``stop(carry)`` (() bool).

    Under ``vmap`` the loop runs until every search of the batch has stopped; a stopped
    one's candidates are scored as NaN (discarded with its carry), so that a simulator
    behind a host callback does not run them (``jaxps.tasks.callback.host_map``)."""
    def going(c):
        return searching(c, max_generations, stop)

    def body(c):
        live = going(c)  # always True without vmap
        return generation(c, lambda thetas: objective_fn(jnp.where(live, thetas, jnp.nan)),
                          params, reward_threshold)

    return jax.lax.while_loop(going, body, carry)


def run_search(search: Search, key, objective_fn, mean, params, reward_threshold, start,
               start_done=False, stop=None) -> SearchResult:
    """``search.run``; with ``stop`` (carry -> () bool) it also ends where ``stop`` holds
    after a generation (its ``init`` and ``generation`` halves run here)."""
    if stop is None:
        return search.run(key, objective_fn, mean, params, reward_threshold, start,
                          start_done)
    carry = search.init(key, mean, params, start, start_done)
    carry = _loop(search.generation, search.max_generations, carry, objective_fn, params,
                  reward_threshold, stop)
    return search_result(carry, search.pop_size, reward_threshold)


def make_search(name: str, config: dict, optimizer: Optimizer, num_dims: int, pop_size: int,
                max_generations: int, sigma0: float | None = None,
                polish_generations: int = 0, solved_first: bool = False) -> Search:
    """Wrap an ask-tell optimizer in the shared search loop.

    Args:
        name, config: registry name and JSON-able settings (``jaxps.search.make``);
            optimizer: the ask-tell core; num_dims: F; pop_size: Nλ; max_generations: cap.
        sigma0: the search's σ₀ (None: the task's; ``search_params``).
        polish_generations: go on after r_th is reached (0: stop at once).
        solved_first: rank by (task reward ≥ r_th, objective): with α > 0 the first
            success becomes the best and the search stops there (after the polish);
            False: by objective (see the module doc).

    Returns: Search; its ``run`` works under ``jit`` and ``vmap``.
    """
    max_generations = validation.positive_int("search max_generations", max_generations)
    solved_first = validation.switch("search solved_first", solved_first)
    config = {**config, "solved_first": bool(solved_first)}
    polish = validation.positive_int("search polish_generations", polish_generations, minimum=0)
    if sigma0 is not None:
        sigma0 = validation.positive_float("sigma0", sigma0)

    def init(key, mean, params, start, start_done=False) -> SearchCarry:
        return _init_carry(optimizer, max_generations, key, mean, params, start, start_done)

    def generation(carry: SearchCarry, objective_fn, params, reward_threshold) -> SearchCarry:
        return _generation(optimizer, polish, solved_first, carry, objective_fn, params,
                           reward_threshold)

    def run(key, objective_fn, mean, params, reward_threshold, start,
            start_done=False) -> SearchResult:
        carry = init(key, mean, params, start, start_done)
        carry = _loop(generation, max_generations, carry, objective_fn, params,
                      reward_threshold)
        return search_result(carry, pop_size, reward_threshold)

    def ask(carry: SearchCarry, params) -> tuple[SearchCarry, jax.Array]:
        return _ask(optimizer, carry, params)

    def tell(carry: SearchCarry, thetas, objective, reward, params,
             reward_threshold) -> SearchCarry:
        return _tell(optimizer, polish, solved_first, carry, thetas, objective, reward,
                     params, reward_threshold)

    return Search(name, dict(config), num_dims, pop_size, max_generations, sigma0, init,
                  generation, run, ask, tell)
