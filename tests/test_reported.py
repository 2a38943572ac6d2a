"""What the learner reports, against computations of its own: the held-out success of a
task is PS alone rolled out by hand on every held-out task after that task's
consolidation; the regularized objective of a search is anchored at θ_PS."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS, TASK

from jaxps import LearnerConfig, elm_skill, make_learner, make_params, make_task, sample_tasks
from jaxps.stages import Job, TaskContext
from jaxps.stages.base import Parts, job_objective, regularized_objective

A = jnp.array([[1.0, 0.5, 0.0], [0.0, 1.0, -0.5]])  # the README's linear 3-parameter robot
TOL = 0.02


def linear_reward(theta, tau):
    error = jnp.linalg.norm(A @ theta - tau)
    return -(error**2), (error, error <= TOL)


LINEAR = make_task("linear", task_low=[-1, -1], task_high=[1, 1], theta_home=jnp.zeros(3),
                   reward_threshold=-(TOL**2), sigma0=0.3, reward=linear_reward)


def by_hand(learner, state, eval_taus):
    """(success (M,), error (M,)) of PS alone: predict, then one rollout per held-out task."""
    thetas = jax.vmap(lambda t: learner.predict(state, t))(eval_taus)
    _, info = jax.vmap(lambda th, t: learner.task.rollout_reward(th[None], t))(thetas, eval_taus)
    return info.success[:, 0], info.error[:, 0]


@pytest.mark.slow
def test_held_out_success_is_ps_alone_on_all_held_out_tasks_after_the_consolidation():
    learner = make_learner(LINEAR, elm_skill(LINEAR),
                           config=LearnerConfig(n_train_tasks=30, n_eval_tasks=15))
    params = make_params(learner, alpha=1e-3, ridge=1e-4, sigma0=0.1)
    taus, eval_taus = sample_tasks(learner, jax.random.key(7))
    step, hand = jax.jit(learner.step), jax.jit(lambda s: by_hand(learner, s, eval_taus))
    state = learner.init(jax.random.key(0), params)
    before_differs = last_differs = 0
    for tau in taus:
        before = np.asarray(hand(state)[0])
        state, record = step(state, tau, eval_taus, params)
        success, error = map(np.asarray, hand(state))
        assert float(record.eval_success_rate) == pytest.approx(success.mean(), abs=1e-6)  # all M
        np.testing.assert_allclose(float(record.eval_error), error.mean(), rtol=1e-6)
        before_differs += bool(record.consolidated) and before.mean() != success.mean()
        last_differs += success[:-1].mean() != success.mean()
    # the premises that let the two mistakes be seen: consolidations that changed the rate,
    # and rates that averaging over the first M - 1 tasks would change
    assert before_differs >= 2 and last_differs >= 2, (before_differs, last_differs)
    assert success.mean() >= 0.5  # PS alone learned the task


@pytest.mark.slow
def test_run_reports_the_same_held_out_success_as_the_steps():
    taus, eval_taus = sample_tasks(LEARNER, jax.random.key(3))
    state = LEARNER.init(jax.random.key(0), PARAMS)
    _, history = jax.jit(LEARNER.run_tasks)(state, taus, eval_taus, PARAMS)
    step = jax.jit(LEARNER.step)
    for i, tau in enumerate(taus):
        state, record = step(state, tau, eval_taus, PARAMS)
        success = np.asarray(by_hand(LEARNER, state, eval_taus)[0])
        assert float(history.eval_success_rate[i]) == success.mean()
        assert float(record.eval_success_rate) == success.mean()


def context(theta_ps, tau):
    """A TaskContext of the tiny arm with θ_PS = ``theta_ps``."""
    parts = Parts(TASK, LEARNER.skill, LEARNER.search, 6)
    r_ps = TASK.rollout_reward(theta_ps[None], tau)[0][0]
    return TaskContext(parts, tau, theta_ps, r_ps, jnp.bool_(True), jnp.float32(0.1),
                       jnp.float32(TASK.reward_threshold), PARAMS.search, None, 1)


@pytest.mark.parametrize("alpha", [1e-3, 0.5, 3.0])
def test_job_objective_is_anchored_at_theta_ps_not_at_the_searchs_start(alpha):
    tau = jnp.array([0.5, 0.2])
    theta_ps = TASK.theta_home + jnp.array([0.1, -0.2, 0.05, 0.3])
    start = theta_ps + jnp.array([0.4, 0.1, -0.3, 0.2])  # where the search starts: not θ_PS
    reward = TASK.rollout_reward(start[None], tau)[0][0]
    job = Job(start, reward, jnp.int32(2), jnp.bool_(False), jnp.float32(alpha),
              jnp.float32(0.1), jnp.int32(0), jnp.bool_(False), jnp.bool_(True), tau)
    objective_fn, (start_objective, start_reward) = job_objective(job, context(theta_ps, tau))
    thetas = start + 0.1 * jax.random.normal(jax.random.key(1), (5, 4))
    r_alpha, r = objective_fn(thetas)
    by_hand_r = np.asarray(TASK.rollout_reward(thetas, tau)[0])
    distance = np.linalg.norm(np.asarray(thetas) - np.asarray(theta_ps), axis=1)  # Eq. (3.3)
    np.testing.assert_allclose(r, by_hand_r, rtol=1e-6)
    np.testing.assert_allclose(r_alpha, by_hand_r - alpha * distance, rtol=1e-5, atol=1e-6)
    expected_start = float(reward) - alpha * float(np.linalg.norm(np.asarray(start - theta_ps)))
    assert float(start_objective) == pytest.approx(expected_start, rel=1e-5)
    assert float(start_reward) == float(reward)
    # anchored at the start instead, the objective would differ by more than rounding
    wrong = np.asarray(regularized_objective(TASK, tau, start, alpha)(thetas)[0])
    assert np.max(np.abs(wrong - np.asarray(r_alpha))) > 1e-4 * alpha
