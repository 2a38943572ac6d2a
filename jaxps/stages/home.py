"""A start from home: where PS fails, roll out the home θ too and start from the better.

One rollout, counted, where the task is still unsolved and PS knows something at τ
(elsewhere θ_PS is home already); home becomes the start of the searches that follow
where its task reward is higher, and a home that reaches r_th is the task's solution.
"""

from __future__ import annotations

from jaxps.stages.base import Job, Stage, TaskContext, start_step, unsolved


def home_start() -> Stage:
    """The stage ``home``: roll out θ_home where PS fails (see the module doc)."""

    def candidate(job: Job, ctx: TaskContext, state):
        return ctx.parts.task.theta_home, unsolved(job, ctx) & ctx.known

    return Stage("home", steps=lambda parts: (start_step(candidate, from_home=True),))
