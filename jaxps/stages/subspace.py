"""A search of a few parameters first: the task's subspace of θ, from home.

A task may name the parameters that set where a policy ends up (``Task.subspace``: a
DMP's goal offsets), while the others shape the way there (its forcing weights). From a
start far from every solution (home, where PS knows nothing) CMA-ES over the S subspace
parameters moves fewer dimensions and gets there sooner:

    z* = argmax_z R(θ₀ + P z; τ) − α‖θ₀ + P z − θ_PS‖,   P: R^S → R^F (z at the indices),

at most ``generations`` generations (Nλ = 4 + ⌊3 ln S⌋ rollouts each), from z = 0 with
the job's σ₀. θ₀ + P z* becomes the job's θ: the search that follows starts from it, and
if it reaches r_th the task is solved. Every rollout counts.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxps import validation
from jaxps.search import SearchParams, es_search
from jaxps.stages.base import Job, Parts, Stage, TaskContext, job_objective, solved_first, unsolved
from jaxps.stages.steps import SearchSetup, Step, search_step
from jaxps.tasks.base import Task


def check_subspace(task: Task) -> None:
    """The task must name its subspace (``Task.subspace``: distinct indices into θ)."""
    if task.subspace is None:
        raise ValueError(f"a subspace search needs the task's subspace (the parameters to "
                         f"search first); task {task.name!r} has none")
    validation.indices(f"task {task.name!r}: subspace", task.subspace, task.num_params)


def subspace_step(parts: Parts, generations: int, setup, finish) -> Step:
    """CMA-ES over θ₀ + P z (see the module doc) as a step of the plan's loop.

    Args:
        setup: (key, job, ctx, state, prev) -> (SearchSetup over z, from z = 0, (θ₀ (F,),
            extra)); finish: (SearchResult, θ* (F,) = θ₀ + P z*, extra, job, ctx) -> (job,
            rollouts).
    """
    idx = jnp.asarray(parts.task.subspace)
    search = es_search(idx.shape[0], "cma_es", max_generations=generations,
                       solved_first=solved_first(parts.search))

    lift = lift_into(idx)

    def end(result, aux, job, ctx):
        return finish(result, lift(result.theta[None], aux, ctx)[0], aux[1], job, ctx)

    return search_step(search, setup, end, lift=lift)


def lift_into(idx):
    """lift(zs (N, S), (θ₀ (F,), extra), ctx) -> θ₀ + P z (N, F), P putting z at ``idx``."""

    def lift(zs, aux, ctx):
        theta0 = aux[0]
        thetas = jnp.broadcast_to(theta0, zs.shape[:-1] + theta0.shape)
        return thetas.at[..., idx].add(zs.astype(theta0.dtype))

    return lift


def search_subspace(parts: Parts, generations: int, key, objective_fn, start, sigma,
                    threshold, skip):
    """CMA-ES over θ₀ + P z on its own (its own rollout call; the stages use
    ``subspace_step``, a step of the plan's loop).

    Args:
        objective_fn: thetas (N, F) -> (objective (N,), R (N,)).
        start: (θ₀ (F,), its objective (), its task reward ()).
        sigma: () σ₀ of z; skip: () bool, no search (0 rollouts, ``start`` returned).

    Returns:
        ((θ (F,), objective (), task reward ()) of the best, rollouts () int32).
    """
    theta0, obj0, r0 = start
    idx = jnp.asarray(parts.task.subspace)
    search = es_search(idx.shape[0], "cma_es", max_generations=generations,
                       solved_first=solved_first(parts.search))
    lift = lift_into(idx)
    aux = (theta0, None)
    result = search.run(key, lambda zs: objective_fn(lift(zs, aux, None)),
                        jnp.zeros(idx.shape[0]), SearchParams(sigma), threshold, (obj0, r0),
                        skip)
    return (lift(result.theta[None], aux, None)[0], result.objective,
            result.reward), result.n_rollouts


def subspace_search(generations: int = 60) -> Stage:
    """The stage ``subspace``: where the start is home and the task unsolved, search the
    task's subspace first (see the module doc)."""
    generations = validation.positive_int("subspace generations", generations)

    def setup(key, job: Job, ctx: TaskContext, state, prev):
        _, start = job_objective(job, ctx)
        due = job.from_home & unsolved(job, ctx)
        mean = jnp.zeros(len(ctx.parts.task.subspace))
        return SearchSetup(key, mean, SearchParams(job.sigma0), ctx.threshold, start, ~due,
                           ctx.theta_ps, job.alpha, ctx.tau), (job.theta, None)

    def finish(result, theta, extra, job: Job, ctx: TaskContext):
        return job._replace(theta=theta, reward=result.reward), result.n_rollouts

    return Stage("subspace", options={"generations": generations},
                 check=lambda parts: check_subspace(parts.task),
                 steps=lambda parts: (subspace_step(parts, generations, setup, finish),))
