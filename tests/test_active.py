"""Active task choice: K = 1 is the uniform learner bit for bit; K > 1 trains on the
candidate of the highest score: the uncertainty hᵀPh, or the variance reduction
Σ_j (h_jᵀPh_k)²/(λ + h_kᵀPh_k) (the RLS update's), both recomputed here in NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS, TASK

import jaxps
from jaxps import make_learner, make_params
from jaxps.active import choose_task, sample_candidates, variance_reduction
from jaxps.skills import local_skill, tiled_skill


def numpy_features(state, tau):
    """h = σ(W_inp τ̂ + b) of the ELM state, τ̂ scaled to [-1, 1] by the task box."""
    low, high = np.asarray(TASK.task_low, np.float64), np.asarray(TASK.task_high, np.float64)
    tau_hat = 2 * (np.asarray(tau, np.float64) - low) / (high - low) - 1
    return 1 / (1 + np.exp(-(np.asarray(state.w_inp, np.float64) @ tau_hat
                             + np.asarray(state.b, np.float64))))


def numpy_uncertainty(state, tau):
    """hᵀPh of the ELM state."""
    h = numpy_features(state, tau)
    return h @ np.asarray(state.p, np.float64) @ h


def numpy_variance_reduction(state, candidates, forgetting, ridge):
    """Σ_j [h_jᵀPh_j − h_jᵀP_k h_j] with P_k = (P − Ph_kh_kᵀP/(λ + h_kᵀPh_k))/λ, the RLS
    update at candidate k (for λ < 1 scaled down to trace(P_k) <= N_H/γ)."""
    p = np.asarray(state.p, np.float64)
    hs = np.stack([numpy_features(state, c) for c in np.asarray(candidates)])
    before = np.einsum("ji,il,jl->", hs, p, hs)
    gains = []
    for h in hs:
        ph = p @ h
        p_k = (p - np.outer(ph, ph) / (forgetting + h @ ph)) / forgetting
        if forgetting < 1:
            p_k *= min(1.0, len(h) / ridge / np.trace(p_k))
        gains.append(before - np.einsum("ji,il,jl->", hs, p_k, hs))
    return np.array(gains)


def assert_same_records(a, b):
    for field, x, y in zip(a._fields, a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)


@pytest.mark.slow
@pytest.mark.parametrize("score", ["uncertainty", "variance_reduction"])
def test_one_candidate_is_the_uniform_learner_bit_for_bit(key, score):
    run = jax.jit(lambda k: jaxps.run_active(LEARNER, k, PARAMS, 1, score=score))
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
        np.testing.assert_array_equal(choose_task(LEARNER, state, cands, PARAMS),
                                      record.tau[0])
        state = new_state
    assert int(state.n_consolidated) > 0  # the choice was tested on a skill that learned


def test_a_nan_uncertainty_is_never_chosen():
    class Fake:
        class skill:  # noqa: N801
            uncertainty = staticmethod(lambda ps, tau: jnp.where(tau[0] > 0.5, jnp.nan, tau[0]))

    state = LEARNER.init(jax.random.key(0), PARAMS)
    cands = jnp.array([[0.9, 0.0], [0.2, 0.0], [0.4, 0.0]])
    np.testing.assert_array_equal(choose_task(Fake, state, cands, PARAMS), cands[2])


@pytest.mark.slow
def test_variance_reduction_is_the_rls_update_s_from_numpy(key):
    candidates, eval_taus = sample_candidates(LEARNER, key, 6)
    state = LEARNER.init(jax.random.key(1), PARAMS)
    step = jax.jit(lambda st, c: jaxps.run_active_tasks(LEARNER, st, c[None], eval_taus,
                                                          PARAMS, "variance_reduction"))
    score = jax.jit(lambda st, c: variance_reduction(LEARNER, st, c, PARAMS))
    forgetting, ridge = float(PARAMS.skill.forgetting), float(PARAMS.skill.ridge)
    for cands in candidates:
        expected = numpy_variance_reduction(state.ps, cands, forgetting, ridge)
        np.testing.assert_allclose(score(state, cands), expected, rtol=2e-3,
                                   atol=1e-4 * np.abs(expected).max())
        new_state, record = step(state, cands)
        np.testing.assert_array_equal(record.tau[0], cands[int(np.argmax(expected))])
        state = new_state
    assert int(state.n_consolidated) > 0


LOW, HIGH = np.asarray(TASK.task_low), np.asarray(TASK.task_high)


def learner_with(skill, taus=()):
    """(learner, params, state) of the tiny learner with ``skill``, the pairs (τ, 0) of
    ``taus`` consolidated."""
    learner = make_learner(TASK, skill, LEARNER.search, config=LEARNER.config)
    params = make_params(learner, alpha=1e-3)
    state = learner.init(jax.random.key(0), params)
    ps = state.ps
    for tau in np.asarray(taus, np.float32):
        ps = skill.update(ps, jnp.asarray(tau), jnp.zeros(TASK.num_params), params.skill)
    return learner, params, state._replace(ps=ps)


@pytest.mark.parametrize("forgetting", [1.0, 0.9])
def test_variance_reduction_uses_the_skill_s_params(rng, forgetting):
    params = make_params(LEARNER, alpha=1e-3, ridge=1e-4, sigma0=0.1, forgetting=forgetting)
    skill = LEARNER.skill
    ps = skill.init(jax.random.key(2), params.skill)
    update = jax.jit(skill.update)
    for tau in rng.uniform(LOW, HIGH, (12, 2)).astype(np.float32):
        ps = update(ps, tau, jnp.asarray(rng.normal(size=TASK.num_params), jnp.float32),
                    params.skill)
    state = LEARNER.init(jax.random.key(0), params)._replace(ps=ps)
    cands = jnp.asarray(rng.uniform(LOW, HIGH, (6, 2)), jnp.float32)
    expected = numpy_variance_reduction(ps, cands, forgetting, 1e-4)
    got = variance_reduction(LEARNER, state, cands, params)
    np.testing.assert_allclose(got, expected, rtol=2e-3, atol=5e-3 * np.abs(expected).max())


def test_a_tiled_skill_s_other_cells_add_exactly_nothing(rng):
    """Pairs in one cell of a 2 × 2 tiled local skill: a candidate's score over all
    candidates equals its score over those of its own cell (the empty cells' u ~ 1e3
    would swamp the learned cell's reduction in a difference of sums)."""
    mid = (LOW + HIGH) / 2
    learner, params, state = learner_with(tiled_skill(TASK, (2, 2), base="local"),
                                          rng.uniform(LOW, mid, (20, 2)))
    own = jnp.asarray(rng.uniform(LOW, mid, (4, 2)), jnp.float32)
    cands = jnp.concatenate([own, jnp.asarray(rng.uniform(mid, HIGH, (4, 2)), jnp.float32)])
    score = variance_reduction(learner, state, cands, params)
    np.testing.assert_array_equal(score[:4], variance_reduction(learner, state, own, params))
    assert np.all(np.asarray(score[:4]) > 0) and np.all(np.asarray(score[4:]) > score[:4].max())


def test_an_infinite_uncertainty_scores_infinite_not_nan():
    """A tiled nearest-neighbour skill: u = ∞ in an empty cell; a pair there removes it."""
    learner, params, state = learner_with(
        tiled_skill(TASK, (2, 2), base="nearest", capacity=6), [LOW + 0.1 * (HIGH - LOW)])
    cands = jnp.asarray(LOW + (HIGH - LOW) * np.array([[0.2, 0.2], [0.8, 0.8], [0.3, 0.1]]),
                        jnp.float32)
    score = np.asarray(variance_reduction(learner, state, cands, params))
    assert not np.isnan(score).any() and np.isinf(score[1]) and np.isfinite(score[[0, 2]]).all()
    np.testing.assert_array_equal(
        choose_task(learner, state, cands, params, "variance_reduction"), cands[1])


def test_variance_reduction_prefers_a_typical_task_to_the_outlier_uncertainty_picks():
    """An empty local skill: u = ‖φ‖²/γ grows to the rim, so u picks the corner; a pair at
    the centre of the cluster lowers the summed uncertainty most."""
    learner, params, state = learner_with(local_skill(TASK, bandwidth=0.3))
    cands = jnp.asarray(LOW + (HIGH - LOW) * np.array(
        [[1.0, 1.0], [0.45, 0.5], [0.5, 0.5], [0.55, 0.5], [0.5, 0.45]]), jnp.float32)
    np.testing.assert_array_equal(choose_task(learner, state, cands, params), cands[0])
    np.testing.assert_array_equal(
        choose_task(learner, state, cands, params, "variance_reduction"), cands[2])


def test_a_score_is_a_name_or_a_function():
    state = LEARNER.init(jax.random.key(0), PARAMS)
    cands = jnp.array([[0.45, 0.2], [0.5, 0.15], [0.55, 0.25]])
    last = lambda learner, st, c, params: jnp.arange(c.shape[0])
    np.testing.assert_array_equal(choose_task(LEARNER, state, cands, PARAMS, last), cands[2])
    with pytest.raises(ValueError, match=r"one value per candidate, shape \(3,\), got \(\)"):
        choose_task(LEARNER, state, cands, PARAMS, lambda learner, st, c, params: 0.0)
    with pytest.raises(ValueError, match="unknown score 'gain'; known: uncertainty, "
                                         "variance_reduction"):
        choose_task(LEARNER, state, cands, PARAMS, "gain")


def test_run_active_rejects_bad_input(key):
    with pytest.raises(ValueError, match="n_candidates"):
        jaxps.run_active(LEARNER, key, PARAMS, 0)
    with pytest.raises(TypeError, match="takes a Learner"):
        jaxps.run_active(TASK, key, PARAMS, 2)
    state = LEARNER.init(key, PARAMS)
    with pytest.raises(ValueError, match=r"shape \(n, K, 2\)"):
        jaxps.run_active_tasks(LEARNER, state, jnp.zeros((3, 2)), jnp.zeros((4, 2)), PARAMS)


def test_a_config_that_chooses_is_run_active_and_batches_as_the_learner():
    """``LearnerConfig(n_candidates=K, score=...)``: ``run`` is ``run_active`` with that K
    and score, bit for bit; its sampled tasks are the K candidates; ``run_batch`` over
    ``make_batch`` equals the vmapped ``run``; a choosing preset has one α."""
    from jaxps import LearnerConfig, make_batch, run_active, run_batch, sample_tasks
    from jaxps.app.presets import Experiment, register

    config = LearnerConfig(n_train_tasks=4, n_eval_tasks=3, n_candidates=3,
                           score="variance_reduction")
    choosing = make_learner(TASK, LEARNER.skill, LEARNER.search, config=config)
    plain = make_learner(TASK, LEARNER.skill, LEARNER.search,
                         config=config._replace(n_candidates=1))
    key = jax.random.key(3)
    _, got = jax.jit(choosing.run)(key, PARAMS)
    _, want = jax.jit(lambda k: run_active(plain, k, PARAMS, 3,
                                           score="variance_reduction"))(key)
    np.testing.assert_array_equal(got.tau, want.tau)
    np.testing.assert_array_equal(got.rollouts, want.rollouts)
    assert sample_tasks(choosing, key)[0].shape == (4, 3, TASK.task_dim)
    batch = make_batch(choosing, 0, 2, PARAMS)
    _, hist, _ = run_batch(choosing, batch, 2, progress=None)
    _, vmapped = jax.jit(jax.vmap(choosing.run_tasks))(
        jax.vmap(choosing.init)(batch.keys, batch.params), batch.taus, batch.eval_taus,
        batch.params)
    np.testing.assert_array_equal(hist.tau, vmapped.tau)
    assert np.all(np.isin(hist.tau[0], np.asarray(batch.taus[0]).reshape(-1, 2)))
    with pytest.raises(ValueError, match="score must be one of"):
        make_learner(TASK, config=config._replace(score="nope"))
    exp = Experiment(name="choosing", description="", task={"name": "planar-arm"},
                     config=config, seeds=2, quick={"n_train_tasks": 2, "seeds": 1},
                     chunk_size=2, alphas=(0.0, 1e-3))
    with pytest.raises(ValueError, match="give one α"):
        register(exp)
