"""A start from home: where PS fails, roll out the home θ too and start from the better.

One rollout, counted, where the task is still unsolved and PS knows something at τ
(elsewhere θ_PS is home already); home becomes the start of the searches that follow
where its task reward is higher, and a home that reaches r_th is the task's solution.
"""

from __future__ import annotations

from jaxps.stages.base import Job, Stage, TaskContext, try_start, unsolved


def home_start() -> Stage:
    """The stage ``home``: roll out θ_home where PS fails (see the module doc)."""

    def run(key, job: Job, ctx: TaskContext, state):
        del key, state
        due = unsolved(job, ctx) & ctx.known
        return try_start(job, ctx, ctx.parts.task.theta_home, due, from_home=True)

    return Stage("home", run)
