"""DMP against a plain NumPy reference of the same equations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps.dmp import DMPConfig, make_dmp


def numpy_dmp(cfg: DMPConfig, theta, y0, goal):
    """Loop-by-loop NumPy DMP (float64), written from the equations in jaxps/dmp.py."""
    d, k, n = cfg.n_dof, cfg.n_kernels, cfg.n_steps
    w = np.asarray(theta[: k * d], np.float64).reshape(d, k)
    g = np.asarray(goal, np.float64) + (np.asarray(theta[k * d:]) if cfg.learn_goal else 0.0)
    n_move = max(1, int(round(cfg.move_fraction * n)))
    dt, tau = cfg.duration / n, cfg.duration
    centers = np.linspace(0, 1, k) if k > 1 else np.array([0.5])
    sigma = cfg.width * (1.0 / (k - 1) if k > 1 else 1.0)
    x = 1.0
    y, z = np.asarray(y0, np.float64).copy(), np.zeros(d)
    pos, vel, acc = [], [], []
    for t in range(1, n + 1):
        if cfg.canonical == "linear":
            a = 1.0 / n_move
            x = x - a if x >= a - 1e-12 else 0.0  # Eq. (3.1)
            gate = x
        else:
            x = np.exp(-cfg.alpha_x * t / n_move)
            x_end = np.exp(-cfg.alpha_x)
            gate = max(x - x_end, 0.0) / (1 - x_end)
        s = min(t / n_move, 1.0)
        psi = np.exp(-((s - centers) ** 2) / (2 * sigma**2))
        f = gate * (w @ psi) / psi.sum()
        zdot = (cfg.alpha_z * (cfg.beta_z * (g - y) - z) + cfg.alpha_z * cfg.beta_z * f) / tau
        z = z + dt * zdot
        y = y + dt * z / tau
        pos.append(y.copy())
        vel.append(z / tau)
        acc.append(zdot / tau)
    return np.array(pos), np.array(vel), np.array(acc)


@pytest.mark.parametrize("canonical", ["linear", "exponential"])
@pytest.mark.parametrize("learn_goal", [False, True])
def test_dmp_matches_numpy_reference(canonical, learn_goal, rng):
    cfg = DMPConfig(n_dof=3, n_kernels=5, n_steps=120, canonical=canonical,
                    learn_goal=learn_goal)
    dmp = make_dmp(cfg)
    theta = rng.normal(0, 0.3, dmp.num_params).astype(np.float32)
    y0 = rng.normal(0, 1, 3).astype(np.float32)
    goal = rng.normal(0, 1, 3).astype(np.float32)
    traj = jax.jit(dmp.rollout)(jnp.asarray(theta), jnp.asarray(y0), jnp.asarray(goal))
    ref = numpy_dmp(cfg, theta, y0, goal)
    for got, want in zip(traj, ref, strict=True):
        assert got.shape == (120, 3)
        rel = np.max(np.abs(np.asarray(got) - want)) / np.max(np.abs(want))
        assert rel <= 1e-5, rel


@pytest.mark.parametrize("canonical", ["linear", "exponential"])
def test_dmp_converges_to_goal_for_random_weights(canonical, rng):
    cfg = DMPConfig(n_dof=4, n_kernels=6, n_steps=200, canonical=canonical, learn_goal=True)
    dmp = make_dmp(cfg)
    thetas = jnp.asarray(rng.normal(0, 1.0, (16, dmp.num_params)), jnp.float32)
    y0 = jnp.zeros(4)
    goal = jnp.asarray([0.5, -0.3, 1.0, 0.0])
    traj = jax.vmap(lambda th: dmp.rollout(th, y0, goal))(thetas)
    final_goal = goal + thetas[:, -4:]
    assert np.max(np.abs(traj.pos[:, -1] - final_goal)) < 5e-3
    assert np.max(np.abs(traj.vel[:, -1])) < 0.1
    # the forcing term is exactly zero once the movement phase is over
    forcing = jax.vmap(dmp.forcing)(thetas)
    n_move = int(round(cfg.move_fraction * cfg.n_steps))
    assert np.all(forcing[:, n_move - 1:] == 0.0)
    assert np.any(forcing[:, : n_move // 2] != 0.0)


def test_linear_canonical_system_shape():
    cfg = DMPConfig(n_dof=1, n_kernels=4, n_steps=100, move_fraction=0.5)
    x = np.asarray(make_dmp(cfg).phase())
    assert x.shape == (100,)
    steps = np.diff(x[:50])
    np.testing.assert_allclose(steps, -1 / 50, atol=1e-7)  # constant decrement, Eq. (3.1)
    assert np.all(x[49:] == 0.0)  # reaches zero at the end of the movement and stays there
    assert np.isclose(x[0], 1 - 1 / 50)
    expo = np.asarray(make_dmp(cfg._replace(canonical="exponential")).phase())
    assert np.all(np.diff(expo) < 0) and np.all(np.diff(np.log(expo)) < 0)


def test_population_vmap_equals_loop(rng):
    dmp = make_dmp(DMPConfig(n_dof=2, n_kernels=3, n_steps=50))
    thetas = jnp.asarray(rng.normal(size=(5, dmp.num_params)), jnp.float32)
    y0, goal = jnp.zeros(2), jnp.ones(2)
    batched = jax.vmap(lambda th: dmp.rollout(th, y0, goal).pos)(thetas)
    for i in range(5):
        np.testing.assert_allclose(batched[i], dmp.rollout(thetas[i], y0, goal).pos, atol=1e-6)


@pytest.mark.parametrize("field,value", [("n_dof", 0), ("n_kernels", -1), ("n_steps", 0),
                                         ("n_dof", 2.5), ("canonical", "cubic"),
                                         ("move_fraction", 0.0), ("duration", float("nan"))])
def test_bad_config_names_the_argument(field, value):
    cfg = DMPConfig(n_dof=2, n_kernels=3, n_steps=10)._replace(**{field: value})
    with pytest.raises((ValueError, TypeError), match=field):
        make_dmp(cfg)


def test_wrong_theta_shape_raises():
    dmp = make_dmp(DMPConfig(n_dof=2, n_kernels=3, n_steps=10))
    with pytest.raises(ValueError, match="theta"):
        dmp.rollout(jnp.zeros(5), jnp.zeros(2), jnp.zeros(2))
