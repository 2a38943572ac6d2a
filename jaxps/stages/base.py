"""The plan of one task: a chain of stages, each a small NamedTuple of pure functions.

For each training task the learner predicts θ_PS, rolls it out once (the PS check), and
runs its plan, a tuple of stages, in order. Every stage reads the task's ``TaskContext``
(constant over the task) and the ``Job`` (where the task stands: the best θ so far, its
reward, the α and σ₀ of the searches still to come, ...), and returns the Job as it leaves
it with the rollouts it spent. A stage acts only where its condition holds (most act only
where the task is still unsolved) and is masked elsewhere, so a plan runs under
``jax.jit(jax.vmap(...))``: a search that is not due runs no generation and counts no
rollout. The thesis's algorithm (Fig. 3.3) is the plan ``(policy_search(),)``. A stage
gives its rollouts as ask-tell ``steps`` (``jaxps.stages.steps``): the plan's steps run in
one loop with one rollout call per generation for every learner (``jaxps.stages.loop``).

A stage may keep state across tasks (``init``, ``learn``): the memory of solved tasks of
``nearest_start``, the statistics of ``uncertainty_sigma0``. ``learn`` runs after the
task, with what the learner consolidated.

Keys: the stage at position p (``Learner.stage_names``; 0 is the PS check) draws from
``fold_in(task key, STAGE_SALT + p)`` (apart from every key a search splits off); the plan's
Search part
(``task_key=True``) draws from the task key itself, so that a stage added before or after
it leaves its samples unchanged wherever the new stage does not act.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps.search import Search, SearchParams
from jaxps.skills import Skill
from jaxps.stages.loop import steps_run
from jaxps.stages.steps import Step, rollout_step
from jaxps.tasks.base import Task, finite_or_worst


class Parts(NamedTuple):
    """The learner's parts, static: what a stage's ``init`` and ``check`` may look at."""

    task: Task
    skill: Skill
    search: Search
    n_train_tasks: int


class TaskContext(NamedTuple):
    """What every stage may read about the task at hand (constant over the task)."""

    parts: Parts
    tau: jax.Array  # (E,) the task
    theta_ps: jax.Array  # (F,) θ_PS = θ_home + PS(τ)
    r_ps: jax.Array  # () its task reward
    known: jax.Array  # () bool, PS knows something at τ (else θ_PS is home)
    uncertainty: jax.Array  # () the skill's uncertainty u(τ)
    threshold: jax.Array  # () r_th
    search_params: SearchParams  # the search's params (σ₀ of a search from home)
    predict: Callable[[jax.Array], jax.Array]  # τ′ (E,) -> θ (F,) of the current skill
    position: int  # index of the running stage in ``Learner.stage_names``


class Job(NamedTuple):
    """Where one task stands between stages."""

    theta: jax.Array  # (F,) the best θ so far (the start of the next search)
    reward: jax.Array  # () its task reward R(θ; τ)
    source: jax.Array  # () int32, the position of the start θ came from (0: θ_PS)
    from_home: jax.Array  # () bool, the start is home (or PS knows nothing at τ)
    alpha: jax.Array  # () α of Eq. (3.3b) for the searches still to come
    sigma0: jax.Array  # () σ₀ of the searches still to come
    generations: jax.Array  # () int32, full-space search generations so far
    gave_up: jax.Array  # () bool, the last search gave up (``policy_search``)
    ps_learns: jax.Array  # () bool, False: θ* goes into the stages' memories, not PS
    label: jax.Array  # (E,) the task θ* is consolidated at (τ; ``hindsight_label``)


class _StageFields(NamedTuple):
    name: str
    run: Callable[..., tuple[Job, jax.Array]] | None = None
    options: dict = {}
    init: Callable | None = None
    learn: Callable | None = None
    check: Callable | None = None
    remembers: bool = False
    task_key: bool = False
    steps: Callable | None = None


class Stage(_StageFields):
    """One step of a task's plan; its fields are checked when it is made (``check_stage``).

    Attributes:
        name: the stage's name, a non-empty string (``jaxps.stages.make(name, **options)``
            rebuilds it).
        run: (key, job, ctx, state) -> (job, rollouts () integer): the stage on one task
            (``make_learner`` traces it once on abstract values and checks what it returns);
            made from ``steps`` where only those are given.
        steps: optional (parts) -> tuple of ``jaxps.stages.steps.Step``: the stage's
            rollouts as ask-tell steps, which the plan's loop rolls out together with
            every other stage's in one call (``jaxps.stages.loop``). A stage with ``run``
            alone runs between the loops, with rollout calls of its own.
        options: JSON-able settings of the factory, by name (they rebuild it).
        init: optional (key, parts) -> state kept across tasks (None: stateless).
        learn: optional (state, job, ctx, into_ps () bool) -> state, after the task
            (``into_ps``: θ* = ``job.theta`` went into PS).
        check: optional (parts) -> None, raises ValueError where the stage cannot run
            with these parts (called by ``make_learner``).
        remembers: the stage keeps solved tasks in a memory of its own (``learn``), so a
            θ* that PS does not learn (``Job.ps_learns``) is still kept.
        task_key: draw from the task's key itself (the plan's Search part).
    """

    __slots__ = ()

    def __new__(cls, *args, **kwargs):
        stage = super().__new__(cls, *args, **kwargs)
        if stage.run is None and callable(stage.steps):
            stage = stage._replace(run=steps_run(stage.steps))
        return check_stage(stage)


def check_stage(stage: Stage) -> Stage:
    """``stage`` if its fields are of the protocol's types: a non-empty str name, a
    callable run, a dict of JSON-able options with str keys, callables or None for init,
    learn and check, bools for remembers and task_key; else TypeError/ValueError naming
    the field (and the stage)."""
    if not isinstance(stage.name, str):
        raise TypeError(f"Stage name must be a non-empty str, got {type(stage.name).__name__} "
                        f"{stage.name!r:.60}")
    if not stage.name:
        raise ValueError("Stage name must be a non-empty str, got ''")
    where = f"stage {stage.name!r}"
    if not callable(stage.run):
        raise TypeError(f"{where}: run must be callable (key, job, ctx, state) -> (job, "
                        f"rollouts), got {type(stage.run).__name__}")
    for field in ("init", "learn", "check", "steps"):
        value = getattr(stage, field)
        if value is not None and not callable(value):
            raise TypeError(f"{where}: {field} must be callable or None, got "
                            f"{type(value).__name__}")
    for field in ("remembers", "task_key"):
        if not isinstance(getattr(stage, field), bool):
            raise TypeError(f"{where}: {field} must be True or False, got "
                            f"{getattr(stage, field)!r:.60}")
    if not isinstance(stage.options, dict) or not all(isinstance(k, str) for k in stage.options):
        raise TypeError(f"{where}: options must be a dict of settings by name, got "
                        f"{stage.options!r:.80}")
    try:
        json.dumps(stage.options)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{where}: options must be JSON data (they rebuild the stage and are "
                        f"saved with it): {err}") from None
    return stage


def unsolved(job: Job, ctx: TaskContext):
    """() bool, the task's best θ so far misses r_th."""
    return job.reward < ctx.threshold


def masked(keep_new, new, old):
    """``new`` where ``keep_new`` (() bool), else ``old``, leaf by leaf."""
    return jax.tree.map(lambda a, b: jnp.where(keep_new, a, b), new, old)


def regularized_objective(task: Task, tau, anchor, alpha):
    """Objective of a search: thetas (N, F) -> (R_α (N,), R (N,)).

    R_α(θ) = R(θ; τ) − α‖θ − anchor‖, the thesis's Eq. (3.3); the anchor is θ_PS (α = 0:
    the task reward alone).
    """

    def objective_fn(thetas):
        reward, _ = task.rollout_reward(thetas, tau)
        return reward - alpha * jnp.linalg.norm(thetas - anchor, axis=-1), reward

    return objective_fn


def job_objective(job: Job, ctx: TaskContext):
    """(objective_fn of the job's α anchored at θ_PS, (R_α, R) of the job's θ)."""
    objective_fn = regularized_objective(ctx.parts.task, ctx.tau, ctx.theta_ps, job.alpha)
    start = job.reward - job.alpha * jnp.linalg.norm(job.theta - ctx.theta_ps)
    return objective_fn, (start, job.reward)


def try_start(job: Job, ctx: TaskContext, theta, due, from_home: bool):
    """Roll out a start candidate θ (F,) where ``due`` (() bool); it becomes the job's
    start (``source``: this stage) where its task reward is higher. Returns (job,
    rollouts () int32). (A stage's own rollout call: ``start_step`` is the same as a step
    of the plan's loop.)"""
    reward = rollout_where(ctx.parts.task, due, theta, ctx.tau)
    return better_start(job, ctx, theta, reward, due, from_home)


def better_start(job: Job, ctx: TaskContext, theta, reward, due, from_home: bool):
    """(job, rollouts () int32): θ (F,) of task reward ``reward`` (NaN: not rolled out)
    becomes the job's start where ``due`` and it is higher than the job's."""
    reward = finite_or_worst(reward)
    better = due & (reward > job.reward)
    new = job._replace(theta=theta.astype(job.theta.dtype), reward=reward,
                       source=jnp.int32(ctx.position), from_home=jnp.bool_(from_home))
    return masked(better, new, job), jnp.int32(due)


def start_step(candidate: Callable, from_home: bool) -> Step:
    """A start candidate as a step: ``candidate(job, ctx, state) -> (θ (F,), due () bool)``
    is rolled out where due (1 rollout) and becomes the job's start where its task reward
    is higher (``better_start``)."""

    def prepare(key, job, ctx, state, prev):
        theta, due = candidate(job, ctx, state)
        return theta, theta, ctx.tau, due

    def finish(theta, reward, due, job, ctx):
        return better_start(job, ctx, theta, reward, due, from_home)

    return rollout_step(prepare, finish)


def rollout_where(task: Task, due, theta, tau):
    """() task reward of θ (F,) for τ where ``due`` (() bool), NaN elsewhere: a θ of NaN is
    not rolled out by a simulator behind a host callback (``host_map``)."""
    return task.rollout_reward(jnp.where(due, theta, jnp.nan)[None], tau)[0][0]


def solved_first(search: Search) -> bool:
    """Whether ``search`` ranks by (solves, objective): a stage's own search ranks like it."""
    return bool(search.config.get("solved_first", False))


STAGE_SALT = 1_000_003  # fold_in(key, i) is split(key, n)[i]: stage keys start far above


def stage_key(stage: Stage, key, position: int):
    """The key the stage at ``position`` draws from (the module doc)."""
    return key if stage.task_key else jax.random.fold_in(key, STAGE_SALT + position)
