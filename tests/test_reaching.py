"""Reaching through a grid in MJX (CPU, short horizon, tiny batches; two compiles)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps.tasks import reaching

CONFIG = reaching.ReachingConfig(n_kernels=3, n_steps=60)
TASK = reaching.make_reaching(CONFIG)
# Goal offsets from home (zero DMP weights) found by inverse kinematics for a target right
# behind the middle bar, and for one in the middle of the right opening.
INTO_BAR = [0.15, 0.27, -0.423, -0.1, -0.181, 0.196, 0.037]  # tau = (-0.2, 0.45)
THROUGH_OPENING = [0.037, 0.346, -0.509, -0.252, -0.377, 0.264, 0.05]  # tau = (-0.325, 0.45)


def theta_with_goal(offsets):
    return jnp.concatenate([jnp.zeros(7 * CONFIG.n_kernels), jnp.asarray(offsets)])


@pytest.fixture(scope="module")
def thetas():
    nan = jnp.full((TASK.num_params,), jnp.nan)
    return jnp.stack([theta_with_goal(INTO_BAR), theta_with_goal(THROUGH_OPENING), nan,
                      100.0 * jnp.ones(TASK.num_params)])


@pytest.fixture(scope="module")
def rollout():
    return jax.jit(TASK.rollout_reward)


def test_model_loads_with_few_contact_pairs():
    from mujoco import mjx

    m = reaching.load_model()
    assert (m.nq, m.nu) == (7, 7)
    data = mjx.make_data(mjx.put_model(m, impl="jax"), impl="jax")
    assert data._impl.contact.dist.shape == (15,)  # 10 geom pairs, forearm-box gives 2 slots
    assert TASK.num_params == 7 * 3 + 7 and TASK.task_dim == 2
    assert reaching.grid_bars(m).shape == (5, 2, 3)
    taus = np.asarray(TASK.sample_train(jax.random.key(0), 200))
    assert np.all(taus >= np.asarray(TASK.task_low)) and np.all(taus <= np.asarray(TASK.task_high))
    in_opening = np.min(np.abs(taus[:, :1] - np.asarray(reaching.OPENING_CENTERS_Y)), axis=1)
    assert np.all(in_opening <= reaching.OPENING_HALF - CONFIG.margin + 1e-6)


def test_bar_contact_is_penalised_and_opening_is_free(thetas):
    sims = jax.jit(jax.vmap(TASK.simulate))(thetas[:2])
    assert float(sims.penetration[0].max()) > 1e-3  # the hand runs into the middle bar
    assert float(sims.penetration[1].max()) == 0.0  # through the right opening, no contact
    tau_bar, tau_open = jnp.array([-0.2, 0.45]), jnp.array([-0.325, 0.45])
    r_bar, info_bar = TASK.rollout_reward(thetas[:1], tau_bar)
    r_open, info_open = TASK.rollout_reward(thetas[1:2], tau_open)
    assert float(r_bar[0]) < TASK.reward_threshold - 0.01 and not bool(info_bar.success[0])
    assert float(info_open.error[0]) < 0.03 and bool(info_open.success[0])
    assert float(r_open[0]) >= TASK.reward_threshold


def test_blown_up_rollouts_get_the_worst_reward_and_runs_are_deterministic(thetas, rollout):
    tau = jnp.array([-0.325, 0.45])
    reward, info = rollout(thetas, tau)
    assert not np.any(np.isnan(np.asarray(reward)))
    assert reward[2] == -jnp.inf and not bool(info.success[2])  # NaN parameters
    assert np.isfinite(reward[1])
    again, _ = rollout(thetas, tau)
    np.testing.assert_array_equal(np.asarray(reward), np.asarray(again))


def test_bad_shapes():
    with pytest.raises(ValueError, match="thetas"):
        TASK.rollout_reward(jnp.zeros((2, 5)), jnp.zeros(2))
    with pytest.raises(ValueError, match="tau"):
        TASK.rollout_reward(jnp.zeros((2, TASK.num_params)), jnp.zeros(3))
    with pytest.raises((ValueError, TypeError), match="margin"):
        reaching.make_reaching(reaching.ReachingConfig(margin=0.2))
