"""The policy-search protocol and the loop every search shares.

A search maximizes an objective over θ (F,) with a distribution-based optimizer, one
generation at a time: ask Nλ candidates, score all of them in ONE call of
``objective_fn``, tell the optimizer. ``make_search`` wraps an ask-tell ``Optimizer`` in
the bookkeeping every search needs, so that any optimizer gets the same accounting:

* it stops when the best candidate's *task reward* reaches r_th (after
  ``polish_generations`` more, if set) or after ``max_generations``; the best is the
  candidate of the highest objective (once the best solves the task, only another that
  solves it replaces it), or (``solved_first``) of the highest objective among those
  that solve the task, if any do;
* rollouts = generations × Nλ; non-finite objectives rank worst (−inf);
* under ``vmap`` the ``lax.while_loop`` runs until every search of the batch stopped and
  keeps the carry of a stopped one unchanged, so it neither changes nor counts rollouts;
* optionally, a search restarts its optimizer from a given mean and params (e.g. home,
  the search's σ₀) within the same generation cap, keeping the best found so far, when its
  run (since the start or the last restart) has
  - not improved its best objective for ``restart_after`` generations (a stall), or
  - progressed too slowly (``restart_window`` W, ``restart_progress`` p): with R*_g the
    highest task reward of any candidate of the run after generation g (the first run
    counts its start), restart when R*_g − R*_{g−W} < p · (r_th − R*_g), i.e. the last W
    generations gained less than p times the gap still left (p = 0.5: less than a third
    of the gap at the window's start); tested once the run has run more than W
    generations, never once the task is solved;
  at most ``max_restarts`` times in all (None: no limit).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation


class SearchParams(NamedTuple):
    """Hyperparameters every search takes (vmappable)."""

    sigma0: jax.Array  # () initial step size (exploration scale)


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
    objective: jax.Array  # () its objective (regularized reward; after a fallback from
    # home that found θ*, the fallback's: R alone)
    reward: jax.Array  # () its task reward
    solved: jax.Array  # () bool, reward >= threshold
    n_generations: jax.Array  # () int32 (with a fallback's own cap up to 2G; with the
    # learner's retry_from_home, which has a cap of its own too, up to 3G)
    n_rollouts: jax.Array  # () int32, n_generations * pop_size (a retry with its own
    # population, ``retry_pop_size``: its generations at its Nλ)
    n_restarts: jax.Array  # () int32
    best_reward_history: jax.Array  # (G,) task reward of the best-so-far after each generation
    # (after a search with a cap of its own, a fallback's or a retry's: that search's
    # generations alone, its own best, even where θ* stays the earlier search's)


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
    stall: jax.Array  # () int32, generations since this run's best objective improved
    run_best: jax.Array  # () best objective since the (re)start
    n_restarts: jax.Array  # () int32
    restart_mean: jax.Array  # (F,) where a restart starts
    restart_params: Any  # params a restart starts with
    run_start: jax.Array  # () int32, generations run before this run's (re)start
    run_reward: jax.Array  # () R*: highest task reward of any candidate since the (re)start
    # (the first run counts its start; a restarted run starts at −inf; tracked only with
    # ``restart_window``)
    run_rewards: jax.Array  # (G,) ``run_reward`` after each generation (likewise)


class Search(NamedTuple):
    """A policy search closed over its static sizes.

    ``run(key, objective_fn, mean, params, reward_threshold, start, start_done=False,
    restart=None) -> SearchResult``:
        objective_fn: thetas (N, F) -> (objective (N,), reward (N,)); maximized.
        mean: (F,) initial mean (θ_PS, or the home posture).
        params: SearchParams (σ₀).
        reward_threshold: () stop once the best candidate's task reward reaches it.
        start: (objective, reward) of ``mean`` itself, the initial best.
        start_done: () bool, skip the search (0 generations, 0 rollouts).
        restart: optional (mean (F,), params) a restarting search restarts from.

    ``init(key, mean, params, start, start_done, restart) -> SearchCarry`` and
    ``generation(carry, objective_fn, params, reward_threshold) -> SearchCarry`` are the
    two halves of ``run``.
    """

    name: str
    config: dict
    num_dims: int
    pop_size: int
    max_generations: int
    default_params: SearchParams
    init: Callable[..., SearchCarry]
    generation: Callable[..., SearchCarry]
    run: Callable[..., SearchResult]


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
        n_restarts=carry.n_restarts,
        best_reward_history=carry.history,
    )


class RestartRule(NamedTuple):
    """When a search restarts (``make_search``'s restart options; static)."""

    after: int | None = None  # stall patience (generations without a better objective)
    window: int | None = None  # W of the slow-progress test
    progress: float = 0.5  # p of the slow-progress test
    maximum: int | None = None  # restarts per search (None: no limit)

    @property
    def active(self) -> bool:
        return self.after is not None or self.window is not None

    def config(self) -> dict:
        """``make_search``'s slow-progress options that differ from their defaults (a
        search's config names them only where set, so that older configs stay as they
        were)."""
        default = RestartRule()
        pairs = (("restart_window", self.window, default.window),
                 ("restart_progress", self.progress, default.progress),
                 ("max_restarts", self.maximum, default.maximum))
        return {name: value for name, value, base in pairs if value != base}


def closes_gap_slowly(carry: SearchCarry, rewards, since, window: int, progress: float,
                      reward_threshold):
    """() bool: R*_g − R*_{g−W} < p · (r_th − R*_g) after generation g, with R* = ``rewards``
    (G,), a task reward after each generation (``run_rewards``: the run's highest;
    ``history``: that of the best by objective), once more than W generations ran
    since generation ``since`` and while the task is not solved. All −inf (every rollout
    blew up) compares False."""
    g = carry.generation
    now = rewards[g - 1]
    before = rewards[jnp.maximum(g - 1 - window, 0)]
    gap = reward_threshold - now
    return ((g - 1 - window >= since) & (carry.solved_at < 0) & (gap > 0)
            & (now - before < progress * gap))


def _slow_progress(carry: SearchCarry, rule: RestartRule, reward_threshold):
    """The restart rule's test on this run's R* (``run_rewards``; the stall rule covers a
    run whose every rollout blew up)."""
    return closes_gap_slowly(carry, carry.run_rewards, carry.run_start, rule.window,
                             rule.progress, reward_threshold)


def _maybe_restart(carry: SearchCarry, key, optimizer: Optimizer, rule: RestartRule,
                   reward_threshold, reward) -> SearchCarry:
    """A fresh optimizer at the restart point once the run stalled or progresses too
    slowly (``RestartRule``; for the latter, the run's best task reward is tracked first,
    ``reward`` (N,) being this generation's); the best found so far is kept."""
    restart = jnp.bool_(False)
    if rule.after is not None:
        restart = restart | (carry.stall >= rule.after)
    if rule.window is not None:
        run_reward = jnp.maximum(carry.run_reward, jnp.max(reward))
        carry = carry._replace(run_reward=run_reward, run_rewards=carry.run_rewards.at[
            carry.generation - 1].set(run_reward))
        restart = restart | _slow_progress(carry, rule, reward_threshold)
    if rule.maximum is not None:
        restart = restart & (carry.n_restarts < rule.maximum)
    fresh = optimizer.init(key, carry.restart_mean, carry.restart_params)
    opt_state = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh, carry.opt_state)
    return carry._replace(opt_state=opt_state, stall=jnp.where(restart, 0, carry.stall),
                          run_best=jnp.where(restart, -jnp.inf, carry.run_best),
                          n_restarts=carry.n_restarts + restart,
                          run_start=jnp.where(restart, carry.generation, carry.run_start),
                          run_reward=jnp.where(restart, -jnp.inf, carry.run_reward))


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


def check_window(name: str, window, max_generations: int) -> int:
    """W of a slow-progress test, validated: a run is tested after W + 1 generations, so a
    W that could never fire within ``max_generations`` is an error."""
    window = validation.positive_int(name, window)
    if window >= max_generations - 1:
        raise ValueError(f"{name} must be below max_generations - 1 = {max_generations - 1} "
                         f"(a run is tested after W + 1 generations), got {window}")
    return window


def _restart_rule(after, window, progress, maximum, max_generations: int) -> RestartRule:
    """The validated restart options of ``make_search`` (a window that could never fire
    within ``max_generations`` is an error: a run is tested after W + 1 generations)."""
    if after is not None:
        after = validation.positive_int("search restart_after", after)
    if window is not None:
        window = check_window("search restart_window", window, max_generations)
    progress = validation.positive_float("search restart_progress", progress)
    if maximum is not None:
        maximum = validation.positive_int("search max_restarts", maximum)
        if after is None and window is None:
            raise ValueError("search max_restarts needs a restart rule: restart_after or "
                             "restart_window")
    return RestartRule(after, window, progress, maximum)


def _init_carry(optimizer: Optimizer, max_generations: int, key, mean, params, start,
                start_done, restart) -> SearchCarry:
    """The carry before the first generation: the start (its (objective, reward)) is the
    best so far; a restart goes to ``restart`` = (mean, params), default the start's."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float64 under jax.enable_x64
    mean = jnp.asarray(mean, dtype)
    key, k_init = jax.random.split(key)
    opt_state = optimizer.init(k_init, mean, params)
    start_obj, start_rew = (_finite_or_worst(jnp.asarray(v, dtype)) for v in start)
    restart_mean, restart_params = (mean, params) if restart is None else restart
    restart_mean = jnp.asarray(restart_mean, dtype)
    history = jnp.full((max_generations,), start_rew)
    return SearchCarry(jnp.int32(0), opt_state, key, mean, start_obj, start_rew, history,
                       jnp.asarray(start_done), jnp.int32(-1), jnp.int32(0), start_obj,
                       jnp.int32(0), restart_mean, restart_params, jnp.int32(0), start_rew,
                       history)


def _loop(generation, max_generations: int, carry: SearchCarry, objective_fn, params,
          reward_threshold, stop=None) -> SearchCarry:
    """Generations until the cap, the search is done, or ``stop(carry)`` (() bool)."""
    def going(c):
        on = (c.generation < max_generations) & ~c.done
        return on if stop is None else on & ~stop(c)

    return jax.lax.while_loop(
        going, lambda c: generation(c, objective_fn, params, reward_threshold), carry)


def resume(search: Search, carry: SearchCarry, objective_fn, params, reward_threshold,
           stop=None) -> SearchCarry:
    """Run ``search``'s generations on from ``carry`` (e.g. ``search.init``'s) until its
    cap, its end, or ``stop(carry) -> () bool``."""
    return _loop(search.generation, search.max_generations, carry, objective_fn, params,
                 reward_threshold, stop)


def run_search(search: Search, key, objective_fn, mean, params, reward_threshold, start,
               start_done=False, restart=None, stop=None) -> SearchResult:
    """``search.run``; with ``stop`` (carry -> () bool) it also ends where ``stop`` holds
    after a generation (its ``init`` and ``generation`` halves run here)."""
    if stop is None:
        return search.run(key, objective_fn, mean, params, reward_threshold, start,
                          start_done, restart=restart)
    carry = search.init(key, mean, params, start, start_done, restart)
    carry = resume(search, carry, objective_fn, params, reward_threshold, stop)
    return search_result(carry, search.pop_size, reward_threshold)


def make_search(name: str, config: dict, optimizer: Optimizer, num_dims: int, pop_size: int,
                max_generations: int, sigma0: float | None = None,
                restart_after: int | None = None, polish_generations: int = 0,
                solved_first: bool = False, restart_window: int | None = None,
                restart_progress: float = 0.5, max_restarts: int | None = None) -> Search:
    """Wrap an ask-tell optimizer in the shared search loop.

    Args:
        name, config: registry name and JSON-able settings (``jaxps.search.make``);
            optimizer: the ask-tell core; num_dims: F; pop_size: Nλ; max_generations: cap.
        sigma0: default σ₀ of ``default_params`` (None: NaN, the task's in ``make_params``).
        restart_after: restart after this many generations without improvement (None:
            never); restart_window (None: never), restart_progress: restart when the last
            W = ``restart_window`` generations gained less than p = ``restart_progress``
            times the gap to r_th still left (the module doc); max_restarts: at most this
            many restarts per search, of either rule (None: no limit; needs a rule).
        polish_generations: go on after r_th is reached (0: stop at once).
        solved_first: rank by (task reward ≥ r_th, objective): with α > 0 the first
            success becomes the best and the search stops there (after the polish);
            False: by objective (see the module doc). Restarts' stall count follows the
            objective either way.

    Returns: Search; its ``run`` works under ``jit`` and ``vmap``.
    """
    max_generations = validation.positive_int("search max_generations", max_generations)
    config = {**config, "solved_first": bool(solved_first)}
    rule = _restart_rule(restart_after, restart_window, restart_progress, max_restarts,
                         max_generations)
    config.update(rule.config())
    polish = validation.positive_int("search polish_generations", polish_generations, minimum=0)

    def init(key, mean, params, start, start_done=False, restart=None) -> SearchCarry:
        return _init_carry(optimizer, max_generations, key, mean, params, start, start_done,
                           restart)

    def generation(carry: SearchCarry, objective_fn, params, reward_threshold) -> SearchCarry:
        key, k_ask, k_tell = jax.random.split(carry.key, 3)
        if rule.active:
            key, k_restart = jax.random.split(key)
        thetas, opt_state = optimizer.ask(k_ask, carry.opt_state, params)
        objective, reward = objective_fn(thetas)
        objective, reward = _finite_or_worst(objective), _finite_or_worst(reward)
        opt_state = optimizer.tell(k_tell, thetas, objective, opt_state, params)
        i, ranked, better = _best_candidate(objective, reward, carry, reward_threshold,
                                            solved_first)
        best_rew = jnp.where(better, reward[i], carry.best_reward)
        g = carry.generation + 1
        history = jnp.where(jnp.arange(max_generations) >= carry.generation, best_rew,
                            carry.history)
        solved_at = jnp.where((carry.solved_at < 0) & (best_rew >= reward_threshold), g,
                              carry.solved_at)
        carry = carry._replace(
            generation=g, opt_state=opt_state, key=key,
            best_theta=jnp.where(better, thetas[i], carry.best_theta),
            best_objective=jnp.where(better, ranked[i], carry.best_objective),
            best_reward=best_rew, history=history,
            done=(solved_at >= 0) & (g - solved_at >= polish), solved_at=solved_at,
            stall=jnp.where(ranked[i] > carry.run_best, 0, carry.stall + 1),
            run_best=jnp.maximum(ranked[i], carry.run_best))
        if rule.active:
            carry = _maybe_restart(carry, k_restart, optimizer, rule, reward_threshold, reward)
        return carry

    def run(key, objective_fn, mean, params, reward_threshold, start, start_done=False,
            restart=None) -> SearchResult:
        carry = init(key, mean, params, start, start_done, restart)
        carry = _loop(generation, max_generations, carry, objective_fn, params,
                      reward_threshold)
        return search_result(carry, pop_size, reward_threshold)

    sigma0 = np.nan if sigma0 is None else validation.positive_float("sigma0", sigma0)
    default = SearchParams(jnp.float32(sigma0))
    return Search(name, dict(config), num_dims, pop_size, max_generations, default, init,
                  generation, run)
