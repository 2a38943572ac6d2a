"""The subspace search (``jaxps.stages.subspace``): the task's subspace first, then all
of θ."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, PARAMS, SEARCH, SKILL, TASK

from jaxps import Job, TaskContext, make_learner, make_task, stages
from jaxps.search import SearchParams
from jaxps.stages.base import Parts

# -‖θ − θ_opt‖² with θ_opt off home only in parameters 1 and 3: stage one can solve it
THETA_OPT = np.array([0.0, 0.3, 0.0, -0.2, 0.0])
QUADRATIC = make_task("quadratic", [0.0], [1.0], np.zeros(5), -1e-3, 0.1,
                      reward=lambda theta, tau: -jnp.sum((theta - THETA_OPT) ** 2),
                      subspace=[1, 3])
PARTS = Parts(QUADRATIC, None, SEARCH, 1)


def _stage(theta0, generations=60, skip=False):
    """The subspace stage on one task from θ₀ (its start; ``skip``: not from home, so not
    due): ((θ, None, its reward), rollouts)."""
    tau = jnp.zeros(1)
    r0 = QUADRATIC.rollout_reward(theta0[None], tau)[0][0]
    ctx = TaskContext(PARTS, tau, theta0, r0, jnp.bool_(True), jnp.float32(0.0),
                      jnp.float32(-1e-3), SearchParams(jnp.float32(0.1)), None, 1)
    job = Job(theta0, r0, jnp.int32(0), jnp.bool_(not skip), jnp.float32(0.0),
              jnp.float32(0.1), jnp.int32(0), jnp.bool_(False), jnp.bool_(True), tau)
    run = stages.subspace_search(generations).run
    new, rollouts = jax.jit(lambda k: run(k, job, ctx, None))(jax.random.key(3))
    return (new.theta, None, new.reward), rollouts


def test_stage_one_moves_only_the_subspace_and_counts_whole_generations():
    theta0 = jnp.asarray([0.05, 0.0, -0.02, 0.0, 0.01])  # off the optimum outside it too
    (theta, objective, reward), rollouts = _stage(theta0)
    others = [0, 2, 4]
    np.testing.assert_array_equal(np.asarray(theta)[others], np.asarray(theta0)[others])
    # it converges on the subspace's optimum (θ_opt's values there); the reward is θ's
    np.testing.assert_allclose(np.asarray(theta)[[1, 3]], THETA_OPT[[1, 3]], atol=0.02)
    np.testing.assert_allclose(reward, -np.sum((np.asarray(theta) - THETA_OPT) ** 2),
                               rtol=1e-5)
    assert float(reward) < -1e-3  # 0.05² + 0.02² + 0.01² > 1e-3: the full search goes on
    pop = 4 + int(3 * np.log(2))
    assert int(rollouts) == 60 * pop
    # off the optimum in the subspace only (reward -0.02): stage one solves τ, early
    (theta, _, reward), rollouts = _stage(jnp.asarray([0.01, 0.2, 0, -0.1, 0]))
    assert float(reward) >= -1e-3 and 0 < int(rollouts) < 60 * pop
    assert int(rollouts) % pop == 0
    np.testing.assert_array_equal(np.asarray(theta)[others], np.float32([0.01, 0, 0]))


def test_stage_one_that_is_not_due_changes_nothing():
    theta0 = jnp.asarray([0.0, 0.1, 0.0, 0.0, 0.0])
    (theta, _, reward), rollouts = _stage(theta0, 5, skip=True)
    np.testing.assert_array_equal(theta, theta0)
    assert int(rollouts) == 0
    np.testing.assert_allclose(reward, -np.sum((np.asarray(theta0) - THETA_OPT) ** 2),
                               rtol=1e-6)


def test_the_learner_counts_stage_one_and_runs_it_for_searches_from_home(key):
    """The subspace stage runs where the search starts from home (here: the first task,
    PS empty), in whole generations, and its rollouts are counted in its own column."""
    task = TASK._replace(subspace=(2, 3))
    learner = make_learner(task, SKILL, SEARCH, config=CONFIG,
                           plan=(stages.subspace_search(3), stages.policy_search()))
    _, hist = jax.jit(learner.run)(key, PARAMS)
    stage = np.asarray(hist.rollouts_by_stage[:, 1])
    np.testing.assert_array_equal(hist.rollouts_by_stage[:, 2], hist.generations * 6)
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1 + stage)
    pop = 4 + int(3 * np.log(2))
    assert stage[0] > 0 and np.all(stage % pop == 0) and np.all(stage <= 3 * pop)
    ps_solved = np.asarray(hist.r_ps) >= float(PARAMS.reward_threshold)
    assert np.all(stage[ps_solved] == 0)
    # not where the search starts at θ_PS of a skill that knows something
    known = np.cumsum(hist.consolidated) - np.asarray(hist.consolidated) > 0
    assert known.sum() >= 3 and np.all(stage[known] == 0)


def test_bad_subspaces_are_refused():
    for bad in ([], [0, 0], [5], [-1], [0.5], [[0, 1]], [[0, 1], [2]], "01"):
        with pytest.raises(ValueError, match="subspace must be distinct integer indices"):
            make_task("q", [0.0], [1.0], np.zeros(5), -1e-3, 0.1,
                      reward=lambda theta, tau: -jnp.sum(theta**2), subspace=bad)
    plan = (stages.subspace_search(3), stages.policy_search())
    with pytest.raises(ValueError, match="needs the task's subspace"):
        make_learner(TASK, SKILL, SEARCH, config=CONFIG, plan=plan)
    with pytest.raises(ValueError, match="subspace must be distinct"):
        make_learner(TASK._replace(subspace=(9,)), SKILL, SEARCH, config=CONFIG, plan=plan)
    with pytest.raises((TypeError, ValueError), match="subspace generations"):
        stages.subspace_search(0.5)
