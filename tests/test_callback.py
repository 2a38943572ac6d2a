"""A NumPy task through a host callback runs the learner unchanged, one call per batch."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import LearnerConfig, make_learner, make_params, make_task
from jaxps.tasks import from_callback

KW = dict(task_low=[-1, -1], task_high=[1, 1], theta_home=np.zeros(3),
          reward_threshold=-(0.02**2), sigma0=0.3)
CALLS: list[int] = []


def numpy_reward(thetas, taus):  # the whole batch: thetas (R, 3), taus (R, 2)
    CALLS.append(thetas.shape[0])
    d = thetas[:, :2] + 0.5 * thetas[:, 2:3] - taus
    err = np.sqrt(np.sum(d * d, axis=1))
    return -(err**2), err, err <= 0.02


def jax_reward(theta, tau):  # the same task written for one θ in JAX
    d = theta[:2] + 0.5 * theta[2:3] - tau
    err = jnp.sqrt(jnp.sum(d * d))
    return -(err**2), (err, err <= 0.02)


def test_numpy_task_equals_the_jax_task_and_batches_every_learner():
    config = LearnerConfig(n_train_tasks=12, n_eval_tasks=4)
    keys = jax.random.split(jax.random.key(0), 3)
    histories = []
    for task in (from_callback("numpy", numpy_reward, **KW),
                 make_task("jax", reward=jax_reward, **KW)):
        learner = make_learner(task, config=config)
        params = make_params(learner, alpha=jnp.array([0.0, 1e-3, 1e-2]), ridge=1e-4)
        histories.append(jax.jit(jax.vmap(learner.run))(keys, params)[1])
    numpy_run, jax_run = histories
    for field in ("rollouts", "generations", "consolidated", "eval_success_rate"):
        np.testing.assert_array_equal(getattr(numpy_run, field), getattr(jax_run, field),
                                      err_msg=field)
    for field in ("r_ps", "r_opt", "eval_error", "theta_opt"):  # NumPy vs XLA float32: ulps
        np.testing.assert_allclose(getattr(numpy_run, field), getattr(jax_run, field),
                                   rtol=1e-5, atol=1e-7, err_msg=field)
    # one host call sees the candidates of all 3 learners (3 x Nλ = 3 x 7 rows at most)
    assert max(CALLS) == 3 * 7
    assert int(np.sum(histories[0].rollouts)) > len(CALLS)  # far fewer calls than rollouts


def test_a_bare_reward_callback():
    task = from_callback("bare", lambda th, ta: -np.sum((th[:, :2] - ta) ** 2, axis=1), **KW)
    reward, info = jax.jit(task.rollout_reward)(jnp.zeros((4, 3)), jnp.array([0.1, 0.0]))
    np.testing.assert_allclose(reward, -0.01, rtol=1e-6)
    assert not np.any(info.success)


def test_the_callback_sees_only_the_rollouts_that_are_counted():
    """Rows that are not due (a stopped search's candidates under vmap, a start that is not
    tried, a fallback that is not due) reach the learner as NaN θ and are not passed on: the
    rows the simulator runs are exactly the counted rollouts plus the held-out
    evaluations (an efficient plan of three learners, one call)."""
    from jaxps import stages

    seen = []

    def counting(thetas, taus):
        seen.append(thetas.shape[0])
        assert np.all(np.isfinite(thetas))
        return numpy_reward(thetas, taus)

    task = from_callback("counted", counting, **KW)
    config = LearnerConfig(n_train_tasks=8, n_eval_tasks=4)
    plan = (stages.home_start(), stages.nearest_start(), stages.policy_search(5),
            stages.fallback_from_home(), stages.retry_from_home())
    learner = make_learner(task, plan=plan, config=config)
    params = make_params(learner, alpha=jnp.array([0.0, 1e-3, 1e-2]), ridge=1e-4)
    seen.clear()
    _, hist = jax.jit(jax.vmap(learner.run))(jax.random.split(jax.random.key(1), 3), params)
    counted = int(np.sum(hist.rollouts)) + 3 * 8 * 4  # + PS alone on the held-out tasks
    assert sum(seen) == counted
    masked = from_callback("masked", numpy_reward, **KW).rollout_reward(
        jnp.array([[0.1, 0.2, 0.0], [jnp.nan, 0.0, 0.0]]), jnp.array([0.1, 0.2]))
    assert np.isfinite(masked[0][0]) and masked[0][1] == -np.inf and not masked[1].success[1]
