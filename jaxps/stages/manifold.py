"""A search on the skill's own task manifold before the policy space.

After Queißer & Steil (Frontiers in Robotics and AI, 2018): the skill maps every task τ′
to a policy θ(τ′) = θ_home + PS(τ′), an E-dimensional manifold inside the F-dimensional
policy space. For a task that PS(τ) misses, CMA-ES first searches τ′ (E dimensions, a few
rollouts per generation) for the manifold point that does best on τ,

    u* = argmax_u R(θ(τ′(u)); τ) − α‖θ(τ′(u)) − θ_PS‖,   τ′(u) = low + u (high − low),

with u the task box scaled to [0, 1]^E (clipped to it), started at u(τ) with step size
``sigma`` (in u's units: a fraction of the box). θ(τ′*) becomes the job's start where its
task reward is higher (it solves τ if it reaches r_th). Skipped where PS knows nothing at
τ (its manifold is the point home there). Every rollout counts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.search import es_search, search_params
from jaxps.stages.base import Job, Stage, TaskContext, masked, solved_first, unsolved
from jaxps.stages.steps import SearchSetup, search_step


def manifold_search(generations: int = 5, sigma: float = 0.1,
                    pop_size: int | None = None) -> Stage:
    """The stage ``manifold`` (see the module doc).

    Args:
        generations: CMA-ES generations at most; sigma: σ₀ in u (a fraction of the box);
        pop_size: rollouts per generation (None: 4 + ⌊3 ln E⌋).
    """
    generations = validation.positive_int("manifold generations", generations)
    sigma = validation.positive_float("manifold sigma", sigma)
    if pop_size is not None:
        pop_size = validation.positive_int("manifold pop_size", pop_size, minimum=2,
                                           maximum=100_000)

    def search_of(parts):
        return es_search(parts.task.task_dim, "cma_es", pop_size=pop_size,
                         max_generations=generations, sigma0=sigma,
                         solved_first=solved_first(parts.search))

    def box(ctx: TaskContext):
        return jnp.asarray(ctx.parts.task.task_low), jnp.asarray(ctx.parts.task.task_high)

    def policy(u, ctx: TaskContext):
        low, high = box(ctx)
        return ctx.predict(low + jnp.clip(u, 0.0, 1.0) * (high - low))

    def setup(key, job: Job, ctx: TaskContext, state, prev):
        low, high = box(ctx)
        due = unsolved(job, ctx) & ctx.known
        search = search_of(ctx.parts)
        return SearchSetup(key, (ctx.tau - low) / (high - low), search_params(search),
                           ctx.threshold, (ctx.r_ps, ctx.r_ps), ~due, ctx.theta_ps,
                           job.alpha, ctx.tau), due

    def finish(result, due, job: Job, ctx: TaskContext):
        better = due & (result.reward > job.reward)
        new = job._replace(theta=policy(result.theta, ctx), reward=result.reward,
                           source=jnp.int32(ctx.position), from_home=jnp.bool_(False))
        return masked(better, new, job), result.n_rollouts

    def steps(parts):
        return (search_step(search_of(parts), setup, finish,
                            lift=lambda us, due, ctx: jax.vmap(lambda u: policy(u, ctx))(us)),)

    return Stage("manifold", steps=steps,
                 options={"generations": generations, "sigma": sigma, "pop_size": pop_size})
