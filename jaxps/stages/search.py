"""The learner's Search part as a stage: a search from the job's start on R_α.

CMA-ES (or any Search) maximizes R_α(θ) = R(θ; τ) − α‖θ − θ_PS‖ (the thesis's Eq. 3.3)
from the job's θ with the job's σ₀, where the task is still unsolved, until its task
reward reaches r_th or the generation cap (the thesis's line 10).

With ``give_up_window`` W, a search that starts from PS's side (not from home) gives up
after generation g once its last W generations gained less than half the gap to r_th
still left,

    R*_g − R*_{g−W} < ½ · (r_th − R*_g),   R*_g: the task reward of its best after g,

and sets ``Job.gave_up``, so that a later stage (``fallback_from_home``) searches from
home with the generations left under the cap: on the reaching task a start in an arm
posture that cannot reach τ otherwise creeps toward r_th until the cap.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxps import validation
from jaxps.search import SearchCarry
from jaxps.stages.base import Job, Parts, Stage, TaskContext, job_objective, unsolved
from jaxps.stages.steps import SearchSetup, search_step

PROGRESS = 0.5  # p of the give-up test: the last W generations closed less than p · gap


def closes_gap_slowly(carry: SearchCarry, window: int, reward_threshold):
    """() bool: R*_g − R*_{g−W} < ½ · (r_th − R*_g) after generation g, with R* the task
    reward of the best after each generation (``carry.history``), once more than W
    generations ran and while the task is not solved (all −inf compares False)."""
    g = carry.generation
    now = carry.history[g - 1]
    before = carry.history[jnp.maximum(g - 1 - window, 0)]
    gap = reward_threshold - now
    return (g - 1 - window >= 0) & (carry.solved_at < 0) & (gap > 0) & (
        now - before < PROGRESS * gap)


def policy_search(give_up_window: int | None = None) -> Stage:
    """The stage ``search`` (see the module doc).

    Args:
        give_up_window: W of the give-up test (None: the search runs to r_th or the cap).
    """
    if give_up_window is not None:
        give_up_window = validation.positive_int("give_up_window", give_up_window)

    def check(parts: Parts):
        cap = parts.search.max_generations
        if give_up_window is not None and give_up_window >= cap - 1:
            raise ValueError(f"give_up_window must be below max_generations - 1 = {cap - 1}"
                             f" (a search is tested after W + 1 generations), got "
                             f"{give_up_window}")

    def setup(key, job: Job, ctx: TaskContext, state, prev):
        _, start = job_objective(job, ctx)
        due = unsolved(job, ctx)
        params = ctx.search_params._replace(sigma0=job.sigma0)
        may_give_up = ~job.from_home
        return SearchSetup(key, job.theta, params, ctx.threshold, start, ~due,
                           ctx.theta_ps, job.alpha, ctx.tau), (due, may_give_up)

    def stop(carry, aux, ctx: TaskContext):
        return aux[1] & closes_gap_slowly(carry, give_up_window, ctx.threshold)

    def finish(result, aux, job: Job, ctx: TaskContext):
        due, may_give_up = aux
        gave_up = (give_up_window is not None) & due & may_give_up & ~result.solved & (
            result.n_generations < ctx.parts.search.max_generations)
        job = job._replace(theta=result.theta, reward=result.reward, gave_up=gave_up,
                           generations=job.generations + result.n_generations)
        return job, result.n_rollouts

    def steps(parts: Parts):
        return (search_step(parts.search, setup, finish,
                            stop=None if give_up_window is None else stop),)

    return Stage("search", options={"give_up_window": give_up_window}, check=check,
                 task_key=True, steps=steps)
