"""ELM / OS-ELM against NumPy: Eq. (3.2) and batch ridge regression."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps.elm import make_elm, readout_norm

LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 2.0])


def numpy_features(w_inp, b, tau):
    tau_hat = 2 * (tau - LOW) / (HIGH - LOW) - 1
    return 1 / (1 + np.exp(-(tau_hat @ w_inp.T + b)))


def numpy_ridge(h, y, gamma):
    return np.linalg.solve(h.T @ h + gamma * np.eye(h.shape[1]), h.T @ y).T


def sequential(elm, state, taus, ys, forgetting=1.0):
    def body(s, xy):
        return elm.update(s, xy[0], xy[1], forgetting), None

    return jax.lax.scan(body, state, (taus, ys))[0]


def test_predict_is_eq_3_2(key, rng):
    elm = make_elm(LOW, HIGH, n_hidden=7, n_out=3)
    state = elm.init(key, 1e-3)._replace(w_out=jnp.asarray(rng.normal(size=(3, 7)), jnp.float32))
    tau = np.array([0.3, 1.5])
    h = numpy_features(np.asarray(state.w_inp), np.asarray(state.b), tau)
    want = np.asarray(state.w_out) @ h
    np.testing.assert_allclose(elm.predict(state, jnp.asarray(tau, jnp.float32)), want, rtol=1e-5)
    assert np.isclose(readout_norm(state), np.linalg.norm(np.asarray(state.w_out)))


@pytest.mark.parametrize("gamma", [1e-1, 1e-3])
def test_os_elm_equals_batch_ridge_after_k_updates(key, rng, gamma):
    elm = make_elm(LOW, HIGH, n_hidden=12, n_out=4)
    state0 = elm.init(key, gamma)
    taus = rng.uniform(LOW, HIGH, (25, 2)).astype(np.float32)
    ys = rng.normal(size=(25, 4)).astype(np.float32)
    h = numpy_features(np.asarray(state0.w_inp, np.float64), np.asarray(state0.b, np.float64),
                       taus.astype(np.float64))
    for k in (1, 5, 25):
        state = jax.jit(lambda s, t, y: sequential(elm, s, t, y))(state0, taus[:k], ys[:k])
        want = numpy_ridge(h[:k], ys[:k], gamma)
        # float32 RLS vs float64 ridge: relative to the size of the solution
        scale = max(1.0, np.max(np.abs(want)))
        err = np.max(np.abs(np.asarray(state.w_out) - want)) / scale
        assert err < 2e-3, (k, err)
        assert int(state.n_updates) == k
        batch = elm.fit(state0, jnp.asarray(taus[:k]), jnp.asarray(ys[:k]), gamma)
        assert np.max(np.abs(np.asarray(batch.w_out) - want)) / scale < 2e-3
        np.testing.assert_allclose(state.p, np.linalg.inv(h[:k].T @ h[:k] + gamma * np.eye(12)),
                                   rtol=5e-3, atol=5e-3 / gamma * 1e-3)


def test_forgetting_equals_weighted_ridge(key, rng):
    lam, gamma, n = 0.9, 1e-2, 15
    elm = make_elm(LOW, HIGH, n_hidden=6, n_out=2)
    state0 = elm.init(key, gamma)
    taus = rng.uniform(LOW, HIGH, (n, 2)).astype(np.float32)
    ys = rng.normal(size=(n, 2)).astype(np.float32)
    state = sequential(elm, state0, jnp.asarray(taus), jnp.asarray(ys), lam)
    h = numpy_features(np.asarray(state0.w_inp, np.float64), np.asarray(state0.b, np.float64),
                       taus.astype(np.float64))
    weights = lam ** np.arange(n - 1, -1, -1)  # sample i weighted lam^(n-1-i)
    a = (h * weights[:, None]).T @ h + lam**n * gamma * np.eye(6)
    want = np.linalg.solve(a, (h * weights[:, None]).T @ ys).T
    np.testing.assert_allclose(state.w_out, want, rtol=2e-3, atol=2e-3)


def test_bad_inputs_name_the_argument(key):
    with pytest.raises(ValueError, match="task bounds"):
        make_elm([1.0, 0.0], [0.0, 1.0], 5, 2)
    with pytest.raises(ValueError, match="task bounds"):
        make_elm([0.0], [1.0, 2.0], 5, 2)
    with pytest.raises(ValueError, match="n_hidden"):
        make_elm(LOW, HIGH, 0, 2)
    with pytest.raises(TypeError, match="n_out"):
        make_elm(LOW, HIGH, 5, 2.0)
    elm = make_elm(LOW, HIGH, 5, 2)
    with pytest.raises(ValueError, match="gamma"):
        elm.init(key, -1.0)
    state = elm.init(key, 1.0)
    with pytest.raises(ValueError, match="tau"):
        elm.predict(state, jnp.zeros(3))
    with pytest.raises(ValueError, match="target y"):
        elm.update(state, jnp.zeros(2), jnp.zeros(3))
