"""Labels inside the success region: search on from θ* until it clears a margin.

A search stops at the first θ that reaches r_th, a θ on the rim of the success region;
PS learning it learns targets blurred by up to the tolerance, and its own predictions,
blurred again by its fit, land on both sides of the rim. Where the task is solved, this
stage searches on from θ* on the task reward R alone (no pull toward θ_PS) until

    R(θ; τ) ≥ r_m = f² · r_th,

for a reward R = −error² (r_th = −tolerance²) an error of at most f · tolerance, or
until ``generations`` generations ran, with σ₀ = ``sigma_fraction`` · the job's σ₀. θ*
becomes the search's best (its task reward is never below θ*'s); a θ* that already clears
the margin costs nothing. Its rollouts are its column of ``rollouts_by_stage``; its
generations are not added to ``Job.generations`` (the searches' that solved the task,
which ``uncertainty_sigma0`` learns from). Put it after the searches that solve the
task, before ``hindsight`` (whose exact labels leave it little to do).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxps import validation
from jaxps.stages.base import Job, Parts, Stage, TaskContext, unsolved
from jaxps.stages.steps import SearchSetup, search_step


def margin_threshold(threshold, error_fraction: float):
    """() r_m = f² · r_th, the reward of an error f · tolerance where R = −error²."""
    return error_fraction**2 * threshold


def label_margin(error_fraction: float = 0.5, generations: int = 5,
                 sigma_fraction: float = 0.5) -> Stage:
    """The stage ``margin`` (see the module doc).

    Args:
        error_fraction: f in (0, 1): the label's error at most f · tolerance.
        generations: the margin search's cap (its rollouts: generations × Nλ at most).
        sigma_fraction: its σ₀ as a fraction of the job's σ₀, in (0, 1].
    """
    if not 0.0 < validation.positive_float("margin error_fraction", error_fraction) < 1.0:
        raise ValueError(f"margin error_fraction must be in (0, 1), got {error_fraction!r}")
    generations = validation.positive_int("margin generations", generations)
    if not 0.0 < validation.positive_float("margin sigma_fraction", sigma_fraction) <= 1.0:
        raise ValueError(f"margin sigma_fraction must be in (0, 1], got {sigma_fraction!r}")

    def check(parts: Parts):
        if not parts.task.reward_threshold < 0:
            raise ValueError(f"the margin stage needs a reward −error² (r_th < 0); task "
                             f"{parts.task.name!r} has r_th = {parts.task.reward_threshold}")

    def setup(key, job: Job, ctx: TaskContext, state, prev):
        target = margin_threshold(ctx.threshold, error_fraction)
        due = ~unsolved(job, ctx) & (job.reward < target)
        params = ctx.search_params._replace(sigma0=sigma_fraction * job.sigma0)
        return SearchSetup(key, job.theta, params, target, (job.reward, job.reward), ~due,
                           job.theta, jnp.float32(0.0), ctx.tau), due

    def finish(result, due, job: Job, ctx: TaskContext):
        better = due & (result.reward > job.reward)
        theta = jnp.where(better, result.theta, job.theta).astype(job.theta.dtype)
        reward = jnp.where(better, result.reward, job.reward).astype(job.reward.dtype)
        return job._replace(theta=theta, reward=reward), result.n_rollouts

    def steps(parts: Parts):
        return (search_step(parts.search, setup, finish,
                            stop=lambda carry, due, ctx: carry.generation >= generations),)

    return Stage("margin", options={"error_fraction": error_fraction,
                                    "generations": generations,
                                    "sigma_fraction": sigma_fraction}, check=check,
                 steps=steps)
