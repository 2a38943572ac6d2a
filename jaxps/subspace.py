"""A search in two stages: a few parameters of θ first, then all of them.

A task may name the parameters that set where a policy ends up (``Task.subspace``: a
DMP's goal offsets), while the others shape the way there (its forcing weights). From a
start θ₀ far from every solution — home, where PS knows nothing — CMA-ES over the S
subspace parameters moves fewer dimensions and gets there sooner:

    z* = argmax_z R(θ₀ + P z; τ) − α‖θ₀ + P z − θ_PS‖,   P: R^S → R^F (z at the indices),

at most ``generations`` generations (Nλ = 4 + ⌊3 ln S⌋ rollouts each), from z = 0 with
the search's σ₀. If θ₀ + P z* reaches r_th the task is solved; otherwise the full-space
search starts from it. Every rollout of the stage counts.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxps import validation
from jaxps.search import Search, SearchParams, es_search
from jaxps.tasks.base import Task


def make_subspace_search(task: Task, generations: int, solved_first: bool = False) -> Search:
    """CMA-ES over the task's subspace (S = len(task.subspace)), at most ``generations``
    generations; ``solved_first`` as in ``jaxps.search.make_search``."""
    validation.positive_int("subspace_generations", generations)
    if task.subspace is None:
        raise ValueError(f"subspace_generations needs the task's subspace (the parameters "
                         f"to search first); task {task.name!r} has none")
    dims = validation.indices(f"task {task.name!r}: subspace", task.subspace, task.num_params)
    return es_search(len(dims), "cma_es", max_generations=generations,
                     solved_first=solved_first)


def start_in_subspace(task: Task, search: Search | None, key, objective_fn, start, sigma,
                      reward_threshold, skip, active=True):
    """Stage one inside the learner (``search`` None: off, ``start`` unchanged).

    Args:
        objective_fn: thetas (N, F) -> (R_α (N,), R (N,)), the full-space search's.
        start: (θ₀ (F,), its objective (), its task reward ()).
        sigma: () σ₀ of the stage (the full-space search's).
        skip: () bool, no search due (0 rollouts).
        active: () bool, run the stage for this start (e.g. only for a start from home).

    Returns:
        ((θ (F,), objective (), task reward ()) to start the full-space search from,
        skip it (stage one solved τ), the stage's rollouts).
    """
    theta0, obj0, r0 = start
    skip, active = jnp.asarray(skip, bool), jnp.asarray(active, bool)
    if search is None:
        return start, skip, jnp.int32(0)
    idx = jnp.asarray(task.subspace)

    def lift(zs):  # (N, S) -> (N, F)
        thetas = jnp.broadcast_to(theta0, zs.shape[:-1] + theta0.shape)
        return thetas.at[..., idx].add(zs.astype(theta0.dtype))

    result = search.run(key, lambda zs: objective_fn(lift(zs)), jnp.zeros(idx.shape[0]),
                        SearchParams(sigma), reward_threshold, (obj0, r0), skip | ~active)
    theta = lift(result.theta[None])[0]
    return ((theta, result.objective, result.reward), skip | (active & result.solved),
            result.n_rollouts)
