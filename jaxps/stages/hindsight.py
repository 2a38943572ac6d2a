"""Hindsight labels: consolidate θ* at the task it achieved, not at the target it missed.

A θ* that reaches r_th may miss its target τ by up to the tolerance; PS learning (τ, θ*)
learns a target blurred by the tolerance. Where the task can say which task a rollout
achieved (``Task.outcome(θ) -> τ′``: the planar arm's hand position), this stage sets the
label to τ′ = outcome(θ*) where R(θ*; τ′) ≥ R(θ*; τ) (the reward confirms it), else τ.
Checking R at τ′ rolls θ* out once more: one rollout, counted, on every solved task.
Put it last.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps.stages.base import Job, Parts, Stage, TaskContext, unsolved
from jaxps.stages.steps import rollout_step


def check_outcome(parts: Parts) -> None:
    """``task.outcome`` must map θ (F,) to a task τ′ (E,)."""
    task = parts.task
    if task.outcome is None:
        raise ValueError(f"hindsight labels need the task's outcome (the task a rollout "
                         f"achieves); task {task.name!r} has none")
    if not callable(task.outcome):
        raise ValueError(f"task {task.name!r}: outcome must be a function θ (F,) -> τ′ (E,), "
                         f"got {task.outcome!r}")
    probe = jax.eval_shape(lambda th: jnp.asarray(task.outcome(th)),
                           jax.ShapeDtypeStruct((task.num_params,), jnp.float32))
    if probe.shape != (task.task_dim,):
        raise ValueError(f"task {task.name!r}: outcome must map θ ({task.num_params},) to a "
                         f"task ({task.task_dim},), got shape {probe.shape}")


def hindsight_label() -> Stage:
    """The stage ``hindsight`` (see the module doc): it sets ``Job.label``; 1 rollout
    where the task is solved."""

    def prepare(key, job: Job, ctx: TaskContext, state, prev):
        task, solved = ctx.parts.task, ~unsolved(job, ctx)  # (a label matters where solved)
        theta = jnp.where(solved, job.theta, jnp.nan)
        achieved = jnp.asarray(task.outcome(theta)).astype(ctx.tau.dtype)
        return achieved, job.theta, achieved, solved

    def finish(achieved, reward, solved, job: Job, ctx: TaskContext):
        confirmed = reward >= job.reward  # R(θ*; τ′) (NaN where not solved: τ)
        return job._replace(label=jnp.where(confirmed, achieved, ctx.tau)), jnp.int32(solved)

    return Stage("hindsight", check=check_outcome,
                 steps=lambda parts: (rollout_step(prepare, finish),))
