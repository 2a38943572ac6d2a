"""A start from the nearest solved task: its θ* is rolled out where PS fails.

The stage keeps a memory of every solved task's (label, θ* − home), also of those PS does
not learn (``Job.ps_learns``); where the task is unsolved and a solved task exists (in τ's
own cell for a tiled skill), the nearest one's θ* costs one rollout, counted, and becomes
the start of the searches that follow where its task reward is higher (one that reaches
r_th is the task's solution).
"""

from __future__ import annotations

from jaxps.skills import Skill, nearest_skill, tiled_skill
from jaxps.stages.base import Job, Parts, Stage, TaskContext, masked, start_step, unsolved


def solved_memory(parts: Parts) -> Skill:
    """The memory of solved tasks: a nearest-neighbour skill of ``n_train_tasks`` slots,
    tiled like the skill if that is tiled, so that the nearest solved task is looked up
    in τ's own cell (a θ* behind another opening of the reaching grid scores better than
    a colliding θ_PS and starts a search that cannot reach τ)."""
    if parts.skill.name == "tiled":
        return tiled_skill(parts.task, parts.skill.config["cells"], base="nearest",
                           capacity=parts.n_train_tasks)
    return nearest_skill(parts.task, parts.n_train_tasks)


def nearest_start() -> Stage:
    """The stage ``nearest`` (see the module doc); its state is the memory."""

    def init(key, parts: Parts):
        memory = solved_memory(parts)
        return memory.init(key, memory.default_params)

    def candidate(job: Job, ctx: TaskContext, state):
        memory, home = solved_memory(ctx.parts), ctx.parts.task.theta_home
        theta = home + memory.predict(state, ctx.tau).astype(home.dtype)
        return theta, unsolved(job, ctx) & (memory.count(state, ctx.tau) > 0)

    def learn(state, job: Job, ctx: TaskContext, into_ps):
        del into_ps
        memory, home = solved_memory(ctx.parts), ctx.parts.task.theta_home
        new = memory.update(state, job.label, job.theta - home, memory.default_params)
        return masked(~unsolved(job, ctx), new, state)

    return Stage("nearest", init=init, learn=learn, remembers=True,
                 steps=lambda parts: (start_step(candidate, from_home=False),))
