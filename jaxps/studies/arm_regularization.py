"""Planar-arm study of the regularization of reward (the thesis's Fig. 3.6, 3.7 and Table 3.1).

For each α and seed, CMA-ES optimizes a static posture of the 10-DOF arm for each of
N_tr,max training targets, started from the home posture plus a disturbance, on

    R(θ; v) = −‖p(θ) − v‖² − α‖θ_home − θ‖                       the thesis's Eq. (3.3)

(the home posture stands in for θ_PS, as in the thesis) for a fixed number of generations.
An ELM (N_H = 30, γ = 1e-5) is trained incrementally on the optimized pairs; after each
of the first N_tr samples PS is evaluated on unseen targets (mean end-effector error) and
‖W_out‖ is recorded (Fig. 3.7). Ten repeated optimizations for one fixed target show the
spread of the solutions per α (Fig. 3.6, Table 3.1). Everything (α × seeds, targets,
repeats) is one jitted, vmapped call.

The thesis does not say in which units the two terms of Eq. (3.3) meet, and the α it finds
best depends on that. ``ArmStudyConfig.reward_scaling`` picks one of ``REWARD_SCALINGS``
(d = ‖p(θ) − v‖ in m, r = ‖θ − θ_PS‖ in rad, d₀ = ‖p(θ_PS) − v‖ the home-to-target
distance, r_max = √F·π the joint-space distance with every joint half a turn away):

    squared              R_α = −d²       − α r            (default; Eq. 3.3 read literally)
    distance             R_α = −d        − α r            (distance not squared)
    both_squared         R_α = −d²       − α r²
    normalized           R_α = −d² / d₀² − α r / r_max    (each term 1 at its own scale)
    normalized_distance  R_α = −d  / d₀  − α r / r_max

Normalizing d by the arm's reach changes nothing here (the arm is 1 m long).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.elm import make_elm, readout_norm
from jaxps.search import SearchParams, es_search
from jaxps.tasks.base import Task
from jaxps.tasks.planar_arm import forward_kinematics, make_planar_arm

ALPHAS = (0.0, 1e-3, 1e-2, 1e-1, 1.0)
SPREAD_TARGET = (0.6, 0.15)


class RewardTerms(NamedTuple):
    """The pieces a reward scaling combines, for N candidate postures."""

    dist_sq: jax.Array  # (N,) d² = ‖p(θ) − v‖² (m²), the task's −R (the thesis's Eq. 3.3a)
    dist: jax.Array  # (N,) d = ‖p(θ) − v‖ (m)
    reg: jax.Array  # (N,) r = ‖θ − θ_PS‖ (rad), the thesis's Eq. 3.3b without α
    dist0: jax.Array  # () d₀ = ‖p(θ_PS) − v‖ (m), home-to-target distance
    reg_max: float  # r_max = √F·π (rad)


# name -> (terms, α) -> R_α (N,); the equations are in the module docstring
REWARD_SCALINGS = {
    "squared": lambda t, a: -t.dist_sq - a * t.reg,
    "distance": lambda t, a: -t.dist - a * t.reg,
    "both_squared": lambda t, a: -t.dist_sq - a * t.reg**2,
    "normalized": lambda t, a: -t.dist_sq / t.dist0**2 - a * t.reg / t.reg_max,
    "normalized_distance": lambda t, a: -t.dist / t.dist0 - a * t.reg / t.reg_max,
}


def _scaling(reward_scaling: str):
    if reward_scaling not in REWARD_SCALINGS:
        raise ValueError(f"reward_scaling must be one of {sorted(REWARD_SCALINGS)}, "
                         f"got {reward_scaling!r}")
    return REWARD_SCALINGS[reward_scaling]


def scaled_objective(task: Task, tau, anchor, alpha, reward_scaling: str = "squared"):
    """Objective of a search on the planar arm: thetas (N, F) -> (R_α (N,), R (N,)).

    R_α combines the two terms of the thesis's Eq. (3.3) as ``REWARD_SCALINGS[reward_scaling]``
    says; "squared" is ``jaxps.stages.regularized_objective``, R(θ) − α‖θ − anchor‖.
    R is the task's reward −‖p(θ) − v‖² whatever the scaling.

    Args:
        task: a planar arm (``make_planar_arm``).
        tau: (2,) target v (m).
        anchor: (F,) θ_PS (here the home posture).
        alpha: () weight α of the regularization.
        reward_scaling: a key of ``REWARD_SCALINGS``.
    """
    combine = _scaling(reward_scaling)
    reg_max = float(np.sqrt(task.num_params) * np.pi)

    def objective_fn(thetas):
        reward, info = task.rollout_reward(thetas, tau)
        dist0 = task.rollout_reward(anchor[None], tau)[1].error[0]
        terms = RewardTerms(-reward, info.error, jnp.linalg.norm(thetas - anchor, axis=-1),
                            dist0, reg_max)
        return combine(terms, alpha), reward

    return objective_fn


class ArmStudyConfig(NamedTuple):
    """Static settings of the study."""

    n_train_max: int = 8
    n_eval: int = 50
    n_repeats: int = 10
    n_hidden: int = 30
    ridge: float = 1e-5
    generations: int = 150
    sigma0: float = 0.1
    disturbance: float = 0.1  # std (rad) of the start posture around home
    reward_scaling: str = "squared"  # a key of REWARD_SCALINGS


class ArmStudyResult(NamedTuple):
    """Per (α, seed); NumPy after ``run_grid`` with leading axes (|α|, seeds)."""

    generalization_error: jax.Array  # (N_tr,max,) mean EE error of PS on unseen targets
    w_out_norm: jax.Array  # (N_tr,max,) ‖W_out‖ after each consolidated sample
    optimization_error: jax.Array  # () mean EE error of the optimized training postures
    repeat_solutions: jax.Array  # (R, F) repeated optimizations for the spread target
    solution_variance: jax.Array  # () mean per-joint variance of the repeated solutions


def _study_fn(config: ArmStudyConfig):
    _scaling(config.reward_scaling)
    task = make_planar_arm()
    home = task.theta_home
    search = es_search(task.num_params, max_generations=config.generations)
    search_params = SearchParams(jnp.float32(config.sigma0))
    elm = make_elm(task.task_low, task.task_high, config.n_hidden, task.num_params, 2.0, 1.0)
    lengths = jnp.full((task.num_params,), 1.0 / task.num_params)
    spread_target = jnp.asarray(SPREAD_TARGET, jnp.float32)

    def optimize(key, tau, alpha):
        k_start, k_search = jax.random.split(key)
        start = home + config.disturbance * jax.random.normal(k_start, home.shape)
        objective_fn = scaled_objective(task, tau, home, alpha, config.reward_scaling)
        obj, rew = objective_fn(start[None])
        # threshold +inf: run the full generation budget (converge on R_α)
        res = search.run(k_search, objective_fn, start, search_params, jnp.inf,
                         (obj[0], rew[0]))
        return res.theta

    def ee_error(theta, tau):
        return jnp.linalg.norm(forward_kinematics(theta, lengths) - tau)

    def one(key, alpha) -> ArmStudyResult:
        k_tr, k_ev, k_opt, k_rep, k_elm = jax.random.split(key, 5)
        train = task.sample_train(k_tr, config.n_train_max)
        evals = task.sample_eval(k_ev, config.n_eval)
        opt_keys = jax.random.split(k_opt, config.n_train_max)
        thetas = jax.vmap(optimize, in_axes=(0, 0, None))(opt_keys, train, alpha)
        opt_error = jnp.mean(jax.vmap(ee_error)(thetas, train))

        def consolidate(state, pair):
            tau, theta = pair
            state = elm.update(state, tau, theta - home)
            preds = jax.vmap(lambda t: home + elm.predict(state, t))(evals)
            gen_error = jnp.mean(jax.vmap(ee_error)(preds, evals))
            return state, (gen_error, readout_norm(state))

        _, (gen_err, norms) = jax.lax.scan(consolidate, elm.init(k_elm, config.ridge),
                                           (train, thetas))
        rep_keys = jax.random.split(k_rep, config.n_repeats)
        reps = jax.vmap(optimize, in_axes=(0, None, None))(rep_keys, spread_target, alpha)
        variance = jnp.mean(jnp.var(reps, axis=0))
        return ArmStudyResult(gen_err, norms, opt_error, reps, variance)

    return one


def run_cell(key, alpha: float, config: ArmStudyConfig = ArmStudyConfig()) -> ArmStudyResult:
    """One (α, seed) cell alone."""
    validation.positive_float("alpha", alpha, allow_zero=True)
    out = jax.jit(_study_fn(config))(key, jnp.float32(alpha))
    return jax.tree.map(np.asarray, out)


def seed_keys(seed: int, n_seeds: int):
    """Keys of the seeds; a seed's targets and disturbances are shared by every α."""
    return jax.random.split(jax.random.key(seed), n_seeds)


def run_grid(seed: int = 0, n_seeds: int = 10, alphas=ALPHAS,
             config: ArmStudyConfig = ArmStudyConfig()) -> ArmStudyResult:
    """All |α| × seeds cells in one jitted, vmapped call; leading axes (|α|, seeds)."""
    validation.positive_int("n_seeds", n_seeds)
    for a in alphas:
        validation.positive_float("alpha", a, allow_zero=True)
    a_idx, s_idx = np.meshgrid(np.arange(len(alphas)), np.arange(n_seeds), indexing="ij")
    keys = seed_keys(seed, n_seeds)[s_idx.ravel()]
    alpha_arr = jnp.asarray(np.asarray(alphas, np.float32)[a_idx.ravel()])
    out = jax.jit(jax.vmap(_study_fn(config)))(keys, alpha_arr)
    return jax.tree.map(lambda x: np.asarray(x).reshape(a_idx.shape + x.shape[1:]), out)
