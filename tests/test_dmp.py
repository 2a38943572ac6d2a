"""DMP against the continuous transformation system solved by scipy (solve_ivp)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

from jaxps.dmp import DMPConfig, make_dmp


def numpy_forcing(cfg: DMPConfig, w, t):
    """Continuous forcing f(t) (len(t), D) from the equations in jaxps/dmp.py (float64)."""
    d, k, n = cfg.n_dof, cfg.n_kernels, cfg.n_steps
    t_move = max(1, int(round(cfg.move_fraction * n))) * cfg.duration / n
    t = np.atleast_1d(np.asarray(t, np.float64))
    s = np.minimum(t / t_move, 1.0)
    if cfg.canonical == "linear":
        gate = np.maximum(1.0 - t / t_move, 0.0)
    else:
        x_end = np.exp(-cfg.alpha_x)
        gate = np.maximum(np.exp(-cfg.alpha_x * t / t_move) - x_end, 0.0) / (1 - x_end)
    centers = np.linspace(0, 1, k) if k > 1 else np.array([0.5])
    sigma = cfg.width * (1.0 / (k - 1) if k > 1 else 1.0)
    psi = np.exp(-((s[:, None] - centers[None, :]) ** 2) / (2 * sigma**2))
    return gate[:, None] * (psi / psi.sum(axis=1, keepdims=True)) @ w.reshape(d, k).T


def ode_dmp(cfg: DMPConfig, theta, y0, goal, forcing_fn, t_eval=None):
    """The transformation system solved by solve_ivp (rtol 1e-10) at steps 1..T (or at
    the times ``t_eval`` [s])."""
    d, k, n = cfg.n_dof, cfg.n_kernels, cfg.n_steps
    theta = np.asarray(theta, np.float64)
    g = np.asarray(goal, np.float64) + (theta[k * d:] if cfg.learn_goal else 0.0)
    a, b, tau = cfg.alpha_z, cfg.beta_z, cfg.duration
    w = theta[: k * d]

    def rhs(t, state):
        y, z = state[:d], state[d:]
        f = forcing_fn(w, t)[0]
        return np.concatenate([z / tau, (a * (b * (g - y) - z) + a * b * f) / tau])

    t_eval = np.arange(1, n + 1) * cfg.duration / n if t_eval is None else t_eval
    t_move = max(1, int(round(cfg.move_fraction * n))) * cfg.duration / n
    sol = scipy.integrate.solve_ivp(rhs, (0.0, cfg.duration), np.r_[y0, np.zeros(d)],
                                    t_eval=t_eval, rtol=1e-10, atol=1e-12, method="DOP853",
                                    max_step=min(cfg.duration / n, t_move / 4))
    y, z = sol.y[:d].T, sol.y[d:].T
    u = g + forcing_fn(w, t_eval)
    return y, z / tau, (a * b * (u - y) - a * z) / tau**2


def held_forcing(cfg: DMPConfig):
    """The forcing as the integrator sees it: linear between the steps 0..T."""
    t_grid = np.arange(cfg.n_steps + 1) * cfg.duration / cfg.n_steps

    def fn(w, t):
        values = numpy_forcing(cfg, w, t_grid)
        t = np.atleast_1d(t)
        return np.stack([np.interp(t, t_grid, values[:, j]) for j in range(cfg.n_dof)], 1)

    return fn


def amplitude_error(got, want):
    """max_t |got - want| over the movement's amplitude, worst DOF."""
    return np.max(np.max(np.abs(got - want), 0) / np.ptp(want, axis=0))


def _random_problem(cfg, rng):
    dmp = make_dmp(cfg)
    theta = rng.normal(0, 0.3, dmp.num_params).astype(np.float32)
    y0 = rng.normal(0, 1, cfg.n_dof).astype(np.float32)
    goal = rng.normal(0, 1, cfg.n_dof).astype(np.float32)
    traj = jax.jit(dmp.rollout)(jnp.asarray(theta), jnp.asarray(y0), jnp.asarray(goal))
    return dmp, theta, y0, goal, traj


@pytest.mark.parametrize("canonical", ["linear", "exponential"])
@pytest.mark.parametrize("learn_goal", [False, True])
def test_dmp_is_exact_for_a_forcing_linear_between_steps(canonical, learn_goal, rng):
    """The discretization is exact: solve_ivp on the held forcing gives the same states."""
    cfg = DMPConfig(n_dof=3, n_kernels=5, n_steps=60, canonical=canonical,
                    learn_goal=learn_goal)
    _, theta, y0, goal, traj = _random_problem(cfg, rng)
    ref = ode_dmp(cfg, theta, y0, goal, held_forcing(cfg))
    for got, want in zip(traj, ref, strict=True):
        assert got.shape == (60, 3)
        rel = np.max(np.abs(np.asarray(got) - want)) / np.max(np.abs(want))
        assert rel <= 2e-5, rel


@pytest.mark.parametrize("canonical", ["linear", "exponential"])
def test_dmp_is_within_one_percent_of_the_continuous_dmp_at_t60(canonical, rng):
    """Against the ODE with the continuous forcing: error in % of the amplitude, T = 60."""
    cfg = DMPConfig(n_dof=3, n_kernels=5, n_steps=60, canonical=canonical)
    errors = []
    for _ in range(3):
        _, theta, y0, goal, traj = _random_problem(cfg, rng)
        want = ode_dmp(cfg, theta, y0, goal, lambda w, t: numpy_forcing(cfg, w, t))[0]
        errors.append(amplitude_error(np.asarray(traj.pos), want))
    assert max(errors) < 0.01, errors
    # the forcing's sampling error falls at second order: halving dt quarters it
    fine = cfg._replace(n_steps=120)
    _, theta, y0, goal, traj = _random_problem(fine, rng)
    want = ode_dmp(fine, theta, y0, goal, lambda w, t: numpy_forcing(fine, w, t))[0]
    coarse = make_dmp(cfg).rollout(jnp.asarray(theta), jnp.asarray(y0), jnp.asarray(goal))
    err_coarse = amplitude_error(np.asarray(coarse.pos), want[1::2])
    err_fine = amplitude_error(np.asarray(traj.pos), want)
    assert err_fine < err_coarse / 3, (err_coarse, err_fine)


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
