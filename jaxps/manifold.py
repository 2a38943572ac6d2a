"""Hybrid search, stage one: search the skill's task manifold before the policy space.

After Queißer & Steil (Frontiers in Robotics and AI, 2018): the skill maps every task τ′
to a policy θ(τ′) = θ_home + PS(τ′), an E-dimensional manifold inside the F-dimensional
policy space. For a new task τ that PS(τ) misses, CMA-ES first searches τ′ (E
dimensions, a few rollouts per generation) for the manifold point that does best on τ,

    u* = argmax_u R(θ(τ′(u)); τ) − α‖θ(τ′(u)) − θ_PS‖,   τ′(u) = low + u (high − low),

with u in the task box scaled to [0, 1]^E (clipped to it), started at u(τ) with step
size ``sigma`` (a fraction of the box). If θ(τ′*) reaches r_th the task is solved on the
manifold; otherwise the full-space search (stage two) starts from θ(τ′*). Every rollout
of the stage counts: generations × its population.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.search import Search, SearchResult, es_search
from jaxps.tasks.base import Task
from jaxps.warm_start import START_MANIFOLD


def make_manifold_search(task: Task, generations: int, sigma: float,
                         solved_first: bool = False, pop_size: int | None = None) -> Search:
    """CMA-ES over u ∈ [0, 1]^E, at most ``generations`` of ``pop_size`` rollouts (None:
    Nλ = 4 + ⌊3 ln E⌋); ``solved_first`` as in ``jaxps.search.make_search`` (the learner
    passes its search's)."""
    validation.positive_int("manifold_generations", generations)
    validation.positive_float("manifold_sigma", sigma)
    if pop_size is not None:
        validation.positive_int("manifold_pop_size", pop_size, minimum=2, maximum=100_000)
    return es_search(task.task_dim, "cma_es", pop_size=pop_size, max_generations=generations,
                     sigma0=sigma, solved_first=solved_first)


def search_manifold(task: Task, search: Search, predict_fn, key, tau, theta_ps, r_ps,
                    alpha, reward_threshold, skip) -> tuple[jax.Array, SearchResult]:
    """Stage one for one task.

    Args:
        predict_fn: τ′ (E,) -> θ (F,), the skill's policy.
        tau: (E,) the new task; theta_ps: (F,) θ(τ); r_ps: () its task reward (paid).
        skip: () bool, do not search (PS already solves τ).

    Returns:
        (θ(τ′*) (F,), the SearchResult over u; its reward is R(θ(τ′*); τ)).
    """
    low, high = jnp.asarray(task.task_low), jnp.asarray(task.task_high)

    def policy(u):
        return predict_fn(low + jnp.clip(u, 0.0, 1.0) * (high - low))

    def objective_fn(us):
        thetas = jax.vmap(policy)(us)
        reward, _ = task.rollout_reward(thetas, tau)
        return reward - alpha * jnp.linalg.norm(thetas - theta_ps, axis=-1), reward

    u_tau = (tau - low) / (high - low)
    result = search.run(key, objective_fn, u_tau, search.default_params, reward_threshold,
                        (r_ps, r_ps), skip)
    return policy(result.theta), result


def start_on_manifold(task: Task, search: Search | None, predict_fn, key, tau, theta_ps, r_ps,
                      start, skip, alpha, reward_threshold, empty=False):
    """Stage one inside the learner: the better of ``start`` and the manifold's best
    (``search`` None: hybrid search off, ``start`` unchanged, 0 rollouts).

    Args:
        start: (θ (F,), its task reward (), its source ``START_*``) chosen so far.
        skip: () bool, PS already solves τ (no search, no rollouts).
        empty: () bool, PS knows nothing at τ (``LearnerConfig``): its manifold is the
            single point home, or (a tiled skill) points of other cells, so stage one is
            skipped too (0 rollouts).

    Returns:
        (θ_start, its reward, its source (``START_MANIFOLD`` if the manifold's best is
        better), skip the full-space search, manifold rollouts).
    """
    theta0, r0, source = start
    if search is None:
        return theta0, r0, source, skip, jnp.int32(0)
    theta_m, res = search_manifold(task, search, predict_fn, key, tau, theta_ps, r_ps, alpha,
                                   reward_threshold, skip | empty)
    better = res.reward > r0
    return (jnp.where(better, theta_m, theta0), jnp.where(better, res.reward, r0),
            jnp.where(better, START_MANIFOLD, source), skip | res.solved, res.n_rollouts)
