"""The bootstrapping learner (seed Fig. 3.3; DESIGN.md restates it), made of three parts.

For each training task τ_i (a ``lax.scan`` over tasks):

    θ_PS ← θ_home + skill.predict(τ_i)            the skill predicts the offset from home
    r_PS ← R(θ_PS; τ_i)                             1 rollout
    if r_PS < r_th or mode == "always":             seed line 10
        θ*, r_opt ← search on R_α(θ) = R(θ; τ_i) − α‖θ − θ_PS‖, mean₀ = θ_PS
    else: θ*, r_opt ← θ_PS, r_PS
    if r_opt ≥ r_th: skill ← skill.update(τ_i, θ* − θ_home)         seed lines 11-12
    evaluate the skill alone on the held-out tasks (vmapped)         seed lines 14-18

The options of ``LearnerConfig`` change where the search starts (home, the nearest solved
θ*, the manifold's best: ``jaxps.warm_start``, ``jaxps.manifold``), what it searches first
(``jaxps.subspace``), its σ₀ and covariance, and the label θ* is consolidated at.

The parts are a Task (``jaxps.tasks``), a Skill (``jaxps.skills``: ELM by default) and a
Search (``jaxps.search``: CMA-ES by default). A learner is a set of pure functions;
``run(key, params)`` is ``jax.jit(jax.vmap(run))``-able, so many seeds × conditions run in
one call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import search as searches
from jaxps import skills, validation
from jaxps.elm import as_task
from jaxps.fallback import check_fallback, give_up_test, retry_from_home, search_from_home
from jaxps.manifold import make_manifold_search, start_on_manifold
from jaxps.search import Search, SearchParams, SearchResult, es_search
from jaxps.search.base import run_search
from jaxps.skills import Skill, elm_skill, nearest_skill, tiled_skill
from jaxps.subspace import make_subspace_search, start_in_subspace
from jaxps.tasks.base import Task
from jaxps.warm_start import (
    SIGMA0_RULES,
    START_HOME,
    START_NEAREST,
    START_PS,
    SearchShape,
    StartStats,
    choose_start,
    init_shape,
    init_stats,
    initial_sigma,
    shape_transform,
    update_shape,
    update_stats,
)

MODES = ("when_ps_fails", "always")


class LearnerConfig(NamedTuple):
    """Static settings of a learner (they fix shapes or code paths).

    Attributes:
        n_train_tasks: training tasks per run (scan length of ``run``).
        n_eval_tasks: held-out tasks evaluated after every training task.
        mode: "when_ps_fails" (search only if PS(τ) fails; seed line 10) or "always".
        sigma0_rule: σ₀ of a task's search: "task" (the seed: always the search's σ₀,
            below), "residual" or "uncertainty" (from what PS knows; ``jaxps.warm_start``).
        sigma0_min: lower clip of an adaptive σ₀, as a fraction of the search's.
        start_from_home: when PS fails, also roll out home and start from the better.
        start_from_nearest: when PS fails, also roll out the θ* of the nearest task
            solved so far (a memory of consolidated pairs in ``LearnerState.memory``,
            tiled like the skill) and start from the best.
            With either, a start that reaches r_th is the task's solution (no search;
            mode "when_ps_fails").
        manifold_generations: hybrid search (``jaxps.manifold``): when PS fails, first
            up to this many CMA-ES generations over the task manifold τ′ scoring
            θ(τ′) = θ_home + PS(τ′) on the task, then the full-space search from the
            best θ(τ′) if that still misses r_th; 0 (default, the seed) switches it off.
            Stage one is skipped while PS knows nothing at τ (see below).
        manifold_sigma: σ₀ of that search, as a fraction of the task box.
        alpha_once_learned: apply α only once PS knows something at τ (before, θ_PS is
            home and there is nothing to stay close to); False (the seed): always.
        manifold_pop_size: the hybrid search's first-stage rollouts per generation; None
            (default): 4 + ⌊3 ln E⌋.
        search_shape: w in [0, 1): where PS knows something at τ, start each search
            (and a restart) with the covariance learned from the directions earlier such
            searches moved (``jaxps.warm_start``); None (default, the seed): the
            optimizer's own (I).
        hindsight: True: consolidate θ* at the task it achieved, τ′ = ``task.outcome(θ*)``
            (e.g. the planar arm's hand position), if R(θ*; τ′) ≥ R(θ*; τ), else at τ,
            instead of at the target τ it may miss by up to the tolerance: the skill learns
            where θ* lands. Finding τ′ and checking R there simulates θ* twice more: the
            record of a rollout already made (for a deterministic task), so no rollout is
            counted. A label may fall outside the task box or in a neighbouring cell of a
            tiled skill (then that cell learns it). None (default, the seed) or False: at τ.
        subspace_generations: two-stage search (``jaxps.subspace``): where a search starts
            from home (PS knows nothing at τ, or home scored better than θ_PS), first up
            to this many CMA-ES generations over the task's ``subspace`` of θ alone
            (reaching: the DMP's goal offsets; Nλ = 4 + ⌊3 ln S⌋, σ₀ the search's), then
            the full-space search from its best if that still misses r_th. Needs
            ``task.subspace``. A task that stage one solves is not polished (the search
            option ``polish_generations`` polishes the full-space search). None
            (default, the seed) or 0: off.
        fallback_window: W: a search that does not start from home (PS knows something
            at τ) gives up once its last W generations gained less than half the gap to
            r_th still left, and the learner searches from home instead, with the task's
            σ₀, on the task reward alone (no pull toward θ_PS), in two stages where
            ``subspace_generations`` is set: stage one its own generations, then the
            full space for the generations left under the cap; θ* is the best of both
            (``jaxps.fallback``; ``TaskRecord.restarts`` counts it). A search its own
            restart rule restarted does not give up. A θ* the fallback found goes into
            the memory of solved tasks (``start_from_nearest``), not into PS (its record
            says ``consolidated`` False; without a memory, into PS). None (default, the
            seed): off.
        fallback_after_subspace: True: a two-stage search from home may give up too (the
            same test, after stage one); its fallback is the full-space search from home,
            without stage one, and its θ* is consolidated as any (PS knew nothing at τ,
            or home beat θ_PS). Needs ``fallback_window`` and ``subspace_generations``.
            None (default) or False: off.
        fallback_own_cap: True: the fallback's full-space search gets a cap of its own
            (the search's ``max_generations``), so that a task may run up to twice the cap
            in all; None (default) or False: the generations left under the cap. Needs
            ``fallback_window``.
        retry_from_home: True: a task still unsolved after its search (and its fallback,
            if any) is searched once more, in the full space from home, on the task
            reward alone, with a cap of its own (the search's ``max_generations``; a task
            may then run up to 2 or 3 times the cap): a last chance that costs nothing
            where every search solves (``jaxps.fallback.retry_from_home``; the
            optimizer's own covariance, not ``search_shape``'s). Its θ* goes into PS
            and the memory where the task's search started from home (or PS was empty),
            into the memory alone after a search from PS's side (as a fallback's θ*).
            None (default, the seed) or False: off.
        retry_pop_size: Nλ of the retry's search (the search rebuilt from its spec with
            this population), meant to be larger than the search's for a last chance
            that is harder to miss (IPOP-CMA-ES doubles the population at each restart,
            Auger & Hansen 2005); None (default): the search's own. Needs
            ``retry_from_home`` and a registered search with a ``pop_size`` option.

    A fallback's or a retry's θ* from PS's side goes into PS where there is no memory
    (``start_from_nearest`` off): a solution is never thrown away.

    "PS knows nothing at τ": the skill's ``count(state, τ)`` is 0 (a tiled skill counts
    τ's own cell), or, for a skill without ``count``, no search has been consolidated.

    Restarts and polishing are options of the search (``restart_after``,
    ``restart_window``, ``restart_progress``, ``max_restarts``, ``polish_generations``); a
    restart starts from home with the search's σ₀.

    "The search's σ₀" (the task's σ₀ in the seed, and below where no search sets one) is
    ``params.search.sigma0`` of ``make_params``: an override there, else the search's
    ``sigma0`` option (reaching's ``--efficient``: 0.07, below the task's 0.1), else the
    task's. A search from home, the fallback and the retry start with it; an adaptive σ₀
    is clipped to [``sigma0_min``, 1] times it.
    """

    n_train_tasks: int = 30
    n_eval_tasks: int = 32
    mode: str = "when_ps_fails"
    sigma0_rule: str = "task"
    sigma0_min: float = 0.05
    start_from_home: bool = False
    start_from_nearest: bool = False
    manifold_generations: int = 0
    manifold_sigma: float = 0.1
    alpha_once_learned: bool = False
    manifold_pop_size: int | None = None
    search_shape: float | None = None
    hindsight: bool | None = None
    subspace_generations: int | None = None
    fallback_window: int | None = None
    fallback_after_subspace: bool | None = None
    fallback_own_cap: bool | None = None
    retry_from_home: bool | None = None
    retry_pop_size: int | None = None


def config_data(config: LearnerConfig) -> dict:
    """The options as JSON-able data, without those whose default is None while they are
    unset (None, or False for a switch): adding such an option changes neither the run
    identity of a run that leaves it unset, nor what its skill file asks of the jaxps that
    reads it. A NumPy scalar (e.g. ``np.int64(50)``) becomes its Python number."""
    unset = {k for k, v in LearnerConfig._field_defaults.items() if v is None}
    data = {k: v.item() if isinstance(v, np.generic) else v
            for k, v in config._asdict().items()}
    return {k: v for k, v in data.items() if not (k in unset and (v is None or v is False))}


class LearnerParams(NamedTuple):
    """Hyperparameters as arrays, so that a batch of them can be vmapped.

    Attributes:
        alpha: () weight α of the regularization of reward, Eq. (3.3b).
        reward_threshold: () r_th.
        skill: the skill's params (e.g. ``ELMParams(ridge, forgetting)``).
        search: the search's ``SearchParams`` (σ₀).
    """

    alpha: jax.Array
    reward_threshold: jax.Array
    skill: Any
    search: SearchParams


class LearnerState(NamedTuple):
    """Carry of the task loop."""

    ps: Any  # the skill's state (ELMState, NearestState, ...)
    key: jax.Array  # PRNG key for the searches still to come
    stats: StartStats  # what earlier searches corrected (for an adaptive σ₀)
    memory: Any = None  # nearest-neighbour state of solved (τ, θ* − home), tiled like ps
    # (``start_from_nearest``; None when off)
    shape: SearchShape | None = None  # directions searches moved (``search_shape``)


class TaskRecord(NamedTuple):
    """What happened on one training task; ``run`` stacks these to (n_tasks, ...)."""

    tau: jax.Array  # (E,) the training task
    rollouts: jax.Array  # () int32, all: search + 1 for the PS check (+1 for home, +1 for
    # the nearest θ*, +1 for home before a fallback, +1 before a retry) + manifold + subspace
    generations: jax.Array  # () int32
    sigma0: jax.Array  # () initial step size of the search
    from_home: jax.Array  # () bool, the search started at home (``start_from_home``)
    from_nearest: jax.Array  # () bool, ... at the nearest solved θ* (``start_from_nearest``)
    restarts: jax.Array  # () int32, restarts of the search (+1 for a fallback from home,
    # +1 for the retry from home)
    manifold_rollouts: jax.Array  # () int32, rollouts of the hybrid search's first stage
    subspace_rollouts: jax.Array  # () int32, rollouts of the two-stage search's stage one
    # (its own and the fallback's)
    r_ps: jax.Array  # () task reward of θ_PS
    r_opt: jax.Array  # () task reward of θ*
    consolidated: jax.Array  # () bool, θ* went into the skill
    w_out_norm: jax.Array  # () skill complexity after the task (‖W_out‖ for the ELM)
    eval_success_rate: jax.Array  # () fraction of held-out tasks the skill alone solves
    eval_error: jax.Array  # () mean task error of the skill alone on held-out tasks
    theta_opt: jax.Array  # (F,) θ*
    fallback_rollouts: jax.Array  # () int32, of ``rollouts``: the fallback from home's (its
    # home rollout, stage one, its generations; 0 where none ran, ``jaxps.fallback``)
    retry_rollouts: jax.Array  # () int32, of ``rollouts``: the retry from home's (0: none)


class Learner(NamedTuple):
    """A learner: its parts and its pure functions (see ``make_learner``)."""

    task: Task
    skill: Skill
    search: Search
    config: LearnerConfig
    init: Callable[[jax.Array, LearnerParams], LearnerState]
    predict: Callable[[LearnerState, jax.Array], jax.Array]
    step: Callable[..., tuple[LearnerState, TaskRecord]]
    run_tasks: Callable[..., tuple[LearnerState, TaskRecord]]
    run: Callable[..., tuple[LearnerState, TaskRecord]]

    @property
    def pop_size(self) -> int:
        return self.search.pop_size


def make_params(learner: Learner, alpha=0.0, reward_threshold=None, **overrides) -> LearnerParams:
    """LearnerParams with the parts' defaults; validated on the host.

    Args:
        learner: from ``make_learner``.
        alpha: α of Eq. (3.3b), >= 0.
        reward_threshold: r_th (default the task's).
        **overrides: fields of the skill's or the search's params by name, e.g.
            ``ridge=1e-5`` (ELM), ``forgetting=0.99`` (ELM), ``sigma0=0.1`` (search;
            default the search's ``sigma0`` option, else the task's σ₀).

    Every value may be a scalar or an array of one common shape (a batch of learners).
    """
    skill_p, search_p = learner.skill.default_params, learner.search.default_params
    if not np.isfinite(float(search_p.sigma0)):  # the search left σ₀ to the task
        search_p = search_p._replace(sigma0=learner.task.sigma0)
    fields = {"alpha": alpha, "reward_threshold": (learner.task.reward_threshold
                                                   if reward_threshold is None
                                                   else reward_threshold)}
    known = set(skill_p._fields) | set(search_p._fields)
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown params {sorted(unknown)}; this learner takes alpha, "
                         f"reward_threshold, {', '.join(sorted(known))}")
    values = {**fields, **skill_p._asdict(), **search_p._asdict(), **overrides}
    arrays = {k: validation.real_array(k, v) for k, v in values.items()}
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


def regularized_objective(task: Task, tau, anchor, alpha):
    """Objective of a search: thetas (N, F) -> (R_α (N,), R (N,)).

    R_α(θ) = R(θ; τ) − α‖θ − anchor‖, seed Eq. (3.3); the anchor is θ_PS (or home).
    """

    def objective_fn(thetas):
        reward, _ = task.rollout_reward(thetas, tau)
        return reward - alpha * jnp.linalg.norm(thetas - anchor, axis=-1), reward

    return objective_fn


def reward_objective(task: Task, tau):
    """Objective of a search on the task reward alone: thetas (N, F) -> (R (N,), R (N,))
    (Eq. (3.3) with α = 0; the fallback from home's, ``jaxps.fallback``)."""

    def objective_fn(thetas):
        reward, _ = task.rollout_reward(thetas, tau)
        return reward, reward

    return objective_fn


def search_task(task: Task, search: Search, key, tau, mean, params: LearnerParams,
                start_reward=None, start_done=False) -> SearchResult:
    """Search on R_α(θ) = R(θ; τ) − α‖θ − mean‖ from ``mean``.

    ``start_reward`` is R(mean; τ) if the caller already paid that rollout.
    """
    objective_fn = regularized_objective(task, tau, mean, params.alpha)
    if start_reward is None:
        start_reward = task.rollout_reward(mean[None], tau)[0][0]
    return search.run(key, objective_fn, mean, params.search, params.reward_threshold,
                      (start_reward, start_reward), start_done)


def evaluate(task: Task, predict, state, eval_taus):
    """The skill alone on held-out tasks (M, E): (success rate (), mean task error ())."""
    thetas = jax.vmap(lambda t: predict(state, t))(eval_taus)
    _, info = jax.vmap(lambda th, t: task.rollout_reward(th[None], t))(thetas, eval_taus)
    return jnp.mean(info.success[:, 0]), jnp.mean(info.error[:, 0])


def _sample(task: Task, config: LearnerConfig, key):
    k_train, k_eval = jax.random.split(key)
    return (task.sample_train(k_train, config.n_train_tasks),
            task.sample_eval(k_eval, config.n_eval_tasks))


def sample_tasks(learner: Learner, key):
    """The task sequence of one seed: (train (N, E), eval (M, E))."""
    return _sample(learner.task, learner.config, key)


def scratch(learner: Learner, key, taus, params: LearnerParams) -> SearchResult:
    """The search from the home θ, without skill and without regularization, per task.

    The reference that savings are measured against. Args: taus (N, E). Returns a
    SearchResult with a leading axis N (its rollouts include no PS check).
    """
    params = params._replace(alpha=jnp.zeros_like(params.alpha))
    keys = jax.random.split(key, taus.shape[0])
    home = learner.task.theta_home
    return jax.vmap(lambda k, t: search_task(learner.task, learner.search, k, t, home,
                                             params))(keys, taus)


class _Parts(NamedTuple):
    """What a learner's step works with: its parts and what ``make_learner`` builds from
    them."""

    task: Task
    config: LearnerConfig
    skill: Skill
    search: Search
    memory: Skill | None  # the memory of solved tasks (``start_from_nearest``; None: off)
    manifold: Search | None  # the hybrid search's first stage (None: off)
    subspace: Search | None  # the two-stage search's first stage (None: off)
    retry: Search | None  # the last search from home (``retry_from_home``; None: off)
    predict: Callable  # (state, τ (E,)) -> θ_PS (F,)


def _record(tau, result: SearchResult, checks, stages, sigma, source, r_ps, consolidate,
            complexity, success, error) -> TaskRecord:
    n_manifold, n_subspace, _, n_fallback, n_retry = stages
    return TaskRecord(tau=tau, rollouts=result.n_rollouts + checks + n_manifold + n_subspace,
                      generations=result.n_generations, sigma0=sigma,
                      from_home=source == START_HOME, from_nearest=source == START_NEAREST,
                      restarts=result.n_restarts, manifold_rollouts=n_manifold,
                      subspace_rollouts=n_subspace, r_ps=r_ps,
                      r_opt=result.reward, consolidated=consolidate, w_out_norm=complexity,
                      eval_success_rate=success, eval_error=error, theta_opt=result.theta,
                      fallback_rollouts=n_fallback, retry_rollouts=n_retry)


def _check_parts(task: Task, skill: Skill, search: Search, config: LearnerConfig) -> None:
    if config.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {config.mode!r}")
    if config.sigma0_rule not in SIGMA0_RULES:
        raise ValueError(f"sigma0_rule must be one of {SIGMA0_RULES}, got {config.sigma0_rule!r}")
    if not 0.0 < validation.positive_float("sigma0_min", config.sigma0_min) <= 1.0:
        raise ValueError(f"sigma0_min must be in (0, 1], got {config.sigma0_min!r}")
    validation.positive_int("n_train_tasks", config.n_train_tasks)
    validation.positive_int("n_eval_tasks", config.n_eval_tasks, maximum=100_000)
    # the hybrid search's options, also where it is off (they are part of a run's identity)
    validation.positive_int("manifold_generations", config.manifold_generations, minimum=0)
    validation.positive_float("manifold_sigma", config.manifold_sigma)
    if config.manifold_pop_size is not None:
        validation.positive_int("manifold_pop_size", config.manifold_pop_size, minimum=2,
                                maximum=100_000)
    if config.search_shape is not None and not validation.positive_float(
            "search_shape", config.search_shape, allow_zero=True) < 1.0:
        raise ValueError(f"search_shape must be in [0, 1), got {config.search_shape!r}")
    if validation.switch("hindsight", config.hindsight):
        _check_outcome(task)
    if config.subspace_generations is not None:
        validation.positive_int("subspace_generations", config.subspace_generations, minimum=0)
    check_fallback(config.fallback_window, search, config.subspace_generations,
                   config.fallback_after_subspace, config.fallback_own_cap)
    validation.switch("retry_from_home", config.retry_from_home)
    if config.retry_pop_size is not None:
        validation.positive_int("retry_pop_size", config.retry_pop_size, minimum=2,
                                maximum=100_000)
        if not config.retry_from_home:
            raise ValueError("retry_pop_size needs retry_from_home")
        if "pop_size" not in search.config:
            raise ValueError(f"retry_pop_size needs a search with a pop_size option; "
                             f"{search.name!r} has none")
    if search.num_dims != task.num_params:
        raise ValueError(f"search is for F={search.num_dims} but the task has "
                         f"F={task.num_params} policy parameters")
    probe = jax.eval_shape(skill.predict, jax.eval_shape(skill.init, jax.random.key(0),
                                                         skill.default_params),
                           jax.ShapeDtypeStruct((task.task_dim,), jnp.float32))
    if probe.shape != (task.num_params,):
        raise ValueError(f"skill predicts offsets of shape {probe.shape} but the task has "
                         f"F={task.num_params}")


def _check_outcome(task: Task) -> None:
    """``hindsight`` needs ``task.outcome``: (θ (F,)) -> τ′ (E,)."""
    if task.outcome is None:
        raise ValueError(f"hindsight needs the task's outcome (the task a rollout achieves); "
                         f"task {task.name!r} has none")
    if not callable(task.outcome):
        raise ValueError(f"task {task.name!r}: outcome must be a function θ (F,) -> τ′ (E,), "
                         f"got {task.outcome!r}")
    probe = jax.eval_shape(lambda th: jnp.asarray(task.outcome(th)),
                           jax.ShapeDtypeStruct((task.num_params,), jnp.float32))
    if probe.shape != (task.task_dim,):
        raise ValueError(f"task {task.name!r}: outcome must map θ ({task.num_params},) to a "
                         f"task ({task.task_dim},), got shape {probe.shape}")


def _alpha(config: LearnerConfig, empty, alpha):
    """α of this task's search: 0 while PS knows nothing at τ (``alpha_once_learned``)."""
    if not config.alpha_once_learned:
        return alpha
    return jnp.where(empty, jnp.zeros_like(alpha), alpha)


def _knows_nothing(skill: Skill, state, tau):
    """() bool, PS knows nothing at τ (it predicts home): the skill's count at τ is 0 (a
    tiled skill counts τ's cell); for a skill without ``count``: no search consolidated."""
    if skill.count is None:
        return state.stats.count == 0
    return skill.count(state.ps, tau) == 0


def _first_rollouts(task: Task, config: LearnerConfig, alternatives, tau, theta_ps, threshold):
    """θ_PS and the alternative starts rolled out: (r_PS, start, its reward, its source,
    skip the search, rollouts paid). The alternatives count where a search is due (PS
    failed, or mode "always") and they were available; in mode "when_ps_fails" an
    alternative that reaches r_th is the task's solution (no search)."""
    r_ps, start, r_start, source = choose_start(task.rollout_reward, tau, theta_ps, threshold,
                                                alternatives)
    paid = sum(jnp.int32(alt[2]) for alt in alternatives)
    if config.mode != "when_ps_fails":  # "always": every task is searched
        return r_ps, start, r_start, source, jnp.bool_(False), 1 + paid
    skip = r_ps >= threshold
    solved = (source != START_PS) & (r_start >= threshold)
    return r_ps, start, r_start, source, skip | solved, 1 + jnp.where(skip, 0, paid)


def _masked(keep_new, new, old):
    """``new`` where ``keep_new`` (() bool), else ``old``, leaf by leaf."""
    return jax.tree.map(lambda a, b: jnp.where(keep_new, a, b), new, old)


def _hindsight_label(task: Task, tau, theta, reward):
    """The label of θ (F,) searched for τ (E,): τ′ = ``task.outcome(θ)`` if
    R(θ; τ′) ≥ ``reward`` (= R(θ; τ), ()), else τ: the task θ serves best, as far as the
    reward confirms it."""
    achieved = jnp.asarray(task.outcome(theta)).astype(tau.dtype)
    better = task.rollout_reward(theta[None], achieved)[0][0] >= reward
    return jnp.where(better, achieved, tau)


def _consolidate(parts: _Parts, state, consolidate, tau, result: SearchResult, theta_ps, u_tau,
                 params: LearnerParams, memory_only):
    """Seed line 12: (τ, θ* − θ_home) into the skill (and the memory of solved tasks)
    where ``consolidate`` (with ``hindsight``: at the task θ* achieved); the σ₀
    statistics learn from a consolidated search. A θ* found by the fallback from home
    after a search from PS's side (``memory_only``: () bool) goes into the memory alone:
    it lies in another basin than what PS knows at τ, and blending the two in one
    readout costs held-out success (``jaxps.fallback``)."""
    task, config, skill, memory = parts.task, parts.config, parts.skill, parts.memory
    label = _hindsight_label(task, tau, result.theta, result.reward) if config.hindsight else tau
    offset = result.theta - task.theta_home
    learn = consolidate & ~memory_only
    ps = _masked(learn, skill.update(state.ps, label, offset, params.skill), state.ps)
    stats = update_stats(state.stats, learn & (result.n_generations > 0),
                         result.theta, theta_ps, u_tau)
    solved = state.memory if memory is None else _masked(
        consolidate, memory.update(state.memory, label, offset, memory.default_params),
        state.memory)
    return state._replace(ps=ps, stats=stats, memory=solved)


def _solved_memory(task: Task, config: LearnerConfig, skill: Skill) -> Skill | None:
    """The memory of solved tasks behind ``start_from_nearest`` (None: off): a nearest-
    neighbour skill, tiled like ``skill`` if that is tiled, so that the nearest solved
    task is looked up in τ's own cell (the θ* of a task in another cell — through another
    opening of the grid — scores better than a colliding θ_PS and starts a search that
    cannot reach τ)."""
    if not config.start_from_nearest:
        return None
    if skill.name == "tiled":
        return tiled_skill(task, skill.config["cells"], base="nearest",
                           capacity=config.n_train_tasks)
    return nearest_skill(task, config.n_train_tasks)


def _alternative_starts(config: LearnerConfig, home, memory: Skill | None, state, tau):
    """The starts ``choose_start`` weighs against θ_PS: ((θ, source, available), ...)."""
    alternatives = []
    if config.start_from_home:
        alternatives.append((home, START_HOME, jnp.bool_(True)))
    if memory is not None:
        theta = home + memory.predict(state.memory, tau).astype(home.dtype)
        alternatives.append((theta, START_NEAREST, memory.count(state.memory, tau) > 0))
    return tuple(alternatives)


def _sigma0(config: LearnerConfig, stats: StartStats, u_tau, sigma_task, source):
    """σ₀ of a task's search: the rule's (``jaxps.warm_start``), the search's own
    (``sigma_task``: ``params.search.sigma0``) from home."""
    sigma = initial_sigma(config.sigma0_rule, stats, u_tau, sigma_task, config.sigma0_min)
    return jnp.where(source == START_HOME, sigma_task, sigma)


def _run_shaped(search: Search, weight, shape, known, key, objective_fn, start,
                params: SearchParams, threshold, start_value, skip, restart,
                stop=None) -> SearchResult:
    """``search.run`` from ``start`` (ending early where ``stop(carry)``, ``run_search``);
    with a ``search_shape`` ``weight`` (None: off) over u, θ = start + A u, A from
    ``shape_transform`` (where PS knows something at τ: ``known``; CMA-ES from θ = start
    with covariance σ₀²·A²; a restart goes to A⁻¹(θ_restart − start)); the result's θ is
    mapped back."""
    if weight is None:
        return run_search(search, key, objective_fn, start, params, threshold, start_value,
                          skip, restart, stop)
    a, a_inv = shape_transform(shape, weight, known)
    result = run_search(search, key, lambda u: objective_fn(start + u @ a),
                        jnp.zeros_like(start), params, threshold, start_value, skip,
                        ((restart[0] - start) @ a_inv, restart[1]), stop)
    return result._replace(theta=start + result.theta @ a)


def _learn_shape(config: LearnerConfig, shape, consolidate_known, result: SearchResult,
                 start):
    """The search shape after a task: a consolidated search, where PS knew something at
    τ, that moved (None while ``search_shape`` is off)."""
    if config.search_shape is None:
        return shape
    return update_shape(shape, consolidate_known & (result.n_generations > 0), result.theta,
                        start)


def _solved_first(search: Search) -> bool:
    """Whether ``search`` ranks by (solves, objective): a first stage ranks like it."""
    return bool(search.config.get("solved_first", False))


def _manifold_search(task: Task, config: LearnerConfig, search: Search) -> Search | None:
    """The hybrid search's first stage (None: off); it ranks like the main search."""
    if not config.manifold_generations:
        return None
    return make_manifold_search(task, config.manifold_generations, config.manifold_sigma,
                                _solved_first(search), config.manifold_pop_size)


def _subspace_search(task: Task, config: LearnerConfig, search: Search) -> Search | None:
    """The two-stage search's first stage (None: off); it ranks like the main search."""
    if not config.subspace_generations:
        return None
    return make_subspace_search(task, config.subspace_generations, _solved_first(search))


def _retry_search(config: LearnerConfig, search: Search) -> Search | None:
    """The search of ``retry_from_home`` (None: off): ``search`` itself, or rebuilt with
    Nλ = ``retry_pop_size``."""
    if not config.retry_from_home:
        return None
    if config.retry_pop_size is None:
        return search
    try:
        return searches.make(search.name, search.num_dims,
                             **{**search.config, "pop_size": config.retry_pop_size})
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"retry_pop_size={config.retry_pop_size}: the search "
                         f"{search.name!r} cannot be rebuilt with that population: {err}"
                         ) from err


def _search_from_ps(parts: _Parts, key, state: LearnerState, tau, params: LearnerParams):
    """θ_PS, its reward, and the search started from it (or from home, the nearest solved
    θ*, the manifold's best; after the subspace stage where it starts from home)."""
    task, config, skill = parts.task, parts.config, parts.skill
    # each first stage draws its own key; with both off, the search keeps ``key``
    k_manifold, key = (None, key) if parts.manifold is None else jax.random.split(key)
    k_subspace, key = (None, key) if parts.subspace is None else jax.random.split(key)
    # the fallback's key leaves the search's own: nothing changes until a search gives up
    # (fold_in(key, 1) would be split(key)[1], the search's first key)
    k_fallback = None if config.fallback_window is None else jax.random.fold_in(key, 7)
    k_retry = jax.random.fold_in(key, 8) if config.retry_from_home else None
    theta_ps = parts.predict(state, tau)
    empty = _knows_nothing(skill, state, tau)
    alpha = _alpha(config, empty, params.alpha)
    threshold = params.reward_threshold
    r_ps, start, r_start, source, skip, checks = _first_rollouts(
        task, config, _alternative_starts(config, task.theta_home, parts.memory, state, tau),
        tau, theta_ps, threshold)
    start, r_start, source, skip, n_manifold = start_on_manifold(
        task, parts.manifold, lambda t: parts.predict(state, t), k_manifold, tau, theta_ps,
        r_ps, (start, r_start, source), skip, alpha, threshold, empty)
    u_tau = skill.uncertainty(state.ps, tau)
    sigma = _sigma0(config, state.stats, u_tau, params.search.sigma0, source)
    objective_fn = regularized_objective(task, tau, theta_ps, alpha)  # Eq. (3.3)
    obj_start = r_start - alpha * jnp.linalg.norm(start - theta_ps)
    (start, obj_start, r_start), skip, n_subspace = start_in_subspace(
        task, parts.subspace, k_subspace, objective_fn, (start, obj_start, r_start), sigma,
        threshold, skip, (source == START_HOME) | empty)  # θ_PS is home where PS is empty
    # which searches may give up (``jaxps.fallback``): one from PS's side; with
    # fallback_after_subspace, a two-stage search from home too
    near = (source != START_HOME) & ~empty
    home_two_stage = (~near if parts.subspace is not None and config.fallback_after_subspace
                      else jnp.bool_(False))
    may_give_up = near | home_two_stage
    stop = (None if config.fallback_window is None else
            give_up_test(config.fallback_window, threshold, may_give_up))
    result = _run_shaped(parts.search, config.search_shape, state.shape, ~empty, key,
                         objective_fn, start, params.search._replace(sigma0=sigma), threshold,
                         (obj_start, r_start), skip, (task.theta_home, params.search), stop)
    memory_only = jnp.bool_(False)
    home_objective = reward_objective(task, tau)  # the searches from home after a failure

    def spent():  # the task's rollouts so far, but the manifold stage's
        return result.n_rollouts + checks + n_subspace

    n_fallback = n_retry = jnp.int32(0)  # the rollouts of each: spent after − before
    if stop is not None:
        before = spent()
        due = may_give_up & ~skip & ~result.solved & (
            result.n_generations < parts.search.max_generations)
        result, n_stage, n_home = search_from_home(
            task, parts.search, parts.subspace, k_fallback, home_objective,
            result, params.search, threshold, due, two_stage=near,
            own_cap=bool(config.fallback_own_cap))
        n_subspace, checks = n_subspace + n_stage, checks + n_home
        # a fallback after stage one searched the full space from home (``start`` for
        # the shape); one from PS's side found θ* in another basin than PS's
        start = jnp.where(due & ~near, task.theta_home, start)
        memory_only = due & near
        n_fallback = spent() - before
    if k_retry is not None:  # the last chance, where the task is still unsolved
        before = spent()
        retry = ~skip & ~result.solved
        result, n_home = retry_from_home(task, parts.retry, k_retry, home_objective,
                                         result, params.search, threshold, retry)
        checks = checks + n_home
        start = jnp.where(retry & ~near, task.theta_home, start)
        memory_only = memory_only | (retry & near)
        n_retry = spent() - before
    # without a memory of solved tasks PS learns it: a solution is never thrown away
    memory_only = memory_only & (parts.memory is not None)
    return (theta_ps, r_ps, u_tau, sigma, source, (start, empty), result, checks,
            (n_manifold, n_subspace, memory_only, n_fallback, n_retry))


def make_learner(task: Task, config: LearnerConfig | None = None, skill: Skill | None = None,
                 search: Search | None = None) -> Learner:
    """Build the bootstrapping learner from its parts.

    Args:
        task, config: a Task (``jaxps.tasks``) and the static LearnerConfig.
        skill: a Skill for ``task``; default ``elm_skill(task)`` (N_H = 30).
        search: a Search with F = ``task.num_params``; default CMA-ES (``es_search(F)``:
            Nλ = 4 + floor(3 ln F), 100 generations, the task's σ₀).

    Returns:
        Learner with ``init(key, params) -> LearnerState``, ``predict(state, tau) -> θ``,
        ``step(state, tau (E,), eval_taus (M, E), params) -> (state, TaskRecord)``,
        ``run_tasks(state, taus (N, E), eval_taus, params) -> (state, history)`` (a
        ``lax.scan`` of ``step``) and ``run(key, params) -> (state, history)`` (own tasks).
    """
    config = LearnerConfig() if config is None else config
    skill = elm_skill(task) if skill is None else skill
    search = es_search(task.num_params) if search is None else search
    _check_parts(task, skill, search, config)
    home = task.theta_home
    memory = _solved_memory(task, config, skill)

    def init(key, params: LearnerParams) -> LearnerState:
        k_skill, k_run = jax.random.split(key)
        solved = (None if memory is None else
                  memory.init(jax.random.fold_in(k_skill, 1), memory.default_params))
        return LearnerState(skill.init(k_skill, params.skill), k_run, init_stats(), solved,
                            None if config.search_shape is None else init_shape(task.num_params))

    def predict(state: LearnerState, tau):
        """θ_PS = θ_home + PS(τ) for one task τ (E,) (an array, list or tuple)."""
        return home + skill.predict(state.ps, as_task(tau)).astype(home.dtype)

    parts = _Parts(task, config, skill, search, memory, _manifold_search(task, config, search),
                   _subspace_search(task, config, search), _retry_search(config, search),
                   predict)

    def step(state: LearnerState, tau, eval_taus, params: LearnerParams):
        key, k_search = jax.random.split(state.key)
        theta_ps, r_ps, u_tau, sigma, source, (start, empty), result, checks, stages = (
            _search_from_ps(parts, k_search, state, tau, params))
        solved = result.reward >= params.reward_threshold  # seed line 11
        memory_only = stages[2]  # a fallback from PS's side: θ* into the memory alone
        state = _consolidate(parts, state._replace(key=key), solved, tau, result,
                             theta_ps, u_tau, params, memory_only)
        consolidate = solved & ~memory_only  # what PS learned
        state = state._replace(shape=_learn_shape(config, state.shape, consolidate & ~empty,
                                                  result, start))
        success, error = evaluate(task, predict, state, eval_taus)
        return state, _record(tau, result, checks, stages, sigma, source, r_ps,
                              consolidate, skill.complexity(state.ps), success, error)

    def run_tasks(state: LearnerState, taus, eval_taus, params: LearnerParams):
        return jax.lax.scan(lambda carry, tau: step(carry, tau, eval_taus, params), state, taus)

    def run(key, params: LearnerParams, task_key=None):  # tasks from task_key, else from key
        k_tasks, k_learner = jax.random.split(key)
        taus, eval_taus = _sample(task, config, k_tasks if task_key is None else task_key)
        return run_tasks(init(k_learner, params), taus, eval_taus, params)

    return Learner(task, skill, search, config, init, predict, step, run_tasks, run)


def part_spec(part: Skill | Search) -> dict:
    """``{"name": ..., **config}`` of a skill or search (JSON-able; rebuilds it)."""
    return {"name": part.name, **part.config}


def build_learner(task: Task, config: LearnerConfig, skill: dict, search: dict) -> Learner:
    """A learner from part specs ``{"name": ..., **config}`` (registries of skills and
    searches); a search without σ₀ takes the task's."""
    return make_learner(task, config, skills.make(task=task, **skill),
                        searches.make(num_dims=task.num_params, **search))
