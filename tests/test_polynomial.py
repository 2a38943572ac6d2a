"""The polynomial and the local (locally weighted) skills against plain NumPy: the batch ridge
solution and φᵀ(ΦᵀΦ + γI)⁻¹φ after RLS updates; the weighted fit at each query."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import make_task, skills
from jaxps.skills.polynomial import monomials

LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
TASK = make_task("plane", LOW, HIGH, np.zeros(3), -1e-4, 0.1,
                 reward=lambda theta, tau: -jnp.sum((theta - jnp.r_[tau, 0.0]) ** 2))


def numpy_monomials(taus, degree):
    """Φ (n, P): 1, t₁, t₂ (, t₁², t₁t₂, t₂²) of τ scaled to [-1, 1]."""
    t = 2 * (np.atleast_2d(np.asarray(taus, np.float64)) - LOW) / (HIGH - LOW) - 1
    cols = [np.ones(len(t)), t[:, 0], t[:, 1]]
    if degree == 2:
        cols += [t[:, 0] ** 2, t[:, 0] * t[:, 1], t[:, 1] ** 2]
    return np.stack(cols, axis=1)


def consolidated(skill, taus, offsets, params=None):
    """The skill after updates with the pairs in order (one scan)."""
    params = skill.default_params if params is None else params

    def step(state, pair):
        return skill.update(state, *pair, params), None

    pairs = (jnp.asarray(taus, jnp.float32), jnp.asarray(offsets, jnp.float32))
    state = skill.init(jax.random.key(0), params)
    return jax.jit(lambda s, p: jax.lax.scan(step, s, p)[0])(state, pairs)


def pairs(rng, n):
    taus = rng.uniform(LOW, HIGH, (n, 2))
    return taus, rng.normal(size=(n, 3))


def test_monomials_in_order_of_degree():
    assert monomials(2, 2) == [(), (0,), (1,), (0, 0), (0, 1), (1, 1)]
    assert len(monomials(3, 3)) == 20  # C(3 + 3, 3)


@pytest.mark.parametrize("degree, ridge", [(1, 1e-5), (2, 1e-3), (2, 1.0)])
def test_polynomial_skill_is_the_batch_ridge_solution(rng, degree, ridge):
    skill = skills.make("polynomial", TASK, degree=degree, ridge=ridge)
    taus, ys = pairs(rng, 25)
    state = consolidated(skill, taus, ys)
    phi = numpy_monomials(taus, degree)
    inv = np.linalg.inv(phi.T @ phi + ridge * np.eye(phi.shape[1]))
    w = (inv @ phi.T @ ys).T
    for tau in rng.uniform(LOW, HIGH, (5, 2)):
        q = numpy_monomials(tau, degree)[0]
        np.testing.assert_allclose(skill.predict(state, jnp.asarray(tau, jnp.float32)), w @ q,
                                   rtol=2e-3, atol=2e-3)
        np.testing.assert_allclose(skill.uncertainty(state, jnp.asarray(tau, jnp.float32)),
                                   q @ inv @ q, rtol=2e-3)
    assert int(skill.count(state, jnp.zeros(2))) == 25


def test_degree_one_recovers_an_affine_map_and_degree_two_a_quadratic(rng):
    taus = rng.uniform(LOW, HIGH, (30, 2))
    affine = taus @ np.array([[1.0, -2.0, 0.5], [0.3, 0.0, 1.0]]) + np.array([0.1, 0.2, -0.3])
    quadratic = np.stack([taus[:, 0] ** 2, taus[:, 0] * taus[:, 1], taus[:, 1]], axis=1)
    new = rng.uniform(LOW, HIGH, (10, 2))
    for degree, ys, exact in ((1, affine, lambda t: t @ np.array(
            [[1.0, -2.0, 0.5], [0.3, 0.0, 1.0]]) + np.array([0.1, 0.2, -0.3])),
            (2, quadratic, lambda t: np.stack([t[:, 0] ** 2, t[:, 0] * t[:, 1], t[:, 1]], 1))):
        skill = skills.make("polynomial", TASK, degree=degree, ridge=1e-6)
        state = consolidated(skill, taus, ys)
        got = jax.vmap(lambda t, s=state, k=skill: k.predict(s, t))(jnp.asarray(new, jnp.float32))
        np.testing.assert_allclose(got, exact(new), atol=5e-3)
    linear = skills.make("polynomial", TASK, degree=1, ridge=1e-6)
    state = consolidated(linear, taus, quadratic)
    miss = np.asarray(jax.vmap(lambda t: linear.predict(state, t))(jnp.asarray(new, jnp.float32)))
    assert np.abs(miss - exact(new)).max() > 0.05  # degree 1 cannot fit the curvature


def test_polynomial_skill_rejects_bad_settings():
    with pytest.raises(ValueError, match="degree"):
        skills.make("polynomial", TASK, degree=0)
    with pytest.raises(ValueError, match="dtype"):
        skills.make("polynomial", TASK, dtype="float16")
    with pytest.raises(ValueError, match="monomials"):
        skills.make("polynomial", TASK, degree=100)
    with pytest.raises(ValueError, match="ridge must be in"):
        skills.make("polynomial", TASK, ridge=0.0)
    with pytest.raises(ValueError, match="forgetting must be in"):
        skills.make("polynomial", TASK, forgetting=2.0)


@pytest.mark.parametrize("name", ["polynomial", "local"])
def test_an_offset_of_the_wrong_shape_is_refused_by_name(name):
    skill = skills.make(name, TASK)
    state = skill.init(jax.random.key(0), skill.default_params)
    for bad in (jnp.ones(1), jnp.ones(4), jnp.ones((3, 1))):
        with pytest.raises(ValueError, match=r"offset must have shape \(3,\)"):
            skill.update(state, jnp.zeros(2), bad, skill.default_params)


def numpy_loess(taus, ys, query, degree, bandwidth, ridge):
    """(PS(τ) (F,), u(τ)) of the weighted ridge fit at ``query``."""
    scale = lambda t: 2 * (np.asarray(t, np.float64) - LOW) / (HIGH - LOW) - 1  # noqa: E731
    w = np.exp(-np.sum((scale(taus) - scale(query)) ** 2, axis=1) / (2 * bandwidth**2))
    phi, q = numpy_monomials(taus, degree), numpy_monomials(query, degree)[0]
    a = phi.T @ (w[:, None] * phi) + ridge * np.eye(phi.shape[1])
    return q @ np.linalg.solve(a, phi.T @ (w[:, None] * ys)), q @ np.linalg.solve(a, q)


@pytest.mark.parametrize("degree, bandwidth", [(1, 0.3), (1, 2.0), (2, 0.5)])
def test_local_skill_is_numpys_weighted_fit(rng, degree, bandwidth):
    skill = skills.make("local", TASK, degree=degree, bandwidth=bandwidth, ridge=1e-3)
    taus, ys = pairs(rng, 40)
    state = consolidated(skill, taus, ys)
    for tau in rng.uniform(LOW, HIGH, (5, 2)):
        want, u = numpy_loess(taus, ys, tau, degree, bandwidth, 1e-3)
        t = jnp.asarray(tau, jnp.float32)
        np.testing.assert_allclose(skill.predict(state, t), want, rtol=2e-3, atol=2e-3)
        np.testing.assert_allclose(skill.uncertainty(state, t), u, rtol=2e-3)


def test_local_skill_forgets_the_oldest_pairs_when_full(rng):
    skill = skills.make("local", TASK, bandwidth=0.5, capacity=10)
    taus, ys = pairs(rng, 15)
    state = consolidated(skill, taus, ys)
    query = rng.uniform(LOW, HIGH, 2)
    want, _ = numpy_loess(taus[5:], ys[5:], query, 1, 0.5, 1e-3)
    np.testing.assert_allclose(skill.predict(state, jnp.asarray(query, jnp.float32)), want,
                               rtol=2e-3, atol=2e-3)
    assert int(skill.count(state, jnp.zeros(2))) == 10


def test_an_empty_local_skill_predicts_home_and_knows_nothing():
    skill = skills.make("local", TASK, ridge=1e-2)
    state = skill.init(jax.random.key(0), skill.default_params)
    tau = jnp.array([0.0, 1.0])  # the box's centre: φ = (1, 0, 0)
    np.testing.assert_allclose(skill.predict(state, tau), np.zeros(3))
    np.testing.assert_allclose(skill.uncertainty(state, tau), 1 / 1e-2, rtol=1e-5)
    with pytest.raises(ValueError, match="bandwidth"):
        skills.make("local", TASK, bandwidth=0.0)
    with pytest.raises(ValueError, match="capacity"):
        skills.make("local", TASK, capacity=0)
    with pytest.raises(ValueError, match="bandwidth must be >= "):
        skills.make("local", TASK, bandwidth=1e-21)  # 2h² would be 0 in float32


@pytest.mark.parametrize("base, config", [("polynomial", {}), ("local", {"capacity": 10})])
def test_a_tiled_skill_takes_polynomial_and_local_cells(base, config):
    tiled = skills.make("tiled", TASK, cells=[2, 1], base=base, **config)
    state = consolidated(tiled, [[0.5, 1.0]], [[1.0, 1.0, 1.0]])
    assert int(tiled.count(state, jnp.array([0.5, 1.0]))) == 1
    assert int(tiled.count(state, jnp.array([-0.5, 1.0]))) == 0
    assert float(jnp.abs(tiled.predict(state, jnp.array([-0.5, 1.0]))).max()) == 0.0
