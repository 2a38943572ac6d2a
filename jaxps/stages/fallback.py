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
from jaxps.search import Search, SearchResult
from jaxps.stages.base import Job, Parts, Stage, TaskContext, masked, unsolved
from jaxps.stages.steps import SearchSetup, Step, rollout_step, search_step
from jaxps.stages.subspace import check_subspace, lift_into, subspace_step
from jaxps.tasks.base import finite_or_worst


def take_better(job: Job, result: SearchResult, due):
    """The job with ``result``'s θ where ``due`` and it solves τ or reaches at least the
    job's task reward; the result's generations are added where ``due``."""
    take = due & (result.solved | (result.reward >= job.reward))
    job = masked(take, job._replace(theta=result.theta, reward=result.reward), job)
    return job._replace(generations=job.generations + jnp.where(due, result.n_generations, 0))


def from_home_steps(parts: Parts, search: Search, due, budget, subspace_generations,
                    finish) -> tuple[Step, ...]:
    """A search from home on R alone with the search's σ₀, where ``due(job, ctx)``:
    home's rollout, a subspace search first (``subspace_generations``; None: none), then
    the full-space ``search`` for ``budget(job, ctx)`` generations at most (None: its
    cap), from home or the subspace's best.

    ``finish(result, due, job, ctx) -> job`` takes the full-space search's SearchResult;
    the steps' rollouts are home's, the subspace's and the full space's.
    """
    home = parts.task.theta_home

    def home_prepare(key, job, ctx, state, prev):
        return None, home, ctx.tau, due(job, ctx)

    steps = [rollout_step(home_prepare, lambda aux, reward, on, job, ctx: (job, jnp.int32(on)))]

    def from_rollout(mem, ctx):  # (start (θ, objective, reward), due) after home's rollout
        r_home = finite_or_worst(mem.reward)
        return (home, r_home, r_home), mem.due

    start_of = from_rollout
    if subspace_generations is not None:
        def sub_setup(key, job, ctx, state, prev):
            (theta, obj, reward), on = from_rollout(prev, ctx)
            mean = jnp.zeros(len(parts.task.subspace))
            return SearchSetup(jax.random.split(key)[0], mean, ctx.search_params,
                               ctx.threshold, (obj, reward), ~on, home, jnp.float32(0.0),
                               ctx.tau), (theta, on)

        sub = subspace_step(parts, subspace_generations, sub_setup,
                            lambda result, theta, on, job, ctx: (job, result.n_rollouts))
        steps.append(sub)
        lift = lift_into(jnp.asarray(parts.task.subspace))

        def start_of(mem, ctx):  # noqa: F811 (after the subspace search: its best)
            best = mem.carry
            return (lift(best.best_theta[None], mem.aux, ctx)[0], best.best_objective,
                    best.best_reward), mem.aux[1]

    def full_setup(key, job, ctx, state, prev):
        (theta, obj, reward), on = start_of(prev, ctx)
        skip = ~on | (reward >= ctx.threshold)
        cap = None if budget is None else budget(job, ctx)
        return SearchSetup(jax.random.split(key)[1], theta, ctx.search_params, ctx.threshold,
                           (obj, reward), skip, home, jnp.float32(0.0), ctx.tau), (on, cap)

    def full_finish(result, aux, job, ctx):
        return finish(result, aux[0], job, ctx), result.n_rollouts

    stop = None if budget is None else (lambda carry, aux, ctx: carry.generation >= aux[1])
    steps.append(search_step(search, full_setup, full_finish, stop=stop))
    return tuple(steps)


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

    def due(job: Job, ctx: TaskContext):
        return job.gave_up & unsolved(job, ctx)

    def budget(job: Job, ctx: TaskContext):
        return ctx.parts.search.max_generations - job.generations

    def finish(result, on, job: Job, ctx: TaskContext):
        job = take_better(job, result, on)
        return job._replace(gave_up=jnp.bool_(False), ps_learns=job.ps_learns & ~on)

    def steps(parts: Parts):
        return from_home_steps(parts, parts.search, due, budget, subspace_generations, finish)

    return Stage("fallback", options={"subspace_generations": subspace_generations},
                 check=check, steps=steps)
