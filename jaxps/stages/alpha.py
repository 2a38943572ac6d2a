"""No regularization of reward toward a PS that knows nothing at τ.

Where PS knows nothing at τ, θ_PS is home and there is nothing to stay close to: this
stage sets α = 0 (Eq. 3.3b) for the searches that follow there, so the first task (with a
tiled skill: the first of each cell) is a plain search from home. No rollout.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxps.stages.base import Job, Stage, TaskContext
from jaxps.stages.steps import no_rollout_step


def alpha_once_learned() -> Stage:
    """The stage ``alpha_once_learned`` (see the module doc); put it before the searches."""

    def update(key, job: Job, ctx: TaskContext, state):
        del key, state
        return job._replace(alpha=jnp.where(ctx.known, job.alpha, 0.0))

    return Stage("alpha_once_learned", steps=lambda parts: (no_rollout_step(update),))
