"""The GCV ridge ELM against plain NumPy: ridge solves by the normal equations for every γ
of the grid, GCV from the hat matrix's trace, the uncertainty hᵀ(HᵀH + γI)⁻¹h."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import make_task, skills
from jaxps.skills.gcv import ridge_grid

LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
TASK = make_task("plane", LOW, HIGH, np.zeros(3), -1e-4, 0.1,
                 reward=lambda theta, tau: -jnp.sum((theta - jnp.r_[tau, 0.0]) ** 2))


def numpy_features(state, taus):
    tau_hat = 2 * (np.asarray(taus, np.float64) - LOW) / (HIGH - LOW) - 1
    w, b = np.asarray(state.w_inp, np.float64), np.asarray(state.b, np.float64)
    return 1 / (1 + np.exp(-(tau_hat @ w.T + b)))


def numpy_gcv_fit(h, y, ridges):
    """(W_out (F, N_H), γ) by GCV(γ) = n‖Y − H W(γ)ᵀ‖² / (n − tr S(γ))², S = H(HᵀH+γI)⁻¹Hᵀ."""
    n, n_hidden = h.shape
    scores, fits = [], []
    for g in ridges:
        inv = np.linalg.inv(h.T @ h + g * np.eye(n_hidden))
        w = (inv @ h.T @ y).T
        dof = np.trace(h @ inv @ h.T)
        rss = np.sum((y - h @ w.T) ** 2)
        scores.append(n * rss / (n - dof) ** 2 if n > dof else np.inf)
        fits.append(w)
    best = int(np.argmin(scores))
    return fits[best], ridges[best]


def consolidated(skill, key, taus, offsets):
    """The skill after updates with the pairs in order (one scan)."""
    def step(state, pair):
        return skill.update(state, *pair, None), None

    pairs = (jnp.asarray(taus, jnp.float32), jnp.asarray(offsets, jnp.float32))
    return jax.jit(lambda s, p: jax.lax.scan(step, s, p)[0])(
        skill.init(key, skill.default_params), pairs)


@pytest.mark.parametrize("n_pairs, noise", [(5, 0.0), (12, 0.0), (40, 0.05), (40, 0.5)])
def test_gcv_readout_is_numpys(key, rng, n_pairs, noise):
    """Also with fewer pairs than features (H of rank n < N_H = 8)."""
    skill = skills.make("gcv", TASK, n_hidden=8, capacity=50, min_ridge=1e-6, max_ridge=10.0,
                        n_ridges=15, uncertainty_ridge=1e-3)
    taus = LOW + rng.uniform(size=(n_pairs, 2)) * (HIGH - LOW)
    smooth = np.stack([np.sin(taus[:, 0]), taus[:, 1] ** 2, taus[:, 0] * taus[:, 1]], 1)
    y = (smooth + noise * rng.normal(size=smooth.shape)).astype(np.float32)
    state = consolidated(skill, key, taus, y)
    h = numpy_features(state, np.asarray(taus, np.float32))
    w, ridge = numpy_gcv_fit(h, y.astype(np.float64), ridge_grid(1e-6, 10.0, 15))
    assert float(state.ridge) == pytest.approx(ridge, rel=1e-5)
    np.testing.assert_allclose(state.w_out, w, rtol=2e-3, atol=2e-3 * np.abs(w).max())
    probe = LOW + rng.uniform(size=(10, 2)) * (HIGH - LOW)
    hp = numpy_features(state, probe)
    inv = np.linalg.inv(h.T @ h + 1e-3 * np.eye(8))  # at uncertainty_ridge
    for tau, hv in zip(probe, hp, strict=True):
        tau = jnp.asarray(tau, jnp.float32)
        np.testing.assert_allclose(skill.predict(state, tau), w @ hv, rtol=2e-3,
                                   atol=2e-3 * np.abs(w @ hv).max())
        np.testing.assert_allclose(skill.uncertainty(state, tau), hv @ inv @ hv, rtol=2e-3)
    assert int(skill.count(state, tau)) == n_pairs


def test_gcv_picks_a_small_ridge_for_clean_labels_and_a_large_one_for_noise(key, rng):
    skill = skills.make("gcv", TASK, n_hidden=20, capacity=100)
    taus = LOW + rng.uniform(size=(80, 2)) * (HIGH - LOW)
    smooth = np.stack([np.sin(taus[:, 0]), taus[:, 1] ** 2, taus[:, 0] * taus[:, 1]], 1)
    chosen = []
    for noise in (0.0, 1.0):
        y = smooth + noise * rng.normal(size=smooth.shape)
        state = consolidated(skill, key, taus, y)
        chosen.append(float(state.ridge))
    assert chosen[0] < 1e-4 < chosen[1]


def test_a_full_memory_overwrites_its_oldest_pair(key):
    skill = skills.make("gcv", TASK, n_hidden=2, capacity=3)
    empty = skill.init(key, None)
    assert float(jnp.abs(skill.predict(empty, jnp.zeros(2))).max()) == 0.0  # home
    state = consolidated(skill, key, 0.1 * np.arange(5)[:, None] * np.ones(2),
                         np.arange(5.0)[:, None] * np.ones(3))
    np.testing.assert_allclose(np.sort(state.offsets[:, 0]), [2.0, 3.0, 4.0])
    assert int(state.count) == 5 and int(skill.count(state, jnp.zeros(2))) == 3
    last_three = consolidated(skill, key, 0.1 * np.arange(2, 5)[:, None] * np.ones(2),
                              np.arange(2.0, 5.0)[:, None] * np.ones(3))
    np.testing.assert_allclose(state.w_out, last_three.w_out, rtol=1e-4, atol=1e-5)


def test_gcv_rejects_bad_settings():
    with pytest.raises(ValueError, match="capacity must be >= n_hidden"):
        skills.make("gcv", TASK, n_hidden=20, capacity=10)
    with pytest.raises(ValueError, match="min_ridge must be <= max_ridge"):
        skills.make("gcv", TASK, min_ridge=1.0, max_ridge=1e-3)
    with pytest.raises(ValueError, match="min_ridge"):
        skills.make("gcv", TASK, min_ridge=0.0)


def test_a_tiled_skill_takes_gcv_cells(key):
    tiled = skills.make("tiled", TASK, cells=[2, 1], base="gcv", n_hidden=4, capacity=10)
    state = consolidated(tiled, key, [[0.5, 1.0]], [[1.0, 1.0, 1.0]])
    assert int(tiled.count(state, jnp.array([0.5, 1.0]))) == 1
    assert int(tiled.count(state, jnp.array([-0.5, 1.0]))) == 0
