"""A search that gives up near what PS knows, and a search from home that takes over.

A search that starts from what PS knows (θ_PS, the nearest solved θ*, the hybrid
search's best) can sit in a basin that holds no solution for τ: on the reaching task the
solutions of one opening of the grid come in arm postures far apart, and a start in a
posture that cannot reach τ creeps toward r_th until the generation cap
(``benchmarks/README.md``, session 12). With ``LearnerConfig.fallback_window`` W, such a
search gives up after generation g once its last W generations gained less than half the
gap to r_th still left,

    R*_g − R*_{g−W} < ½ · (r_th − R*_g),   R*_g: the task reward of its best after g,

(the test of ``jaxps.search.base.closes_gap_slowly``; a search that its own restart
rule has restarted does not give up), and the learner searches from home instead, with
the search's σ₀ (``params.search.sigma0``: the task's unless the search sets one) and on
the task reward R alone, as a search from scratch does (R_α's pull
toward θ_PS, α‖θ − θ_PS‖, would draw it back to the basin it left: on reaching α = 1e-3
times a few radians outweighs r_th = −9e-4): first over the task's subspace where
``subspace_generations`` is set (``jaxps.subspace``, its own generations), then in the
full space for the generations left under the cap (``fallback_own_cap``: a cap of its
own). θ* is the new search's best if it solves τ or reaches at least the given-up best's
task reward, else the given-up best. Every rollout counts: home's (1, also where
``start_from_home`` rolled it out already), stage one's, and the full-space generations
of both searches; the fallback counts as one of the search's restarts in the record
(not against the restart rule's ``max_restarts``).

With ``fallback_after_subspace``, a two-stage search from home gives up by the same
test too, and its fallback is the full-space search from home (without stage one). In
all (``jaxps.bootstrap._search_from_ps``):

    the search started            gives up   its fallback           a solution goes to
    from PS's side (θ_PS, the     yes        home: stage one where  the memory alone
      nearest θ*, the manifold)              set, then full space
    from home, in two stages      with       home: full space       PS and the memory
      (PS empty, or home won)     _after_                           (as any solution)
                                  subspace
    from home, full space only    no         –                      –

The fallback's search has the optimizer's own covariance (not ``search_shape``'s).

With ``LearnerConfig.retry_from_home``, a task still unsolved after all of that (a search
that ran to its cap without giving up, or a fallback that failed) gets a last search: the
full space from home, on R alone, with a cap of its own (``retry_from_home`` below), and
with ``retry_pop_size`` a population of its own (IPOP-style: larger, so that it misses
less). Its θ* goes where the fallback's would (the memory alone after a search from PS's
side).

A solution the fallback from PS's side found goes into the memory of solved tasks behind
``start_from_nearest`` (a later target nearby starts from it), but not into PS: it lies
in another basin than the one PS knows at τ, and one readout blending both loses
held-out success (reaching, probes of a first version, two sets of 16 seeds: 0.525 in
both where PS did not learn it, 0.475 in both where it did; ``benchmarks/README.md``,
session 12). Where the learner keeps no such memory, PS learns it: no solution is lost.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.search import Search, SearchParams, SearchResult
from jaxps.search.base import check_window, closes_gap_slowly, resume, search_result
from jaxps.subspace import start_in_subspace
from jaxps.tasks.base import Task, finite_or_worst

PROGRESS = 0.5  # p of the give-up test (the restart rule's default)


def check_fallback(window: int | None, search: Search, subspace_generations: int | None,
                   after_subspace: bool | None, own_cap: bool | None) -> None:
    """The fallback's options (``LearnerConfig``), validated: a search is tested after
    W + 1 generations, below its cap; the switches need W (and the first needs a stage
    one)."""
    after_subspace = validation.switch("fallback_after_subspace", after_subspace)
    own_cap = validation.switch("fallback_own_cap", own_cap)
    if window is None:
        if after_subspace or own_cap:
            raise ValueError("fallback_after_subspace and fallback_own_cap need "
                             "fallback_window")
        return
    check_window("fallback_window", window, search.max_generations)
    if after_subspace and not subspace_generations:
        raise ValueError("fallback_after_subspace needs subspace_generations (a two-stage "
                         "search to fall back from)")


def give_up_test(window: int, reward_threshold, active):
    """stop(carry) -> () bool for ``jaxps.search.base.run_search``: the search gives up
    (``active``: () bool, where the fallback applies; a search that its own restart rule
    has restarted, at home, does not give up)."""
    def stop(carry):
        return active & (carry.n_restarts == 0) & closes_gap_slowly(
            carry, carry.history, 0, window, PROGRESS, reward_threshold)
    return stop


def search_from_home(task: Task, search: Search, subspace: Search | None, key, objective_fn,
                     given_up: SearchResult, params: SearchParams, reward_threshold, due,
                     two_stage=True, own_cap: bool = False):
    """The search from home after one that gave up (``due``: () bool; else ``given_up``
    is returned unchanged and no rollout is counted).

    Args:
        search: the full-space search; it goes on from ``given_up``'s generation count
            (its own restart rule, if any, tests the new run from there, with the
            restarts left), or, with ``own_cap``, from 0 (its generations, rollouts and
            restarts then add to given_up's; its restart rule has all its restarts).
        subspace: the two-stage search's first stage, or None (full space only).
        objective_fn: thetas (N, F) -> (objective (N,), R (N,)) of the new search (the
            learner's: R alone).
        params: the search's params from home (its σ₀, not an adaptive one).
        two_stage: () bool, run ``subspace`` first (where it is not None).

    Returns:
        (SearchResult over both searches: θ* the new search's best if it solves τ or
        reaches at least the given-up best's task reward, else the given-up best (and
        its objective); generations of both; restarts of both + 1 for the fallback; the
        history of both (with ``own_cap``: the new search's alone); stage one's
        rollouts; the home rollout).
    """
    k_stage, k_full = jax.random.split(key)
    home = task.theta_home
    obj_home, r_home = (finite_or_worst(v[0]) for v in objective_fn(home[None]))
    (start, obj, r), solved, n_stage = start_in_subspace(
        task, subspace, k_stage, objective_fn, (home, obj_home, r_home), params.sigma0,
        reward_threshold, ~due, two_stage)
    carry = search.init(k_full, start, params, (obj, r), ~due | solved, (home, params))
    g = given_up.n_generations
    if not own_cap:  # the generations left under the cap (and restarts left: the rule's)
        carry = carry._replace(generation=g, run_start=g, n_restarts=given_up.n_restarts,
                               history=given_up.best_reward_history.astype(
                                   carry.history.dtype))
    new = search_result(resume(search, carry, objective_fn, params, reward_threshold),
                        search.pop_size, reward_threshold)
    if own_cap:  # a cap of its own (and restarts): both searches' generations, rollouts
        new = new._replace(n_generations=new.n_generations + g,
                           n_rollouts=new.n_rollouts + given_up.n_rollouts,
                           n_restarts=new.n_restarts + given_up.n_restarts)
    take = new.solved | (new.reward >= given_up.reward)  # the given-up one missed
    best = jax.tree.map(lambda a, b: jnp.where(take, a, b), new, given_up)
    result = new._replace(theta=best.theta, objective=best.objective, reward=best.reward,
                          solved=best.solved, n_restarts=new.n_restarts + 1)
    result = jax.tree.map(lambda a, b: jnp.where(due, a, b), result, given_up)
    return result, jnp.where(due, n_stage, 0), jnp.int32(due)


def retry_from_home(task: Task, search: Search, key, objective_fn, unsolved: SearchResult,
                    params: SearchParams, reward_threshold, due):
    """The last chance (``LearnerConfig.retry_from_home``): where ``due`` (() bool, the
    task is still unsolved after its search and any fallback), one more search in the
    full space from home on ``objective_fn`` (R alone), with a cap of its own.

    Whether a search from home fails depends more on its key than on the target
    (reaching: of 22 two-stage searches from home that capped on 800 targets, 18 had
    targets that CMA-ES from home solved with another key; ``benchmarks/README.md``,
    session 14), so a fresh search mostly solves what one run missed. Where every search
    solves, no generation runs (a while loop under vmap runs only while one learner is
    due). ``search`` may be the learner's search rebuilt with its own Nλ
    (``retry_pop_size``): its generations count at that Nλ.

    Returns ``search_from_home``'s (SearchResult over all searches, home rollouts): θ*
    the retry's best if it solves τ or reaches at least ``unsolved``'s task reward;
    generations and rollouts of all; restarts + 1.
    """
    result, _, n_home = search_from_home(task, search, None, key, objective_fn, unsolved,
                                         params, reward_threshold, due, two_stage=False,
                                         own_cap=True)
    return result, n_home
