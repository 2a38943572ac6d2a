"""The bootstrapping learner (the thesis's Fig. 3.3): predict, run the plan, consolidate.

For each training task τ_i (a ``lax.scan`` over tasks):

    θ_PS ← θ_home + skill.predict(τ_i)          the skill predicts the offset from home
    r_PS ← R(θ_PS; τ_i)                           1 rollout, the PS check
    θ*, r* ← the plan's stages, in order          thesis: a search from θ_PS on R_α (line 10)
    if r* ≥ r_th: skill ← skill.update(τ_i, θ* − θ_home)              lines 11-12
    evaluate the skill alone on the held-out tasks (vmapped)         lines 14-18

A learner is made of parts: a Task (``jaxps.tasks``), a Skill (``jaxps.skills``: by
default ``select_skill``, which predicts with whichever of its fits has erred least), a
Search (``jaxps.search``: CMA-ES by default) and a plan, a tuple of stages
(``jaxps.stages``: the thesis's is ``THESIS``, one search). ``run(key, params)`` is
``jax.jit(jax.vmap(run))``-able, so many seeds × conditions run in one call.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import weakref
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import search as searches
from jaxps import skills, stages, validation
from jaxps.elm import as_task
from jaxps.search import Search, SearchParams, SearchResult, es_search, search_params
from jaxps.search.base import search_result
from jaxps.skills import Skill, select_skill
from jaxps.stages.base import STAGE_SALT, Job, Parts, Stage, TaskContext, masked, stage_key
from jaxps.stages.loop import Entry, HeldOut, run_steps
from jaxps.stages.steps import SearchSetup, Step, rollout_step, search_step
from jaxps.tasks.base import Task, finite_or_worst


class LearnerConfig(NamedTuple):
    """Static sizes of a learner's run, and how it picks its training tasks.

    Attributes:
        n_train_tasks: training tasks per run (scan length of ``run``).
        n_eval_tasks: held-out tasks evaluated after every training task.
        n_candidates: K, tasks drawn from the sampler per training task; the learner trains
            on the one ``score`` ranks highest (``jaxps.active``). 1: each task as drawn.
        score: with K > 1, a score of ``jaxps.active.SCORES`` ("uncertainty",
            "variance_reduction").
        tasks_at_once: T, training tasks whose plans run side by side from the same PS,
            their θ* consolidated in order after (batched bootstrapping: on a GPU the
            cost is sequential generations, and T tasks share each generation's rollout
            call). 1: the thesis's order, each task from the PS of all tasks before it.
    """

    n_train_tasks: int = 30
    n_eval_tasks: int = 32
    n_candidates: int = 1
    score: str = "uncertainty"
    tasks_at_once: int = 1


class LearnerParams(NamedTuple):
    """Hyperparameters as arrays, so that a batch of them can be vmapped.

    Attributes:
        alpha: () weight α of the regularization of reward, Eq. (3.3b), in reward units
            per unit of ‖θ − θ_PS‖.
        reward_threshold: () r_th.
        skill: the skill's params (e.g. ``ELMParams(ridge, forgetting)``).
        search: the search's ``SearchParams`` (σ₀ of a search from home).
    """

    alpha: jax.Array
    reward_threshold: jax.Array
    skill: Any
    search: SearchParams


class LearnerState(NamedTuple):
    """Carry of the task loop."""

    ps: Any  # the skill's state (ELMState, ...)
    key: jax.Array  # PRNG key for the tasks still to come
    stages: tuple  # each stage's state across tasks (None for a stateless stage)
    n_consolidated: jax.Array  # () int32, θ* that PS learned


class TaskRecord(NamedTuple):
    """What happened on one training task; ``run`` stacks these to (n_tasks, ...)."""

    tau: jax.Array  # (E,) the training task
    label: jax.Array  # (E,) the task θ* was consolidated at (τ, or a hindsight label)
    rollouts: jax.Array  # () int32, all rollouts of the task (= rollouts_by_stage.sum())
    rollouts_by_stage: jax.Array  # (S,) int32, per ``Learner.stage_names`` (0: the PS check)
    generations: jax.Array  # () int32, full-space search generations
    sigma0: jax.Array  # () σ₀ the task's main search started with (``Job.sigma0``)
    source: jax.Array  # () int32, the ``stage_names`` index of the start that won (0: θ_PS)
    r_ps: jax.Array  # () task reward of θ_PS
    r_opt: jax.Array  # () task reward of θ*
    consolidated: jax.Array  # () bool, θ* went into the skill
    w_out_norm: jax.Array  # () skill complexity after the task (‖W_out‖ for the ELM)
    skill_form: jax.Array  # () int32, the skill's form after the task (``Skill.form``; -1)
    eval_success_rate: jax.Array  # () fraction of held-out tasks the skill alone solves
    eval_error: jax.Array  # () mean task error of the skill alone on held-out tasks
    theta_opt: jax.Array  # (F,) θ*


class Learner(NamedTuple):
    """A learner: its parts and its pure functions (see ``make_learner``)."""

    task: Task
    skill: Skill
    search: Search
    plan: tuple[Stage, ...]
    config: LearnerConfig
    init: Callable[[jax.Array, LearnerParams], LearnerState]
    predict: Callable[[LearnerState, jax.Array], jax.Array]
    step: Callable[..., tuple[LearnerState, TaskRecord]]
    run_tasks: Callable[..., tuple[LearnerState, TaskRecord]]
    run: Callable[..., tuple[LearnerState, TaskRecord]]

    @property
    def pop_size(self) -> int:
        return self.search.pop_size

    @property
    def stage_names(self) -> tuple[str, ...]:
        """Names of ``TaskRecord.rollouts_by_stage``'s entries: the PS check, the stages."""
        return ("ps", *(stage.name for stage in self.plan))


def make_params(learner: Learner, alpha=0.0, reward_threshold=None, **overrides) -> LearnerParams:
    """LearnerParams with the parts' defaults; validated on the host.

    Args:
        learner: from ``make_learner``.
        alpha: α of Eq. (3.3b), >= 0.
        reward_threshold: r_th (default the task's).
        **overrides: fields of the skill's or the search's params by name, e.g.
            ``ridge=1e-5`` (ELM), ``forgetting=0.99`` (ELM), ``sigma0=0.1`` (search;
            default: ``jaxps.search.search_params``, the search's option, else the task's).

    Every value may be a scalar or an array of one common shape (a batch of learners).
    """
    if not isinstance(learner, Learner):
        raise TypeError(f"make_params takes a Learner (from make_learner), got "
                        f"{type(learner).__name__}")
    _host_values({"alpha": alpha, "reward_threshold": reward_threshold, **overrides})
    skill_p = learner.skill.default_params
    search_p = search_params(learner.search, learner.task)
    known = set(skill_p._fields) | set(search_p._fields)
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown params {sorted(unknown)}; this learner takes alpha, "
                         f"reward_threshold, {', '.join(sorted(known))}")
    fields = {"alpha": alpha, "reward_threshold": (learner.task.reward_threshold
                                                   if reward_threshold is None
                                                   else reward_threshold)}
    values = {**fields, **skill_p._asdict(), **search_p._asdict(), **overrides}
    arrays = {k: _param_array(k, v) for k, v in values.items()}
    validation.check_params(arrays)
    for name, (low, high, why) in learner.skill.param_ranges.items():
        if name in arrays and not np.all((arrays[name] >= low) & (arrays[name] <= high)):
            raise ValueError(f"{name} must be in [{low:g}, {high:g}] for the "
                             f"{learner.skill.name} skill, got {values[name]!r}: {why}")
    shapes = {a.shape for a in arrays.values()} - {()}
    if len(shapes) > 1:
        raise ValueError(f"params must share one batch shape, got {sorted(shapes)}")
    shape = shapes.pop() if shapes else ()

    def array(name):
        return jnp.broadcast_to(jnp.asarray(arrays[name], jnp.float32), shape)

    return LearnerParams(
        alpha=array("alpha"), reward_threshold=array("reward_threshold"),
        skill=type(skill_p)(*[array(f) for f in skill_p._fields]),
        search=type(search_p)(*[array(f) for f in search_p._fields]))


def _host_values(values: dict) -> None:
    """``make_params`` runs on the host: a traced value (inside ``jax.jit`` or
    ``jax.vmap``) is a TypeError naming it."""
    for name, value in values.items():
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(value)):
            raise TypeError(f"make_params: {name} is a traced value (make_params was called "
                            "inside jax.jit or jax.vmap); call it outside and pass the "
                            "LearnerParams in, e.g. jax.jit(learner.run)(key, params)")


def _param_array(name: str, value) -> np.ndarray:
    """A hyperparameter as a real NumPy array (a bool is not a number, an empty array no
    condition) whose nonzero values stay nonzero in float32."""
    if isinstance(value, (bool, np.bool_)) or np.asarray(value).dtype == bool:
        raise TypeError(f"{name} must be a number, got {value!r}")
    arr = validation.real_array(name, value)
    if arr.size == 0:
        raise ValueError(f"{name} must hold at least one value (one per learner), got "
                         f"{value!r}")
    if np.any((arr != 0) & (np.asarray(arr, np.float32) == 0)):
        raise ValueError(f"{name} = {value!r} underflows float32 to 0")
    return arr


def search_task(task: Task, search: Search, key, tau, mean, params: LearnerParams,
                start_reward=None, start_done=False) -> SearchResult:
    """Search on R_α(θ) = R(θ; τ) − α‖θ − mean‖ from ``mean``.

    ``start_reward`` is R(mean; τ) if the caller already paid that rollout; otherwise
    ``mean`` is rolled out here (in the search's loop: one rollout call) and that rollout
    is counted in ``n_rollouts``.
    """
    if start_reward is not None:
        objective_fn = stages.regularized_objective(task, tau, mean, params.alpha)
        return search.run(key, objective_fn, mean, params.search, params.reward_threshold,
                          (start_reward, start_reward), start_done)

    def prepare(k, job, ctx, state, prev):
        return None, mean, tau, jnp.bool_(True)

    def setup(k, job, ctx, state, prev):
        return SearchSetup(key, mean, params.search, params.reward_threshold,
                           (prev.reward, prev.reward), jnp.asarray(start_done), mean,
                           params.alpha, tau), None

    steps = (rollout_step(prepare, lambda aux, reward, due, job, ctx: (job, jnp.int32(1))),
             search_step(search, setup, lambda result, aux, job, ctx: (job, jnp.int32(0))))
    reward = jax.eval_shape(task.rollout_reward, mean[None], tau)[0]
    worst = jnp.full((), -jnp.inf, reward.dtype)
    job = Job(mean, worst, jnp.int32(0), jnp.bool_(True), params.alpha,
              params.search.sigma0, jnp.int32(0), jnp.bool_(False), jnp.bool_(True), tau)
    ctx = TaskContext(Parts(task, None, search, 1), tau, mean, worst, jnp.bool_(False),
                      worst, params.reward_threshold, params.search, None, 0)
    ran = run_steps([Entry(step, key, None, 0, i > 0) for i, step in enumerate(steps)],
                    job, ctx)
    mem = ran.mems[1]
    result = search_result(mem.carry, search.pop_size, mem.setup.threshold)
    return result._replace(n_rollouts=result.n_rollouts + 1)


def evaluate(task: Task, predict, state, eval_taus):
    """The skill alone on held-out tasks (M, E): (success rate (), mean task error ())."""
    thetas = jax.vmap(lambda t: predict(state, t))(eval_taus)
    _, info = jax.vmap(lambda th, t: task.rollout_reward(th[None], t))(thetas, eval_taus)
    return jnp.mean(info.success[:, 0]), jnp.mean(info.error[:, 0])


def sample_tasks(learner: Learner, key):
    """The task sequence of one seed: (train (N, E), eval (M, E)); with K =
    ``config.n_candidates`` > 1 the training candidates (N, K, E)."""
    return _sample(learner.task, learner.config, key)


def _sample(task: Task, config: LearnerConfig, key):
    k_train, k_eval = jax.random.split(key)
    n, k = config.n_train_tasks, config.n_candidates
    train = task.sample_train(k_train, n * k)
    return (train if k == 1 else train.reshape(n, k, task.task_dim),
            task.sample_eval(k_eval, config.n_eval_tasks))


def scratch(learner: Learner, key, taus, params: LearnerParams) -> SearchResult:
    """The reference: the learner's search from the home θ, without skill and without
    regularization, on every task of ``taus`` (N, E), task i drawing from
    ``split(key, N)[i]``. Returns a SearchResult with a leading axis N; its rollouts are
    the search's generations × Nλ and the one rollout of home that starts it."""
    return scratch_tasks(learner, jax.random.split(key, taus.shape[0]), taus, params)


def scratch_tasks(learner: Learner, keys, taus, params: LearnerParams) -> SearchResult:
    """``scratch`` with one key per task: keys (N,), taus (N, E)."""
    params = params._replace(alpha=jnp.zeros_like(params.alpha))
    home = learner.task.theta_home
    return jax.vmap(lambda k, t: search_task(learner.task, learner.search, k, t, home,
                                             params))(keys, taus)


def _known(skill: Skill, state: LearnerState, tau):
    """() bool, PS knows something at τ: the skill's count at τ is > 0 (a tiled skill
    counts τ's cell); for a skill without ``count``: PS learned a θ* before."""
    if skill.count is None:
        return state.n_consolidated > 0
    return skill.count(state.ps, tau) > 0


def _ps_check() -> Step:
    """Step 0 of every task's loop: θ_PS rolled out once; its task reward is the job's
    (and ``TaskContext.r_ps``)."""

    def prepare(key, job, ctx, state, prev):
        return None, ctx.theta_ps, ctx.tau, jnp.bool_(True)

    def finish(aux, reward, due, job, ctx):
        return job._replace(reward=finite_or_worst(reward)), jnp.int32(1)

    return rollout_step(prepare, finish)


PS_CHECK = _ps_check()


def _run_plan(plan, key, job: Job, ctx: TaskContext, states, held_out=None,
              held_out_only=False):
    """The PS check and the stages in order: (job, rollouts per stage (S + 1,) int32, r_ps,
    the held-out rows' RolloutInfo (M,) or None).

    The stages' steps run in one loop with one rollout call (``jaxps.stages.loop``); a
    stage with ``run`` alone (no ``steps``) runs between loops. ``held_out`` (``HeldOut``)
    rides in the PS check's generation; with ``held_out_only`` (() bool) the loop makes that
    generation alone, with the held-out rows alone."""
    entries, owners, spent = [Entry(PS_CHECK, key, None, 0, False)], [0], {}
    r_ps = held = None

    def flush(job):  # the loop of the entries so far
        nonlocal r_ps, held
        if entries:
            first = r_ps is None
            ran = run_steps(entries, job, ctx if first else ctx._replace(r_ps=r_ps),
                            ps_check=first, held_out=held_out if first else None,
                            held_out_only=held_out_only if first else False)
            job, by_entry, r_ps = ran.job, ran.spent, ran.r_ps
            held = ran.held_out if first else held
            for owner in set(owners):
                spent[owner] = by_entry[np.asarray(owners) == owner].sum()
            entries.clear(), owners.clear()
        return job

    for position, (stage, state) in enumerate(zip(plan, states, strict=True), start=1):
        k = stage_key(stage, key, position)
        if stage.steps is not None:
            steps = stage.steps(ctx.parts)
            entries.extend(Entry(step, k, state, position, i > 0)
                           for i, step in enumerate(steps))
            owners.extend([position] * len(steps))
            spent[position] = jnp.int32(0)
            continue
        job = flush(job)
        job, n = stage.run(k, job, ctx._replace(r_ps=r_ps, position=position), state)
        spent[position] = jnp.asarray(n, jnp.int32)
    job = flush(job)
    return job, jnp.stack([spent[p] for p in range(len(plan) + 1)]), r_ps, held


def _learn(plan, states, job: Job, ctx: TaskContext, into_ps) -> tuple:
    """Every stage's state after the task."""
    return tuple(state if stage.learn is None else stage.learn(state, job, ctx, into_ps)
                 for stage, state in zip(plan, states, strict=True))


class _Static(NamedTuple):
    """What a learner's functions close over (static: parts, plan, sizes)."""

    parts: Parts
    plan: tuple[Stage, ...]
    config: LearnerConfig
    remembers: bool  # a stage keeps solved tasks: θ* that PS does not learn go there


def _static(parts: Parts, plan: tuple[Stage, ...], config: LearnerConfig) -> _Static:
    return _Static(parts, plan, config, any(stage.remembers for stage in plan))


def _init(s: _Static, key, params: LearnerParams) -> LearnerState:
    _check_one_learner_params(params)
    k_skill, k_run = jax.random.split(key)
    states = tuple(None if st.init is None else
                   st.init(jax.random.fold_in(k_skill, STAGE_SALT + i), s.parts)
                   for i, st in enumerate(s.plan, start=1))
    return LearnerState(s.parts.skill.init(k_skill, params.skill), k_run, states, jnp.int32(0))


def _predict(s: _Static, state: LearnerState, tau):
    """θ_PS = θ_home + PS(τ) for one task τ (E,) (an array, list or tuple), from one
    learner's state (``_check_one_state``)."""
    _check_one_state(s.parts.skill, state)
    home = s.parts.task.theta_home
    return home + s.parts.skill.predict(state.ps, as_task(tau)).astype(home.dtype)


def _begin(s: _Static, state: LearnerState, tau, params: LearnerParams):
    """(TaskContext, the Job that starts at θ_PS) before the PS check (``PS_CHECK``
    rolls θ_PS out: until then its reward is −inf)."""
    task, skill = s.parts.task, s.parts.skill
    theta_ps = _predict(s, state, tau)
    reward = jax.eval_shape(task.rollout_reward, theta_ps[None], tau)[0]
    r_ps = jnp.full((), -jnp.inf, reward.dtype)
    known = _known(skill, state, tau)
    ctx = TaskContext(s.parts, tau, theta_ps, r_ps, known, skill.uncertainty(state.ps, tau),
                      params.reward_threshold, params.search,
                      lambda t: _predict(s, state, t), 0)
    job = Job(theta_ps, r_ps, jnp.int32(0), ~known, params.alpha, params.search.sigma0,
              jnp.int32(0), jnp.bool_(False), jnp.bool_(True), tau)
    return ctx, job


def _consolidate(s: _Static, state: LearnerState, job: Job, ctx: TaskContext,
                 params: LearnerParams):
    """The thesis's lines 11-12: (label, θ* − θ_home) into PS where θ* reaches r_th (and
    the plan lets PS learn it) and θ*, its reward and its label are finite (``_finite``);
    every stage learns. Returns (state, into_ps () bool)."""
    skill, home = s.parts.skill, s.parts.task.theta_home
    solved = (job.reward >= params.reward_threshold) & _finite(job)
    into_ps = solved & (job.ps_learns | (not s.remembers))
    ps = masked(into_ps, skill.update(state.ps, job.label, job.theta - home, params.skill),
                state.ps)
    return state._replace(ps=ps, stages=_learn(s.plan, state.stages, job, ctx, into_ps),
                          n_consolidated=state.n_consolidated + into_ps), into_ps


def _finite(job: Job):
    """() bool, θ*, its reward and its label are all finite: what a stage of a user's may
    leave otherwise never reaches PS."""
    return (jnp.isfinite(job.reward) & jnp.all(jnp.isfinite(job.theta))
            & jnp.all(jnp.isfinite(job.label)))


def _check_one_learner_params(params) -> None:
    """``params`` are one learner's LearnerParams (every field ()); else TypeError or
    ValueError saying how to run a batch (at trace time: shapes are static)."""
    if not isinstance(params, LearnerParams):
        raise TypeError(f"params must be LearnerParams (from make_params), got "
                        f"{type(params).__name__} {params!r:.60}")
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    for path, leaf in flat:
        if np.shape(leaf) != ():
            raise ValueError(
                f"params are a batch: {jax.tree_util.keystr(path, simple=True, separator='.')}"
                f" has shape {np.shape(leaf)}, where one learner's is (); run a batch with "
                "jax.vmap(learner.run)(keys, params), one key per learner")


_PS_SHAPES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # skill.init -> shapes


def _ps_shapes(skill: Skill) -> list[tuple]:
    """The shapes of one learner's skill state (``skill.init``'s), computed once per skill
    (kept while its ``init`` lives)."""
    try:
        return _PS_SHAPES[skill.init]
    except (KeyError, TypeError):  # not yet, or an init that takes no weak reference
        pass
    ps = jax.eval_shape(skill.init, jax.random.key(0), skill.default_params)
    shapes = [x.shape for x in jax.tree.leaves(ps)]
    with contextlib.suppress(TypeError):
        _PS_SHAPES[skill.init] = shapes
    return shapes


def _check_one_state(skill: Skill, state) -> None:
    """``state`` is one learner's LearnerState (its skill state of ``skill.init``'s shapes);
    a batch of states (vmapped) is a ValueError saying how to predict from one."""
    if not isinstance(state, LearnerState):
        raise TypeError(f"state must be a LearnerState (from learner.init or run), got "
                        f"{type(state).__name__}")
    want, leaves = _ps_shapes(skill), jax.tree.leaves(state.ps)
    got = [np.shape(x) for x in leaves]
    if got == want:
        return
    if len(got) == len(want) and all(len(g) == len(w) + 1 and g[1:] == w
                                     for g, w in zip(got, want, strict=True)):
        raise ValueError(f"state is a batch of {got[0][0]} learners' states (vmapped); "
                         "predict with one learner's, jax.tree.map(lambda x: x[i], state), "
                         "or jax.vmap(learner.predict, (0, None))(state, tau)")
    raise ValueError(f"state is not one of this learner's: its skill state has shapes {got}, "
                     f"this learner's {want}")


def _task(s: _Static, state: LearnerState, tau, params: LearnerParams, held_out=None,
          held_out_only=False):
    """One training task τ (E,): the PS check (``held_out`` rows in its generation), the
    plan, the consolidation. Returns (state, its TaskRecord with NaN held-out fields, the
    held-out RolloutInfo (M,) or None)."""
    key, k_task = jax.random.split(state.key)
    ctx, job = _begin(s, state, tau, params)
    job, by_stage, r_ps, held = _run_plan(s.plan, k_task, job, ctx, state.stages, held_out,
                                          held_out_only)
    ctx = ctx._replace(r_ps=r_ps)
    state, into_ps = _consolidate(s, state._replace(key=key), job, ctx, params)
    return state, _record(s, tau, job, by_stage, r_ps, into_ps, state.ps), held


def _record(s: _Static, tau, job: Job, by_stage, r_ps, into_ps, ps) -> TaskRecord:
    """The TaskRecord of a task; its held-out fields NaN (the evaluation fills them)."""
    nan = jnp.full((), jnp.nan, jnp.float32)
    return TaskRecord(
        tau=tau, label=job.label, rollouts=by_stage.sum(), rollouts_by_stage=by_stage,
        generations=job.generations, sigma0=job.sigma0, source=job.source, r_ps=r_ps,
        r_opt=job.reward, consolidated=into_ps, w_out_norm=s.parts.skill.complexity(ps),
        skill_form=_form(s.parts.skill, ps), eval_success_rate=nan, eval_error=nan,
        theta_opt=job.theta)


def _step(s: _Static, state: LearnerState, tau, eval_taus, params: LearnerParams):
    """``Learner.step``: one task, then the held-out evaluation (a call of its own)."""
    state, record, _ = _task(s, state, tau, params)
    success, error = evaluate(s.parts.task, functools.partial(_predict, s), state, eval_taus)
    return state, record._replace(eval_success_rate=success, eval_error=error)


def _form(skill: Skill, ps) -> jax.Array:
    """() int32, the skill's form (``Skill.form``), -1 for a skill of one form."""
    return jnp.int32(-1) if skill.form is None else jnp.asarray(skill.form(ps), jnp.int32)


def _run_tasks(s: _Static, state: LearnerState, xs, eval_taus, params: LearnerParams,
               choose=None):
    """The tasks ``xs`` (N, E) in groups of T = ``tasks_at_once`` (``_group``; T = 1: one
    task after the other, ``_task``), a ``lax.scan`` over the groups, each followed by the
    held-out evaluation of the PS after each of its tasks. ``choose(state, group (T, ...))
    -> (T, E)``: each group's tasks chosen from the PS before it (``jaxps.active``; ``xs``
    its candidates).

    Where the task's rollout is a large program (``Task.one_call_site``) the evaluation
    after a group rides in the next group's PS-check generation (``HeldOut``): group g
    rolls out the held-out thetas PS_{g−1}(τ_m) (T × M rows) with its own rollouts, and
    one more slot rolls out the last group's alone (``held_out_only``; its state and
    records are dropped), so that the chunk holds ONE call site of the rollout.
    """
    t, task = s.config.tasks_at_once, s.parts.task
    if xs.shape[0] % t:
        raise ValueError(f"run_tasks: {xs.shape[0]} tasks do not split into groups of "
                         f"tasks_at_once={t}")
    groups = xs.reshape(-1, t, *xs.shape[1:])
    riding = task.one_call_site
    predict = functools.partial(_predict, s)

    def held_out_of(state, ps):
        """(success rate, mean error) (T,) of the PS after each task of a group, each
        rolled out by a call of its own."""
        if t == 1:
            return jax.tree.map(lambda a: a[None], evaluate(task, predict, state, eval_taus))
        return jax.vmap(lambda p: evaluate(task, predict, state._replace(ps=p), eval_taus))(ps)

    def slot(carry, x):
        before, pending = carry
        group, last = x  # last: the slot that only rolls out the held-out rows (riding)
        taus = group if choose is None else choose(before, group)
        if t == 1:
            held_out = HeldOut(pending[0], eval_taus) if riding else None
            state, records, held = _task(s, before, taus[0], params, held_out, last)
            records, held, ps = jax.tree.map(lambda a: a[None], (records, held, state.ps))
        else:
            held_out = HeldOut(pending, eval_taus) if riding else None
            state, records, held, ps = _group(s, before, taus, params, held_out, last)
        if not riding:
            return (state, None), (records, *held_out_of(state, ps))
        state = jax.tree.map(lambda new, old: jnp.where(last, old, new), state, before)
        pending = jax.vmap(lambda p: jax.vmap(
            lambda tau: predict(state._replace(ps=p), tau))(eval_taus))(ps)
        return (state, pending), (records, jnp.mean(held.success, -1),
                                  jnp.mean(held.error, -1))

    if not riding:
        (state, _), (records, success, error) = jax.lax.scan(
            lambda carry, group: slot(carry, (group, False)), (state, None), groups)
        return state, _flat(records)._replace(eval_success_rate=success.reshape(-1),
                                              eval_error=error.reshape(-1))
    pending = jnp.full((t, eval_taus.shape[0], task.num_params), jnp.nan,
                       task.theta_home.dtype)  # (no task before the first slot)
    slots = jnp.concatenate([groups, groups[-1:]])  # (none where there is no task)
    (state, _), (records, success, error) = jax.lax.scan(
        slot, (state, pending), (slots, jnp.arange(slots.shape[0]) == groups.shape[0]))
    records = jax.tree.map(lambda a: a[:-1], records)
    return state, _flat(records)._replace(eval_success_rate=success[1:].reshape(-1),
                                          eval_error=error[1:].reshape(-1))


def _flat(records):
    """Records (groups, T, ...) as (groups · T, ...)."""
    return jax.tree.map(lambda a: a.reshape(-1, *a.shape[2:]), records)


def run_chosen_tasks(learner: Learner, state: LearnerState, candidates, eval_taus,
                     params: LearnerParams, choose) -> tuple[LearnerState, TaskRecord]:
    """``run_tasks`` on candidates (N, K, E): ``choose(state, group (T, K, E)) -> taus
    (T, E)`` picks each group's tasks from the PS before it (``jaxps.active``)."""
    parts = Parts(learner.task, learner.skill, learner.search, learner.config.n_train_tasks)
    return _run_tasks(_static(parts, learner.plan, learner.config), state, candidates,
                      eval_taus, params, choose)


def _group(s: _Static, state: LearnerState, taus, params: LearnerParams, held_out, last):
    """T = ``tasks_at_once`` tasks taus (T, E) at once (batched bootstrapping): each plan
    starts from the PS of the tasks before the group, all of them in one loop (one rollout
    call per generation for the T tasks, plan t's PS check with the held-out rows
    ``held_out[t]`` (M rows) where given); their θ* are consolidated in order. Returns
    (state, records (T, ...), held-out RolloutInfo (T, M) or None, the PS after each task
    (T, ...))."""
    key, k_group = jax.random.split(state.key)
    before = state

    def plan(k, tau, held_out):
        ctx, job = _begin(s, before, tau, params)
        return _run_plan(s.plan, k, job, ctx, before.stages, held_out, last)

    rows_axes = None if held_out is None else HeldOut(0, None)  # (τ_m shared by the T)
    jobs, by_stage, r_ps, held = jax.vmap(plan, in_axes=(0, 0, rows_axes))(
        jax.random.split(k_group, taus.shape[0]), taus, held_out)

    def consolidate(st, x):
        tau, job, r = x
        ctx = _begin(s, before, tau, params)[0]._replace(r_ps=r)  # what its plan saw
        st, into_ps = _consolidate(s, st, job, ctx, params)
        return st, (st.ps, into_ps)

    state, (ps, into_ps) = jax.lax.scan(consolidate, state._replace(key=key),
                                        (taus, jobs, r_ps))
    records = jax.vmap(functools.partial(_record, s))(taus, jobs, by_stage, r_ps, into_ps, ps)
    return state, records, held, ps


def _run(s: _Static, key, params: LearnerParams, task_key=None):
    """The learner on its own tasks (from ``task_key``, else from ``key``)."""
    k_tasks, k_learner = jax.random.split(key)
    taus, eval_taus = _sample(s.parts.task, s.config, k_tasks if task_key is None else task_key)
    return _run_tasks(s, _init(s, k_learner, params), taus, eval_taus, params)


def make_learner(task: Task, skill: Skill | None = None, search: Search | None = None, *,
                 plan: tuple[Stage, ...] | None = None,
                 config: LearnerConfig | None = None) -> Learner:
    """Build the bootstrapping learner from its parts.

    Args:
        task: a Task (``jaxps.tasks``).
        skill: a Skill for ``task``; default ``select_skill(task)``: affine, quadratic,
            local and ELM fits side by side, PS the one of least prequential error.
        search: a Search with F = ``task.num_params``; default CMA-ES (``es_search(F)``:
            Nλ = 4 + floor(3 ln F), 100 generations, the task's σ₀).
        plan: a tuple of stages (``jaxps.stages``); default ``THESIS``, the thesis's
            search from θ_PS.
        config: LearnerConfig (the run's sizes; with ``n_candidates`` K > 1, ``run`` and
            ``run_tasks`` take K candidates per task and train on the one of the highest
            score, ``jaxps.active``).

    Returns:
        Learner with ``init(key, params) -> LearnerState``, ``predict(state, tau) -> θ``,
        ``step(state, tau (E,), eval_taus (M, E), params) -> (state, TaskRecord)``,
        ``run_tasks(state, taus (N, E), eval_taus, params) -> (state, history)`` (a
        ``lax.scan`` over the tasks with what ``step`` does for each) and ``run(key,
        params) -> (state, history)`` (own tasks).
    """
    config = LearnerConfig() if config is None else config
    _check_types(task, skill, search, plan, config)
    skill = select_skill(task) if skill is None else skill
    search = es_search(task.num_params) if search is None else search
    plan = stages.THESIS if plan is None else tuple(plan)
    parts = Parts(task, skill, search, config.n_train_tasks)
    _check_parts(parts, plan, config)
    s = _static(parts, plan, config)
    fns = (functools.partial(f, s) for f in (_init, _predict, _step, _run_tasks, _run))
    learner = Learner(task, skill, search, plan, config, *fns)
    if config.n_candidates == 1:
        return learner
    from jaxps.active import choosing  # (jaxps.active builds on this module)

    return choosing(learner)


def part_spec(part: Skill | Search) -> dict:
    """``{"name": ..., **config}`` of a skill or search (JSON-able; rebuilds it)."""
    return {"name": part.name, **part.config}


def build_learner(task: Task, skill: dict, search: dict, plan, config: LearnerConfig) -> Learner:
    """A learner from part specs ``{"name": ..., **config}`` (the registries of skills,
    searches and stages); ``plan`` is a list of stage specs or a tuple of stages."""
    if not all(isinstance(stage, Stage) for stage in plan):
        plan = stages.build_plan(plan)
    return make_learner(task, skills.make(task=task, **skill),
                        searches.make(num_dims=task.num_params, **search),
                        plan=tuple(plan), config=config)


def _check_types(task, skill, search, plan, config) -> None:
    """Each part of the type ``make_learner`` expects, else TypeError naming it."""
    for name, value, kind, optional in (("task", task, Task, False),
                                        ("skill", skill, Skill, True),
                                        ("search", search, Search, True),
                                        ("config", config, LearnerConfig, False)):
        if not (isinstance(value, kind) or (optional and value is None)):
            raise TypeError(f"make_learner: {name} must be a {kind.__name__}, got "
                            f"{type(value).__name__}")
    if plan is not None and (isinstance(plan, Stage) or not all(
            isinstance(s, Stage) for s in plan)):
        raise TypeError(f"make_learner: plan must be a tuple of Stage (jaxps.stages), got "
                        f"{plan!r:.80}")


def _check_parts(parts: Parts, plan, config: LearnerConfig) -> None:
    validation.positive_int("n_train_tasks", config.n_train_tasks)
    validation.positive_int("n_eval_tasks", config.n_eval_tasks, maximum=100_000)
    validation.positive_int("n_candidates", config.n_candidates, maximum=10_000)
    t = validation.positive_int("tasks_at_once", config.tasks_at_once, maximum=100_000)
    if config.n_train_tasks % t:
        raise ValueError(f"tasks_at_once={t} must divide n_train_tasks="
                         f"{config.n_train_tasks}")
    from jaxps.active import SCORES

    if config.score not in SCORES:
        raise ValueError(f"score must be one of {sorted(SCORES)}, got {config.score!r}")
    names = [stage.name for stage in plan]
    if "ps" in names or len(set(names)) != len(names):
        raise ValueError(f"plan: stage names must be distinct and not 'ps' (the PS check), "
                         f"got {names}")
    if sum(stage.task_key for stage in plan) > 1:
        raise ValueError("plan: one stage at most draws the task key (the Search part)")
    task, skill, search = parts.task, parts.skill, parts.search
    if search.num_dims != task.num_params:
        raise ValueError(f"search is for F={search.num_dims} but the task has "
                         f"F={task.num_params} policy parameters")
    probe = jax.eval_shape(skill.predict, jax.eval_shape(skill.init, jax.random.key(0),
                                                         skill.default_params),
                           jax.ShapeDtypeStruct((task.task_dim,), jnp.float32))
    if probe.shape != (task.num_params,):
        raise ValueError(f"skill predicts offsets of shape {probe.shape} but the task has "
                         f"F={task.num_params}")
    for stage in plan:
        stages.check_stage(stage)
        if stage.check is not None:
            stage.check(parts)
    _check_stages(_static(parts, plan, config))


PROTOCOL = "(job: a Job like the one it was given, rollouts: an integer ())"


def _check_stages(s: _Static) -> None:
    """Trace the PS check and every stage's ``run`` (and ``learn``) once on abstract values
    (``jax.eval_shape``: nothing runs), with a Job and TaskContext of this learner's shapes,
    and check what each returns against the protocol: (a Job whose every field keeps its
    shape and kind of dtype, ``_kind``; rollouts () of an integer dtype); ``learn``
    returns a state like the stage's own. Errors name the stage and its position."""
    params = LearnerParams(*(jax.tree.map(lambda _: jax.ShapeDtypeStruct((), jnp.float32), p)
                             for p in (0.0, 0.0, s.parts.skill.default_params,
                                       search_params(s.parts.search, s.parts.task))))
    tau = jax.ShapeDtypeStruct((s.parts.task.task_dim,), s.parts.task.task_low.dtype)

    def trace(key, tau, params):
        state = _init(s, key, params)
        ctx, job = _begin(s, state, tau, params)
        for position, (stage, st) in enumerate(zip(s.plan, state.stages, strict=True),
                                                start=1):
            job = _traced_run(stage, position, key, job, ctx._replace(position=position), st)
        for position, (stage, st) in enumerate(zip(s.plan, state.stages, strict=True),
                                                start=1):
            if stage.learn is not None:
                _traced_learn(stage, position, st, job, ctx._replace(position=position))

    jax.eval_shape(trace, jax.random.key(0), tau, params)


def _calling(stage: Stage, position: int, what: str, fn, *args):
    """``fn(*args)`` (a stage's run or learn, traced), its failures as a TypeError or
    ValueError naming the stage."""
    where = f"plan: stage {stage.name!r} (position {position})"
    try:
        inspect.signature(fn).bind(*args)
    except TypeError as err:
        raise TypeError(f"{where}: {what} must take {len(args)} arguments "
                        f"{WHAT_ARGS[what]} ({err})") from None
    except ValueError:
        pass  # a callable without a signature: called as it is
    try:
        return fn(*args)
    except (TypeError, ValueError) as err:
        kind = TypeError if isinstance(err, TypeError) else ValueError
        raise kind(f"{where}: {what} fails when traced on a Job and TaskContext of this "
                   f"learner's shapes: {type(err).__name__}: {err}") from err
    except Exception as err:
        err.add_note(f"{where}: {what}, traced by make_learner")
        raise


WHAT_ARGS = {"run": "(key, job, ctx, state)", "learn": "(state, job, ctx, into_ps)"}


def _traced_run(stage: Stage, position: int, key, job: Job, ctx: TaskContext, state) -> Job:
    """The Job a stage's run returns (traced), checked against the protocol."""
    where = f"plan: stage {stage.name!r} (position {position}): run must return {PROTOCOL}"
    out = _calling(stage, position, "run",
                   stage.run, stage_key(stage, key, position), job, ctx, state)
    if isinstance(out, Job) or not (isinstance(out, tuple) and len(out) == 2):
        got = ("a Job alone" if isinstance(out, Job) else
               f"a tuple of {len(out)}" if isinstance(out, tuple) else type(out).__name__)
        raise TypeError(f"{where}; it returned {got}")
    new, rollouts = out
    if not isinstance(new, Job):
        raise TypeError(f"{where}; its job is a {type(new).__name__}")
    for field, a, b in zip(Job._fields, job, new, strict=True):
        if _kind(b) != _kind(a):
            raise ValueError(f"{where}; its job.{field} is {np.shape(b)} "
                             f"{jnp.result_type(b)}, where {np.shape(a)} {jnp.result_type(a)} "
                             "is given")
    if isinstance(rollouts, (bool, np.bool_)) or rollouts is None or np.shape(rollouts) != () \
            or not jnp.issubdtype(jnp.result_type(rollouts), jnp.integer):
        shown = (f"{np.shape(rollouts)} {jnp.result_type(rollouts)}"
                 if hasattr(rollouts, "dtype") else f"{rollouts!r:.40}")
        raise TypeError(f"{where}; its rollouts are {shown}, not an integer () (a count of "
                        "rollouts is a whole number)")
    return new


def _kind(x) -> tuple:
    """(shape, the kind of dtype: bool, integer, floating or complex) of an array: what a
    stage keeps of a value it passes on (under ``jax.enable_x64`` a float32 may come back
    as float64)."""
    dtype = np.dtype(jnp.result_type(x))
    return np.shape(x), {"u": "i"}.get(dtype.kind, dtype.kind)


def _traced_learn(stage: Stage, position: int, state, job: Job, ctx: TaskContext) -> None:
    """A stage's learn (traced) returns a state of its state's structure and shapes, each
    leaf of its kind of dtype (``_kind``)."""
    new = _calling(stage, position, "learn", stage.learn, state, job, ctx, jnp.bool_(True))

    def kinds(tree):
        return [_kind(x) for x in jax.tree.leaves(tree)]

    if jax.tree.structure(state) != jax.tree.structure(new) or kinds(state) != kinds(new):
        raise ValueError(f"plan: stage {stage.name!r} (position {position}): learn must return "
                         f"a state like its init's, {kinds(state)}; it returned {kinds(new)}")
