"""Reaching through a grid: the C backend (default on a CPU) and MJX agree; contacts,
blow-ups, determinism whatever the thread count (one MJX compile in this file)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import LearnerConfig, es_search, make_learner, make_params
from jaxps.tasks import reaching

TASK = reaching.make_reaching(n_kernels=3, n_steps=60)  # backend "auto": C on a CPU
# Goal offsets from home (zero DMP weights) found by inverse kinematics for a target right
# behind the grid's middle crossing, and for one in the middle of the bottom right opening
# (found by CMA-ES over the 7 offsets alone: contact-free, 7 mm from the target).
INTO_BAR = [0.15, 0.27, -0.423, -0.1, -0.181, 0.196, 0.037]  # tau = (-0.2, 0.45)
THROUGH_OPENING = [0.186, 0.653, -0.098, -0.152, -0.843, 0.018, 0.346]  # tau = (-0.325, 0.325)
TAU_OPEN = (-0.325, 0.325)


def theta_with_goal(offsets):
    return jnp.concatenate([jnp.zeros(7 * 3), jnp.asarray(offsets)])


@pytest.fixture(scope="module")
def thetas():
    nan = jnp.full((TASK.num_params,), jnp.nan)
    return jnp.stack([theta_with_goal(INTO_BAR), theta_with_goal(THROUGH_OPENING), nan,
                      100.0 * jnp.ones(TASK.num_params)])


def test_auto_is_the_c_engine_on_a_cpu_and_the_model_has_few_contact_pairs():
    from mujoco import mjx

    assert reaching.resolve_backend("auto") == "c" and TASK.config["backend"] == "auto"
    m = reaching.load_model()
    assert (m.nq, m.nu) == (7, 7)
    data = mjx.make_data(mjx.put_model(m, impl="jax"), impl="jax")
    assert data._impl.contact.dist.shape == (18,)  # 12 geom pairs, forearm-box gives 2 slots
    assert TASK.num_params == 7 * 3 + 7 and TASK.task_dim == 2
    assert reaching.grid_bars(m).shape == (6, 2, 3)  # 3 vertical, 3 horizontal: 2 x 2 openings
    taus = np.asarray(TASK.sample_train(jax.random.key(0), 200))
    assert np.all(taus >= np.asarray(TASK.task_low)) and np.all(taus <= np.asarray(TASK.task_high))
    for axis, centers in enumerate((reaching.OPENING_CENTERS_Y, reaching.OPENING_CENTERS_Z)):
        offset = np.abs(taus[:, axis:axis + 1] - np.asarray(centers))
        assert np.all(offset.min(axis=1) <= reaching.OPENING_HALF - 0.04 + 1e-6)
        assert len(np.unique(offset.argmin(axis=1))) == 2  # targets behind all four openings
    with pytest.raises(ValueError, match="backend"):
        reaching.make_reaching(backend="gpu")


def test_bar_contact_is_penalised_and_opening_is_free(thetas):
    sims = jax.jit(jax.vmap(TASK.simulate))(thetas[:2])
    assert float(sims.penetration[0].max()) > 1e-3  # the hand runs into the middle bar
    assert float(sims.penetration[1].max()) == 0.0  # through an opening, no contact
    tau_bar, tau_open = jnp.array([-0.2, 0.45]), jnp.array(TAU_OPEN)
    r_bar, info_bar = TASK.rollout_reward(thetas[:1], tau_bar)
    r_open, info_open = TASK.rollout_reward(thetas[1:2], tau_open)
    assert float(r_bar[0]) < TASK.reward_threshold - 0.01 and not bool(info_bar.success[0])
    assert float(info_open.error[0]) < 0.03 and bool(info_open.success[0])
    assert float(r_open[0]) >= TASK.reward_threshold


def test_the_outcome_is_the_final_hand_and_serves_best(thetas):
    """``outcome(θ)`` is the hand's final (y, z); its reward there is at least the reward
    at any other target (only the distance depends on τ), here at TAU_OPEN and beyond."""
    sims = jax.jit(jax.vmap(TASK.simulate))(thetas[:2])
    achieved = jax.jit(jax.vmap(TASK.outcome))(thetas[:2])
    np.testing.assert_allclose(achieved, sims.hand[:, -1, 1:], atol=1e-7)
    for theta, tau_achieved in zip(thetas[:2], achieved, strict=True):
        r_achieved = float(TASK.rollout_reward(theta[None], tau_achieved)[0][0])
        others = TASK.sample_train(jax.random.key(3), 4)  # and targets across the box
        for tau in (jnp.array(TAU_OPEN), jnp.array([-0.2, 0.45]), tau_achieved + 0.01,
                    *others):
            assert r_achieved >= float(TASK.rollout_reward(theta[None], tau)[0][0])


def test_blown_up_rollouts_get_the_worst_reward(thetas):
    reward, info = jax.jit(TASK.rollout_reward)(thetas, jnp.array(TAU_OPEN))
    assert not np.any(np.isnan(np.asarray(reward)))
    assert reward[2] == -jnp.inf and not bool(info.success[2])  # NaN parameters
    assert np.isfinite(reward[1]) and np.isfinite(reward[3])  # huge targets: clamped servos


def test_mjx_and_the_c_engine_agree():
    """Random DMPs around the two goals: same success decisions, same final hand (one MJX
    compile: the trace; success is the task's test applied to it)."""
    mjx_task = reaching.make_reaching(n_kernels=3, n_steps=60, backend="mjx")
    goals = jnp.asarray([INTO_BAR, THROUGH_OPENING] * 4)
    noise = jax.random.normal(jax.random.key(1), (8, TASK.num_params))
    batch = jax.vmap(theta_with_goal)(goals) + 0.05 * noise
    target = np.array([reaching.TARGET_X, *TAU_OPEN])
    sims = [jax.jit(jax.vmap(task.simulate))(batch) for task in (TASK, mjx_task)]
    success = [(np.linalg.norm(np.asarray(s.hand[:, -1]) - target, axis=-1) <= 0.03)
               & (np.asarray(s.penetration).max(axis=1) == 0) for s in sims]
    assert np.mean(success[0] == success[1]) >= 0.95
    assert 0 < int(np.sum(success[0])) < 8  # the batch has successes and failures
    assert np.max(np.linalg.norm(sims[0].hand[:, -1] - sims[1].hand[:, -1], axis=-1)) < 5e-3
    np.testing.assert_allclose(sims[0].hand, sims[1].hand, atol=1e-4)  # observed ~1e-7 m
    np.testing.assert_allclose(sims[0].penetration, sims[1].penetration, atol=1e-5)
    reward, info = TASK.rollout_reward(batch, jnp.asarray(target[1:]))  # the C task agrees
    np.testing.assert_array_equal(np.asarray(info.success), success[0])


def test_figures_roll_out_on_the_c_engine_whatever_the_learners_backend():
    """``ps_rollouts`` (the figures of ``jaxps run`` and ``jaxps show``) of a learner on MJX
    never calls MJX (a new MJX program compiles for tens of seconds on a GPU): with its task's
    rollouts made to fail, it returns what the same learner on the C engine returns."""
    from jaxps.app.reaching_figures import on_the_c_engine, ps_rollouts

    mjx_task = reaching.make_reaching(n_kernels=3, n_steps=60, backend="mjx")
    assert on_the_c_engine(mjx_task).config == {**mjx_task.config, "backend": "c"}
    c_task = on_the_c_engine(mjx_task)
    learner = make_learner(c_task, config=LearnerConfig(n_train_tasks=2, n_eval_tasks=2))
    state = learner.init(jax.random.key(0), make_params(learner))
    taus = jnp.array([TAU_OPEN, (-0.2, 0.45)])

    def fails(*args):
        raise AssertionError("MJX was called")

    on_mjx = learner._replace(task=mjx_task._replace(simulate=fails, rollout_reward=fails))
    for got, want in zip(ps_rollouts(on_mjx, state, taus), ps_rollouts(learner, state, taus),
                         strict=True):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(a, b)


def test_c_backend_history_is_bit_identical_whatever_the_thread_count():
    histories = []
    for threads in (1, 2):
        task = reaching.make_reaching(n_kernels=3, n_steps=60, threads=threads)
        learner = make_learner(task, search=es_search(task.num_params, max_generations=4,
                                                      sigma0=task.sigma0),
                               config=LearnerConfig(n_train_tasks=2, n_eval_tasks=2))
        histories.append(jax.jit(learner.run)(jax.random.key(0), make_params(learner)))
        # (each learner has its own functions, so each compiles; both are C: seconds)
    for field in histories[0][1]._fields:
        np.testing.assert_array_equal(getattr(histories[0][1], field),
                                      getattr(histories[1][1], field), err_msg=field)


def test_bad_shapes():
    with pytest.raises(ValueError, match="thetas"):
        TASK.rollout_reward(jnp.zeros((2, 5)), jnp.zeros(2))
    with pytest.raises(ValueError, match="tau"):
        TASK.rollout_reward(jnp.zeros((2, TASK.num_params)), jnp.zeros(3))
    with pytest.raises((ValueError, TypeError), match="margin"):
        reaching.make_reaching(margin=0.2)
