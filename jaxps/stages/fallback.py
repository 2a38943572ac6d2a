"""A search from home after one that gave up near what PS knows.

A search that starts from PS's side (θ_PS, the nearest solved θ*, the manifold's best)
can sit in a basin that holds no solution for τ. Where ``policy_search`` gave up
(``Job.gave_up``; its ``give_up_window``), this stage rolls out home (1 rollout) and
searches from there on the task reward R alone, as a search from scratch does (R_α's pull
toward θ_PS would draw it back to the basin it left), with the search's own σ₀: first the
task's subspace (``subspace_generations``, ``jaxps.stages.subspace``), then the full
space for the generations left under the search's cap. θ* is the new search's best if it
solves τ or reaches at least the given-up best's task reward, else the given-up best.

Its θ* lies in another basin than the one PS knows at τ: it goes into the stages'
memories (``nearest_start``) and not into PS (``Job.ps_learns``), unless no stage keeps
a memory (then PS learns it: a solution is never thrown away).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.search import SearchResult, run_search
from jaxps.stages.base import (
    Job,
    Parts,
    Stage,
    TaskContext,
    masked,
    regularized_objective,
    rollout_where,
    unsolved,
)
from jaxps.stages.subspace import check_subspace, search_subspace
from jaxps.tasks.base import finite_or_worst


def take_better(job: Job, result: SearchResult, due):
    """The job with ``result``'s θ where ``due`` and it solves τ or reaches at least the
    job's task reward; the result's generations are added where ``due``."""
    take = due & (result.solved | (result.reward >= job.reward))
    job = masked(take, job._replace(theta=result.theta, reward=result.reward), job)
    return job._replace(generations=job.generations + jnp.where(due, result.n_generations, 0))


def search_from_home(parts: Parts, key, ctx: TaskContext, due, search, budget=None,
                     subspace_generations=None):
    """A search from home on R alone with the search's σ₀, where ``due`` (() bool).

    Args:
        search: the full-space Search; budget: () its generations at most (None: its cap).
        subspace_generations: a subspace search first (None: full space only).

    Returns:
        (SearchResult of the full-space search (its start: home, or the subspace's best),
        rollouts () int32: home's, the subspace's and the full space's).
    """
    task, threshold = parts.task, ctx.threshold
    objective_fn = regularized_objective(task, ctx.tau, task.theta_home, 0.0)
    r_home = finite_or_worst(rollout_where(task, due, task.theta_home, ctx.tau))
    start, n_stage = (task.theta_home, r_home, r_home), jnp.int32(0)
    k_stage, k_full = jax.random.split(key)
    if subspace_generations is not None:
        start, n_stage = search_subspace(parts, subspace_generations, k_stage, objective_fn,
                                         start, ctx.search_params.sigma0, threshold, ~due)
    skip = ~due | (start[2] >= threshold)
    stop = None if budget is None else (lambda c: c.generation >= budget)
    result = run_search(search, k_full, objective_fn, start[0], ctx.search_params, threshold,
                        start[1:], skip, stop)
    return result, jnp.int32(due) + n_stage + result.n_rollouts


def fallback_from_home(subspace_generations: int | None = None) -> Stage:
    """The stage ``fallback`` (see the module doc).

    Args:
        subspace_generations: its subspace search's generations before the full space
            (None: the full space only).
    """
    if subspace_generations is not None:
        subspace_generations = validation.positive_int("fallback subspace_generations",
                                                       subspace_generations)

    def check(parts: Parts):
        if subspace_generations is not None:
            check_subspace(parts.task)

    def run(key, job: Job, ctx: TaskContext, state):
        del state
        due = job.gave_up & unsolved(job, ctx)
        budget = ctx.parts.search.max_generations - job.generations
        result, n = search_from_home(ctx.parts, key, ctx, due, ctx.parts.search, budget,
                                     subspace_generations)
        job = take_better(job, result, due)
        return job._replace(gave_up=jnp.bool_(False), ps_learns=job.ps_learns & ~due), n

    return Stage("fallback", run, options={"subspace_generations": subspace_generations},
                 check=check)
