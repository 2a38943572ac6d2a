"""Planar arm kinematics and reward (seed Eq. 3.3a) against NumPy."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxps.tasks.planar_arm import joint_positions, make_planar_arm


def numpy_hand(theta, lengths):
    x = y = phi = 0.0
    for th, length in zip(theta, lengths, strict=True):
        phi += th
        x += length * np.cos(phi)
        y += length * np.sin(phi)
    return np.array([x, y])


def test_reward_and_success_match_numpy(rng):
    lengths = rng.uniform(0.05, 0.2, 6)
    task = make_planar_arm(n_links=6, link_lengths=lengths, tolerance=0.02)
    thetas = rng.normal(0, 0.5, (7, 6)).astype(np.float32)
    tau = np.array([0.3, 0.2], np.float32)
    reward, info = task.rollout_reward(jnp.asarray(thetas), jnp.asarray(tau))
    hands = np.array([numpy_hand(t, lengths) for t in thetas])
    dist = np.linalg.norm(hands - tau, axis=1)
    np.testing.assert_allclose(reward, -(dist**2), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(info.error, dist, rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(info.success, dist <= 0.02)
    assert task.reward_threshold == pytest.approx(-0.02**2)


def test_defaults_and_joint_positions():
    task = make_planar_arm()
    assert task.num_params == 10 and task.task_dim == 2
    xy = np.asarray(joint_positions(task.theta_home, jnp.full(10, 0.1)))
    assert xy.shape == (11, 2)
    np.testing.assert_allclose(xy[0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(np.diff(xy, axis=0), axis=1), 0.1, rtol=1e-5)
    np.testing.assert_allclose(xy[-1], numpy_hand(np.full(10, 0.15), np.full(10, 0.1)), rtol=1e-5)


def test_non_finite_posture_is_worst_reward():
    task = make_planar_arm()
    thetas = jnp.stack([jnp.full(10, jnp.nan), jnp.zeros(10)])
    reward, info = task.rollout_reward(thetas, jnp.array([0.5, 0.1]))
    assert reward[0] == -jnp.inf and np.isfinite(reward[1])
    assert not bool(info.success[0])


@pytest.mark.parametrize("kwargs,match", [
    ({"n_links": 0}, "n_links"),
    ({"link_lengths": [0.1, 0.2]}, "link_lengths"),
    ({"target_low": (0.5, 0.0), "target_high": (0.4, 0.3)}, "target bounds"),
    ({"tolerance": 0.0}, "tolerance"),
    ({"sigma0": float("nan")}, "sigma0"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make_planar_arm(**kwargs)


def test_wrong_shapes_raise():
    task = make_planar_arm()
    with pytest.raises(ValueError, match="thetas"):
        task.rollout_reward(jnp.zeros((3, 9)), jnp.zeros(2))
    with pytest.raises(ValueError, match="tau"):
        task.rollout_reward(jnp.zeros((3, 10)), jnp.zeros(3))
