"""Active task choice: K = 1 is the uniform learner bit for bit; K > 1 trains on the
candidate of the highest uncertainty hᵀPh, recomputed here in NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS, TASK

import jaxps
from jaxps.active import choose_task, sample_candidates


def numpy_uncertainty(state, tau):
    """hᵀPh of the ELM state, h = σ(W_inp τ̂ + b), τ̂ scaled to [-1, 1] by the task box."""
    low, high = np.asarray(TASK.task_low, np.float64), np.asarray(TASK.task_high, np.float64)
    tau_hat = 2 * (np.asarray(tau, np.float64) - low) / (high - low) - 1
    h = 1 / (1 + np.exp(-(np.asarray(state.w_inp, np.float64) @ tau_hat
                          + np.asarray(state.b, np.float64))))
    return h @ np.asarray(state.p, np.float64) @ h


def assert_same_records(a, b):
    for field, x, y in zip(a._fields, a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)


@pytest.mark.slow
def test_one_candidate_is_the_uniform_learner_bit_for_bit(key):
    run = jax.jit(lambda k: jaxps.run_active(LEARNER, k, PARAMS, 1))
    state, records = run(key)
    state_u, records_u = jax.jit(lambda k: LEARNER.run(k, PARAMS))(key)
    assert_same_records(records, records_u)
    np.testing.assert_array_equal(jax.random.key_data(state.key), jax.random.key_data(state_u.key))
    jax.tree.map(np.testing.assert_array_equal, state._replace(key=None),
                 state_u._replace(key=None))


@pytest.mark.slow
def test_the_chosen_task_is_the_most_uncertain_candidate(key):
    candidates, eval_taus = sample_candidates(LEARNER, key, 5)
    assert candidates.shape == (LEARNER.config.n_train_tasks, 5, 2)
    state = LEARNER.init(jax.random.key(1), PARAMS)
    step = jax.jit(lambda st, c: jaxps.run_active_tasks(LEARNER, st, c[None], eval_taus,
                                                          PARAMS))
    for cands in candidates:
        u = [numpy_uncertainty(state.ps, c) for c in np.asarray(cands)]
        new_state, record = step(state, cands)
        np.testing.assert_array_equal(record.tau[0], cands[int(np.argmax(u))])
        np.testing.assert_array_equal(choose_task(LEARNER, state, cands), record.tau[0])
        state = new_state
    assert int(state.n_consolidated) > 0  # the choice was tested on a skill that learned


def test_a_nan_uncertainty_is_never_chosen():
    class Fake:
        class skill:  # noqa: N801
            uncertainty = staticmethod(lambda ps, tau: jnp.where(tau[0] > 0.5, jnp.nan, tau[0]))

    state = LEARNER.init(jax.random.key(0), PARAMS)
    cands = jnp.array([[0.9, 0.0], [0.2, 0.0], [0.4, 0.0]])
    np.testing.assert_array_equal(choose_task(Fake, state, cands), cands[2])


def test_run_active_rejects_bad_input(key):
    with pytest.raises(ValueError, match="n_candidates"):
        jaxps.run_active(LEARNER, key, PARAMS, 0)
    with pytest.raises(TypeError, match="takes a Learner"):
        jaxps.run_active(TASK, key, PARAMS, 2)
    state = LEARNER.init(key, PARAMS)
    with pytest.raises(ValueError, match=r"shape \(n, K, 2\)"):
        jaxps.run_active_tasks(LEARNER, state, jnp.zeros((3, 2)), jnp.zeros((4, 2)), PARAMS)
