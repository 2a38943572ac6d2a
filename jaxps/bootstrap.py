"""The bootstrapping learner (seed Fig. 3.3; DESIGN.md restates it).

For each training task τ_i (a ``lax.scan`` over tasks):

    θ_PS ← θ_home + ELM(τ_i)                       PS predicts the offset from home
    r_PS ← R(θ_PS; τ_i)                             1 rollout
    if r_PS < r_th or mode == "always":             seed line 10
        θ*, r_opt ← CMA-ES on R_α(θ) = R(θ; τ_i) − α‖θ − θ_PS‖, mean₀ = θ_PS
    else: θ*, r_opt ← θ_PS, r_PS
    if r_opt ≥ r_th: ELM ← OS-ELM update with (τ_i, θ* − θ_home)   seed lines 11-12
    evaluate PS alone on the held-out tasks (vmapped)               seed lines 14-18

A learner is a set of pure functions; ``run(key, params)`` is ``jax.jit(jax.vmap(run))``
-able, so many seeds × conditions run in one call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.elm import ELMState, make_elm, readout_norm
from jaxps.search import SearchResult, make_cma_search
from jaxps.tasks.base import Task

MODES = ("when_ps_fails", "always")
PREDICTORS = ("elm", "nearest")


class LearnerConfig(NamedTuple):
    """Static settings of a learner (they fix shapes or code paths).

    Attributes:
        n_train_tasks: training tasks per run (scan length of ``run``).
        n_eval_tasks: held-out tasks evaluated after every training task.
        n_hidden: ELM hidden units N_H.
        pop_size: CMA-ES Nλ (None: 4 + floor(3 ln F)).
        max_generations: CMA-ES generation cap per task.
        mode: "when_ps_fails" (optimize only if PS(τ) fails; seed line 10) or "always".
        elm_input_scale, elm_bias_scale: ranges of the ELM's random projection.
        predictor: "elm" (the parameterized skill) or "nearest" (baseline: start from the
            θ* of the nearest task solved before; home if none).
    """

    n_train_tasks: int = 30
    n_eval_tasks: int = 32
    n_hidden: int = 30
    pop_size: int | None = None
    max_generations: int = 100
    mode: str = "when_ps_fails"
    elm_input_scale: float = 2.0
    elm_bias_scale: float = 1.0
    predictor: str = "elm"


class LearnerParams(NamedTuple):
    """Hyperparameters as arrays, so that a batch of them can be vmapped.

    Attributes:
        alpha: () weight α of the regularization of reward, Eq. (3.3b).
        ridge: () ELM ridge γ (P₀ = I/γ).
        forgetting: () OS-ELM forgetting factor λ in (0, 1].
        sigma0: () initial CMA-ES step size.
        reward_threshold: () r_th.
    """

    alpha: jax.Array
    ridge: jax.Array
    forgetting: jax.Array
    sigma0: jax.Array
    reward_threshold: jax.Array


class NearestState(NamedTuple):
    """Memory of solved tasks for the nearest-neighbour baseline."""

    taus: jax.Array  # (N, E) solved tasks (first ``count`` rows valid)
    offsets: jax.Array  # (N, F) their θ* − θ_home
    count: jax.Array  # () int32


class LearnerState(NamedTuple):
    """Carry of the task loop."""

    ps: ELMState | NearestState  # the parameterized skill (ELM readout) or the memory
    key: jax.Array  # PRNG key for the searches still to come


class TaskRecord(NamedTuple):
    """What happened on one training task; ``run`` stacks these to (n_tasks, ...)."""

    tau: jax.Array  # (E,) the training task
    rollouts: jax.Array  # () int32, search rollouts + 1 for the PS check
    generations: jax.Array  # () int32
    r_ps: jax.Array  # () task reward of θ_PS
    r_opt: jax.Array  # () task reward of θ*
    consolidated: jax.Array  # () bool, θ* went into the PS
    w_out_norm: jax.Array  # () ‖W_out‖ after the task (0 for the nearest baseline)
    eval_success_rate: jax.Array  # () fraction of held-out tasks PS alone solves
    eval_error: jax.Array  # () mean task error of PS alone on held-out tasks
    theta_opt: jax.Array  # (F,) θ*


class Learner(NamedTuple):
    """The learner's pure functions; see ``make_learner``."""

    task: Task
    config: LearnerConfig
    pop_size: int  # CMA-ES Nλ actually used
    init: Callable[[jax.Array, LearnerParams], LearnerState]
    predict: Callable[[LearnerState, jax.Array], jax.Array]
    evaluate: Callable[[LearnerState, jax.Array], tuple[jax.Array, jax.Array]]
    step: Callable[..., tuple[LearnerState, TaskRecord]]
    run_tasks: Callable[..., tuple[LearnerState, TaskRecord]]
    run: Callable[..., tuple[LearnerState, TaskRecord]]
    search_from: Callable[..., SearchResult]
    sample_tasks: Callable[[jax.Array], tuple[jax.Array, jax.Array]]
    scratch: Callable[..., SearchResult]


def make_params(task: Task, alpha=0.0, ridge=1e-5, forgetting=1.0, sigma0=None,
                reward_threshold=None) -> LearnerParams:
    """LearnerParams with the task's defaults for σ₀ and r_th; validated on the host.

    Every argument may be a scalar or an array of one common shape (a batch of learners).
    """
    sigma0 = task.sigma0 if sigma0 is None else sigma0
    reward_threshold = task.reward_threshold if reward_threshold is None else reward_threshold
    values = dict(alpha=alpha, ridge=ridge, forgetting=forgetting, sigma0=sigma0,
                  reward_threshold=reward_threshold)
    arrays = {}
    for name, value in values.items():
        arr = jnp.asarray(value, jnp.float32)
        if not bool(jnp.all(jnp.isfinite(arr))):
            raise ValueError(f"{name} must be finite, got {value!r}")
        arrays[name] = arr
    if bool(jnp.any(arrays["alpha"] < 0)):
        raise ValueError(f"alpha must be >= 0, got {alpha!r}")
    for name in ("ridge", "sigma0"):
        if bool(jnp.any(arrays[name] <= 0)):
            raise ValueError(f"{name} must be > 0, got {values[name]!r}")
    f = arrays["forgetting"]
    if bool(jnp.any((f <= 0) | (f > 1))):
        raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
    shapes = {a.shape for a in arrays.values()} - {()}
    if len(shapes) > 1:
        raise ValueError(f"LearnerParams fields must share one batch shape, got {shapes}")
    shape = shapes.pop() if shapes else ()
    return LearnerParams(**{k: jnp.broadcast_to(v, shape) for k, v in arrays.items()})


def regularized_objective(task: Task, tau, anchor, alpha):
    """Objective for CMA-ES: thetas (N, F) -> (R_α (N,), R (N,)).

    R_α(θ) = R(θ; τ) − α‖θ − anchor‖, seed Eq. (3.3); the anchor is θ_PS (or home).
    """

    def objective_fn(thetas):
        reward, _ = task.rollout_reward(thetas, tau)
        return reward - alpha * jnp.linalg.norm(thetas - anchor, axis=-1), reward

    return objective_fn


def _select(pred, on_true, on_false):
    """Elementwise pytree select by a scalar bool."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def make_learner(task: Task, config: LearnerConfig | None = None) -> Learner:
    """Build the bootstrapping learner for ``task``.

    Args:
        task: a Task (see ``jaxps.tasks.base``).
        config: static LearnerConfig.

    Returns:
        Learner with
        ``init(key, params) -> LearnerState``,
        ``step(state, tau (E,), eval_taus (M, E), params) -> (state, TaskRecord)``,
        ``run_tasks(state, taus (N, E), eval_taus (M, E), params) -> (state, history)``
        (a ``lax.scan`` of ``step``), and
        ``run(key, params) -> (state, history)`` which samples its own tasks.
    """
    config = LearnerConfig() if config is None else config
    if config.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {config.mode!r}")
    if config.predictor not in PREDICTORS:
        raise ValueError(f"predictor must be one of {PREDICTORS}, got {config.predictor!r}")
    validation.positive_int("n_train_tasks", config.n_train_tasks)
    validation.positive_int("n_eval_tasks", config.n_eval_tasks)
    validation.positive_int("n_hidden", config.n_hidden)
    validation.positive_float("elm_input_scale", config.elm_input_scale)
    validation.positive_float("elm_bias_scale", config.elm_bias_scale, allow_zero=True)
    n_params = task.num_params
    elm = make_elm(task.task_low, task.task_high, config.n_hidden, n_params,
                   config.elm_input_scale, config.elm_bias_scale)
    search = make_cma_search(n_params, config.pop_size, config.max_generations)
    home = task.theta_home

    if config.predictor == "elm":
        def skill_init(key, params):
            return elm.init(key, params.ridge)

        def skill_predict(skill, tau):
            return elm.predict(skill, tau)

        def skill_update(skill, tau, offset, params):
            return elm.update(skill, tau, offset, params.forgetting)

        skill_norm = readout_norm
    else:
        def skill_init(key, params):
            del key, params
            return NearestState(jnp.zeros((config.n_train_tasks, task.task_dim)),
                                jnp.zeros((config.n_train_tasks, n_params)), jnp.int32(0))

        def skill_predict(skill, tau):
            dist = jnp.linalg.norm(skill.taus - tau, axis=-1)
            dist = jnp.where(jnp.arange(dist.shape[0]) < skill.count, dist, jnp.inf)
            return jnp.where(skill.count > 0, skill.offsets[jnp.argmin(dist)], 0.0)

        def skill_update(skill, tau, offset, params):
            del params
            i = jnp.minimum(skill.count, config.n_train_tasks - 1)
            return NearestState(skill.taus.at[i].set(tau), skill.offsets.at[i].set(offset),
                                skill.count + 1)

        def skill_norm(skill):
            return jnp.float32(0.0)  # no readout

    def init(key, params: LearnerParams) -> LearnerState:
        k_elm, k_run = jax.random.split(key)
        return LearnerState(skill_init(k_elm, params), k_run)

    def predict(state: LearnerState, tau):
        return home + skill_predict(state.ps, tau)

    def evaluate(state: LearnerState, eval_taus):
        """PS alone on held-out tasks: (success rate (), mean task error ())."""
        thetas = jax.vmap(lambda t: predict(state, t))(eval_taus)
        _, info = jax.vmap(lambda th, t: task.rollout_reward(th[None], t))(thetas, eval_taus)
        return jnp.mean(info.success[:, 0]), jnp.mean(info.error[:, 0])

    def search_from(key, tau, mean, params: LearnerParams, start_reward=None,
                    start_done=False) -> SearchResult:
        """CMA-ES on R_α(θ) = R(θ; τ) − α‖θ − mean‖ started at ``mean``.

        ``start_reward`` is R(mean; τ) if the caller already paid that rollout.
        """

        objective_fn = regularized_objective(task, tau, mean, params.alpha)
        if start_reward is None:
            start_reward = task.rollout_reward(mean[None], tau)[0][0]
        return search.run(key, objective_fn, mean, params.sigma0, params.reward_threshold,
                          (start_reward, start_reward), start_done)

    def step(state: LearnerState, tau, eval_taus, params: LearnerParams):
        key, k_search = jax.random.split(state.key)
        theta_ps = predict(state, tau)
        r_ps = task.rollout_reward(theta_ps[None], tau)[0][0]
        ps_solves = r_ps >= params.reward_threshold
        skip = ps_solves if config.mode == "when_ps_fails" else jnp.bool_(False)
        result = search_from(k_search, tau, theta_ps, params, r_ps, skip)
        consolidate = result.reward >= params.reward_threshold  # seed line 11
        updated = skill_update(state.ps, tau, result.theta - home, params)
        ps = _select(consolidate, updated, state.ps)
        state = LearnerState(ps, key)
        success, error = evaluate(state, eval_taus)
        record = TaskRecord(
            tau=tau,
            rollouts=result.n_rollouts + 1,
            generations=result.n_generations,
            r_ps=r_ps,
            r_opt=result.reward,
            consolidated=consolidate,
            w_out_norm=skill_norm(ps),
            eval_success_rate=success,
            eval_error=error,
            theta_opt=result.theta,
        )
        return state, record

    def run_tasks(state: LearnerState, taus, eval_taus, params: LearnerParams):
        def body(carry, tau):
            return step(carry, tau, eval_taus, params)

        return jax.lax.scan(body, state, taus)

    def sample_tasks(key):
        """The task sequence of one seed: (train (N, E), eval (M, E))."""
        k_train, k_eval = jax.random.split(key)
        return (task.sample_train(k_train, config.n_train_tasks),
                task.sample_eval(k_eval, config.n_eval_tasks))

    def run(key, params: LearnerParams, task_key=None):
        """One whole learner: tasks from ``task_key`` (default: from ``key``)."""
        k_tasks, k_learner = jax.random.split(key)
        taus, eval_taus = sample_tasks(k_tasks if task_key is None else task_key)
        return run_tasks(init(k_learner, params), taus, eval_taus, params)

    def scratch(key, taus, params: LearnerParams) -> SearchResult:
        """CMA-ES from the home posture, without PS and without regularization, per task.

        The reference that savings are measured against. Args: taus (N, E). Returns a
        SearchResult with a leading axis N (its rollouts include no PS check).
        """
        params = params._replace(alpha=jnp.zeros_like(params.alpha))
        keys = jax.random.split(key, taus.shape[0])
        return jax.vmap(lambda k, t: search_from(k, t, home, params))(keys, taus)

    return Learner(task, config, search.pop_size, init, predict, evaluate, step, run_tasks,
                   run, search_from, sample_tasks, scratch)

