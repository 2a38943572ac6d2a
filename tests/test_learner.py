"""The learner: loop vs scan, the consolidation rule, rollout accounting, recompiles,
its parts checked at the boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, SKILL, TASK

from jaxps import LearnerConfig, es_search, make_learner, make_params, sample_tasks, stages


def test_python_loop_and_scan_agree(key):
    taus, eval_taus = sample_tasks(LEARNER, jax.random.key(1))
    state0 = LEARNER.init(key, PARAMS)
    scanned_state, scanned = jax.jit(LEARNER.run_tasks)(state0, taus, eval_taus, PARAMS)
    step = jax.jit(LEARNER.step)
    state, records = state0, []
    for tau in taus:
        state, rec = step(state, tau, eval_taus, PARAMS)
        records.append(rec)
    looped = jax.tree.map(lambda *xs: np.stack(xs), *records)
    np.testing.assert_array_equal(looped.rollouts, scanned.rollouts)
    np.testing.assert_array_equal(looped.consolidated, scanned.consolidated)
    np.testing.assert_allclose(looped.r_opt, scanned.r_opt, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(state.ps.w_out, scanned_state.ps.w_out, rtol=1e-4, atol=1e-5)
    # bookkeeping: rollouts = generations * pop + the PS check, by stage (ps, search)
    np.testing.assert_array_equal(scanned.rollouts, scanned.generations * 6 + 1)
    np.testing.assert_array_equal(scanned.rollouts_by_stage[:, 0], 1)
    np.testing.assert_array_equal(scanned.rollouts_by_stage[:, 1], scanned.generations * 6)
    assert LEARNER.stage_names == ("ps", "search")
    assert scanned.rollouts.shape == (6,) and scanned.theta_opt.shape == (6, 4)
    np.testing.assert_array_equal(scanned.label, taus)  # no hindsight stage: labels are τ


def test_only_successful_results_are_consolidated(key):
    # An unreachable threshold: no search succeeds, so PS must stay untouched.
    params = PARAMS._replace(reward_threshold=jnp.float32(1.0))
    state, hist = jax.jit(LEARNER.run)(key, params)
    assert not np.any(hist.consolidated)
    assert np.all(np.asarray(state.ps.w_out) == 0.0) and int(state.ps.n_updates) == 0
    np.testing.assert_array_equal(hist.rollouts, 40 * 6 + 1)
    # A reachable one: consolidated exactly when r_opt >= r_th; a task PS solves is
    # not searched
    state, hist = jax.jit(LEARNER.run)(key, PARAMS)
    np.testing.assert_array_equal(hist.consolidated, hist.r_opt >= PARAMS.reward_threshold)
    assert int(state.ps.n_updates) == int(np.sum(hist.consolidated)) > 0
    assert int(state.n_consolidated) == int(state.ps.n_updates)
    skipped = np.asarray(hist.r_ps) >= float(PARAMS.reward_threshold)
    np.testing.assert_array_equal(hist.generations[skipped], 0)
    np.testing.assert_array_equal(hist.source, 0)  # the thesis's plan: always θ_PS


def test_many_learners_in_one_call_without_recompiling(key):
    traces = []

    def run(k, p):
        traces.append(1)
        return LEARNER.run(k, p)

    batched = jax.jit(jax.vmap(run))
    keys = jax.random.split(key, 4)
    p1 = make_params(LEARNER, alpha=jnp.array([0.0, 1e-3, 1e-2, 0.0]), ridge=1e-4, sigma0=0.1)
    p2 = make_params(LEARNER, alpha=jnp.array([1e-1, 0.0, 0.0, 0.0]), ridge=1e-3, sigma0=0.2)
    _, h1 = batched(keys, p1)
    _, h2 = batched(keys, p2)
    assert len(traces) == 1
    assert h1.rollouts.shape == (4, 6)
    # learner 3 of the batch equals learner 0 except for its key
    _, alone = jax.jit(LEARNER.run)(keys[3], jax.tree.map(lambda x: x[3], p1))
    np.testing.assert_array_equal(alone.rollouts, h1.rollouts[3])


@pytest.mark.parametrize("kwargs,match", [({"alpha": -1.0}, "alpha"), ({"ridge": 0.0}, "ridge"),
                                          ({"forgetting": 1.5}, "forgetting"),
                                          ({"sigma0": float("nan")}, "sigma0"),
                                          ({"sigma0": 1e-300}, "sigma0 .* underflows"),
                                          ({"reward_threshold": float("nan")},
                                           "reward_threshold")])
def test_bad_params(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_params(LEARNER, **kwargs)


@pytest.mark.parametrize("kwargs", [{"alpha": True}, {"ridge": np.array([True, False])},
                                    {"sigma0": "0.1"}])
def test_params_are_numbers(kwargs):
    with pytest.raises(TypeError, match=next(iter(kwargs))):
        make_params(LEARNER, **kwargs)


def test_bad_parts_are_refused():
    with pytest.raises(ValueError, match="F=5"):
        make_learner(TASK, SKILL, es_search(5), config=CONFIG)
    with pytest.raises(ValueError, match="unknown params"):
        make_params(LEARNER, learning_rate=0.1)
    with pytest.raises(TypeError, match="make_params takes a Learner"):
        make_params(TASK)
    for args, kwargs, match in (((None,), {}, "task must be a Task"),
                                ((TASK, SEARCH, SKILL), {}, "skill must be a Skill"),
                                ((TASK,), {"config": {"n_train_tasks": 3}}, "config must be"),
                                ((TASK,), {"plan": stages.policy_search()}, "tuple of Stage"),
                                ((TASK,), {"plan": ({"name": "search"},)}, "tuple of Stage")):
        with pytest.raises(TypeError, match=match):
            make_learner(*args, **kwargs)
    with pytest.raises(ValueError, match="distinct"):
        make_learner(TASK, plan=(stages.policy_search(), stages.policy_search()))
    with pytest.raises(ValueError, match="n_eval_tasks"):
        make_learner(TASK, config=LearnerConfig(n_eval_tasks=0))


def test_the_search_sigma0_option_sets_the_learners_sigma0():
    """σ₀ of the learner's searches (``jaxps.search.search_params``): an override, else
    the search's ``sigma0`` option, else the task's."""
    def sigma0(search_sigma0, **override):
        search = es_search(TASK.num_params, pop_size=6, max_generations=40,
                           sigma0=search_sigma0)
        learner = make_learner(TASK, SKILL, search, config=CONFIG)
        return float(make_params(learner, **override).search.sigma0)

    assert TASK.sigma0 != pytest.approx(0.05)
    assert sigma0(None) == pytest.approx(TASK.sigma0)
    assert sigma0(0.05) == pytest.approx(0.05)
    assert sigma0(0.05, sigma0=0.2) == pytest.approx(0.2)
