"""Reliability: malformed input, injected numerical faults, long OS-ELM runs, determinism."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, SKILL

from jaxps import (
    DMPConfig,
    LearnerConfig,
    SearchParams,
    elm_skill,
    es_search,
    make_batch,
    make_dmp,
    make_elm,
    make_learner,
    make_params,
    make_planar_arm,
    make_task,
    nearest_skill,
    pg_search,
    run_batch,
    stages,
)
from jaxps.tasks.base import RolloutInfo, Task

BAD_INTS = [0, -3, 2.5, float("nan"), "3", None, True, [4], 10**12, 1e9, complex(2, 1)]
BAD_FLOATS = [0.0, -1.0, float("nan"), float("inf"), "0.1", None, [0.1], 1e39, -1e39,
              complex(0.1, 1), True]
BAD_ARRAYS = [None, "ab", [0.1, "x"], [float("nan"), 0.1], [1e39, 0.0], [[0.1, 0.2]],
              [0.1], [0.1, 0.2, 0.3], np.array([0.1 + 1j, 0.2]), ()]


def _entry_points():
    """(name of the argument, callable taking the bad value) for every public boundary."""
    task = make_planar_arm()
    dmp_base = DMPConfig(n_dof=2, n_kernels=3, n_steps=10)
    cases = []
    for field in ("n_dof", "n_kernels", "n_steps"):
        cases.append((field, BAD_INTS, lambda v, f=field: make_dmp(dmp_base._replace(**{f: v}))))
    for field in ("duration", "alpha_z", "beta_z", "width"):
        cases.append((field, BAD_FLOATS,
                      lambda v, f=field: make_dmp(dmp_base._replace(**{f: v}))))
    cases.append(("n_hidden", BAD_INTS, lambda v: make_elm([0.0], [1.0], v, 2)))
    cases.append(("n_out", BAD_INTS, lambda v: make_elm([0.0], [1.0], 4, v)))
    cases.append(("task bounds", [[0.5], [0.1], [[0.0]], "x", [float("nan")], [], [2.0, 3.0]],
                  lambda v: make_elm([0.5], v, 4, 2)))
    cases.append(("num_dims", BAD_INTS, lambda v: es_search(v)))
    cases.append(("pop_size", [v for v in BAD_INTS if v is not None] + [1],
                  lambda v: es_search(3, pop_size=v)))
    cases.append(("max_generations", BAD_INTS,
                  lambda v: es_search(3, max_generations=v)))
    cases.append(("n_links", BAD_INTS, lambda v: make_planar_arm(n_links=v)))
    cases.append(("tolerance", BAD_FLOATS, lambda v: make_planar_arm(tolerance=v)))
    cases.append(("sigma0", BAD_FLOATS, lambda v: make_planar_arm(sigma0=v)))
    cases.append(("target bounds", [(0.5,), (0.4, 0.3), (float("inf"), 0.0), "ab"],
                  lambda v: make_planar_arm(target_high=v)))
    for field in ("ridge", "sigma0"):
        cases.append((field, [0.0, -1.0, float("nan"), float("inf")],
                      lambda v, f=field: make_params(LEARNER, **{f: v})))
    cases.append(("alpha", [-1.0, float("nan"), float("-inf")],
                  lambda v: make_params(LEARNER, alpha=v)))
    cases.append(("forgetting", [0.0, 1.5, -0.1, float("nan")],
                  lambda v: make_params(LEARNER, forgetting=v)))
    cases.append(("reward_threshold", [float("nan"), float("inf")],
                  lambda v: make_params(LEARNER, reward_threshold=v)))
    for field in ("n_train_tasks", "n_eval_tasks"):
        cases.append((field, BAD_INTS, lambda v, f=field: make_learner(
            task, elm_skill(task), es_search(task.num_params), config=LearnerConfig(**{f: v}))))
    cases.append(("n_hidden", BAD_INTS, lambda v: elm_skill(task, n_hidden=v)))
    cases += _part_entry_points(task)
    cases.append(("thetas", [jnp.zeros((3, 9)), jnp.zeros(10), jnp.zeros((2, 2, 10))],
                  lambda v: task.rollout_reward(v, jnp.zeros(2))))
    cases.append(("tau", [jnp.zeros(3), jnp.zeros((1, 2)), jnp.zeros(())],
                  lambda v: task.rollout_reward(jnp.zeros((2, 10)), v)))
    dmp = make_dmp(dmp_base)
    cases.append(("theta", [jnp.zeros(5), jnp.zeros((6, 1))],
                  lambda v: dmp.rollout(v, jnp.zeros(2), jnp.zeros(2))))
    return cases


def _part_entry_points(task):
    """Skills, searches, make_task, batches, predictions and the CLI's flags."""
    state = LEARNER.init(jax.random.key(0), PARAMS)
    cases = [
        ("n_hidden", BAD_INTS, lambda v: elm_skill(task, n_hidden=v)),
        ("input_scale", BAD_FLOATS, lambda v: elm_skill(task, input_scale=v)),
        ("ridge", BAD_FLOATS + [1e-7], lambda v: elm_skill(task, ridge=v)),
        ("forgetting", BAD_FLOATS + [0.4, 1.01], lambda v: elm_skill(task, forgetting=v)),
        ("dtype", ["float16", None, 3, "f64"], lambda v: elm_skill(task, dtype=v)),
        ("capacity", BAD_INTS, lambda v: nearest_skill(task, capacity=v)),
        ("strategy", ["cma", None, 3, "CMA_ES", ""], lambda v: es_search(3, strategy=v)),
        ("sigma0", [v for v in BAD_FLOATS if v is not None],  # None: the task's σ₀
         lambda v: es_search(3, sigma0=v)),
        ("learning_rate", [v for v in BAD_FLOATS if v is not None],
         lambda v: es_search(3, "pgpe", learning_rate=v)),
        ("polish_generations", [-1, 2.5, "3", 10**12], lambda v: es_search(
            3, polish_generations=v)),
        ("pop_size", [3, 5, 7], lambda v: pg_search(3, pop_size=v)),
        ("std_learning_rate", BAD_FLOATS, lambda v: pg_search(3, std_learning_rate=v)),
        ("theta_home", BAD_ARRAYS[:6] + [np.zeros((2, 2)), []], lambda v: make_task(
            "t", [0.0], [1.0], v, -1.0, 0.1, reward=lambda th, ta: -th @ th)),
        ("reward_threshold", BAD_FLOATS[2:], lambda v: make_task(
            "t", [0.0], [1.0], [0.0], v, 0.1, reward=lambda th, ta: -th @ th)),
        ("bounds", BAD_ARRAYS, lambda v: make_task(
            "t", v, [1.0, 1.0], [0.0], -1.0, 0.1, reward=lambda th, ta: -th @ th)),
        ("n_seeds", BAD_INTS, lambda v: make_batch(LEARNER, 0, v, PARAMS)),
        ("seed", [-1, 2.5, "0", None, 2**40], lambda v: make_batch(LEARNER, v, 2, PARAMS)),
        ("chunk_size", [0, 2.5, -3, "3", 4, 7], lambda v: run_batch(
            LEARNER, make_batch(LEARNER, 0, 1, PARAMS), v, progress=None)),
        ("tau", BAD_ARRAYS, lambda v: LEARNER.predict(state, v)),
        ("sigma0 min_fraction", [0.0, 1.5, -0.1, float("nan"), "0.1"],
         lambda v: stages.uncertainty_sigma0(v)),
        ("manifold pop_size", [1, 0, 2.5, "4", True, 10**6],
         lambda v: stages.manifold_search(pop_size=v)),
        ("manifold sigma", BAD_FLOATS, lambda v: stages.manifold_search(sigma=v)),
        ("manifold generations", [-1, 0, 2.5, "3", None, True],
         lambda v: stages.manifold_search(v)),
        ("subspace generations", [-1, 0, 2.5, "3", None, True],
         lambda v: stages.subspace_search(v)),
        ("give_up_window", [-1, 0, 2.5, "3", True], lambda v: stages.policy_search(v)),
        ("retry pop_size", [-1, 1, 2.5, "3", True, 10**6], lambda v: stages.retry_from_home(v)),
        ("fallback subspace_generations", [-1, 0, 2.5, "3", True],
         lambda v: stages.fallback_from_home(v)),
        ("devices", [[], 0, -1, "two", 2.5], lambda v: run_batch(
            LEARNER, make_batch(LEARNER, 0, 1, PARAMS), progress=None, devices=v)),
    ]
    for name, field in (("alpha", "alpha"), ("ridge", "ridge"), ("sigma0", "sigma0"),
                        ("forgetting", "forgetting"), ("reward_threshold", "reward_threshold")):
        bad = [v for v in BAD_ARRAYS[:5] + [1e39, complex(1, 1), "high", [0.1, "x"], [-1e40]]
               if not (v is None and name == "reward_threshold")]  # None: the task's r_th
        cases.append((name, bad, lambda v, f=field: make_params(LEARNER, **{f: v})))
    cases.append(("ridge", [1e-7, 1e-12, 1e7], lambda v: make_params(LEARNER, ridge=v)))
    cases.append(("forgetting", [0.4, 0.1, 1e-3], lambda v: make_params(LEARNER, forgetting=v)))
    cases.append(("unknown params", ["learning_rate", "gamma", "lr"],
                  lambda v: make_params(LEARNER, **{v: 0.1})))
    flags = [["--seeds", "0"], ["--seeds", "x"], ["--seeds", "1000000000"], ["--seed", "-1"],
             ["--seed", "99999999999999999999"], ["--devices", "²"], ["--devices", "0"],
             ["--out", ""], ["--checkpoint-every", "0"], ["--backend", "gpu"], ["--bogus"],
             ["--checkpoint-every", "2.5"]]
    cases.append(("jaxps: error", [tuple(f) for f in flags], _parse_flags))
    return cases


def _parse_flags(flags):
    """The CLI's parser on bad flags: exit 2 with one 'jaxps: error' line (as ValueError)."""
    import contextlib
    import io as _io

    from jaxps.app import cli

    err = _io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as info:
        cli.build_parser().parse_args(["run", "planar-arm", *flags])
    assert info.value.code == 2 and err.getvalue().count("\n") == 1, err.getvalue()
    raise ValueError(err.getvalue())


def test_fuzz_public_entry_points_raise_clear_errors():
    """Every (entry point, bad value) pair once: a ValueError/TypeError naming the argument."""
    seen = set()
    for name, values, call in _entry_points():
        for value in values:
            with pytest.raises((ValueError, TypeError)) as info:
                call(value)
            assert name in str(info.value), (name, value, str(info.value))
            seen.add((name, id(call), repr(value)))
    assert len(seen) >= 400, len(seen)


def faulty_arm() -> Task:
    """The planar arm, except that rollouts 'blow up' (NaN or inf) in part of θ space."""
    arm = make_planar_arm(n_links=4, tolerance=0.03, target_low=(0.4, 0.1),
                          target_high=(0.6, 0.3))

    def rollout_reward(thetas, tau):
        reward, info = arm.rollout_reward(thetas, tau)
        blown = thetas[:, 0] > arm.theta_home[0] + 0.05
        reward = jnp.where(blown, jnp.nan, reward)
        reward = jnp.where(thetas[:, 1] > arm.theta_home[1] + 0.1, jnp.inf, reward)
        return reward, RolloutInfo(jnp.where(blown, jnp.nan, info.error), info.success & ~blown)

    return arm._replace(rollout_reward=rollout_reward)


def test_injected_nan_and_inf_rollouts_do_not_poison_learning(key):
    task = faulty_arm()
    learner = make_learner(task, SKILL, SEARCH, config=CONFIG)
    params = make_params(learner, alpha=1e-3, ridge=1e-4, sigma0=0.2)
    state, hist = jax.jit(learner.run)(key, params)
    assert np.all(np.isfinite(np.asarray(state.ps.w_out)))
    assert np.all(np.isfinite(np.asarray(state.ps.p)))
    assert np.all(np.isfinite(hist.w_out_norm))
    # nothing that failed is consolidated; +inf "rewards" never count as success
    np.testing.assert_array_equal(hist.consolidated, hist.r_opt >= params.reward_threshold)
    assert np.all(np.isfinite(hist.r_opt[hist.consolidated]))
    # the search state stays finite even when a generation is all NaN
    search = es_search(4, pop_size=6, max_generations=5)

    def all_nan(thetas):
        r = jnp.full((thetas.shape[0],), jnp.nan)
        return r, r

    res = jax.jit(lambda k: search.run(k, all_nan, jnp.zeros(4), SearchParams(0.1), 0.0,
                                       (jnp.nan, jnp.nan)))(key)
    assert np.all(np.isfinite(res.theta)) and int(res.n_generations) == 5
    assert not bool(res.solved) and res.reward == -jnp.inf


@pytest.mark.parametrize("dtype,gamma,pred_tol", [(jnp.float32, 1e-3, 2e-3),
                                                  (jnp.float64, 1e-5, 1e-6)])
def test_os_elm_stays_stable_over_10000_updates(dtype, gamma, pred_tol):
    with jax.enable_x64(dtype == jnp.float64):
        elm = make_elm([0.0, 0.0], [1.0, 1.0], 30, 4, 2.0, 1.0, dtype=dtype)
        s0 = elm.init(jax.random.key(0), gamma)
        taus = jax.random.uniform(jax.random.key(1), (10_000, 2), dtype)
        ys = jnp.concatenate([jnp.sin(3 * taus), taus**2], axis=1)
        step = jax.jit(lambda s: jax.lax.scan(lambda c, xy: (elm.update(c, *xy), None), s,
                                              (taus, ys))[0])
        state = step(s0)
        h = np.asarray(jax.vmap(lambda t: elm.features(s0, t))(taus), np.float64)
    p = np.asarray(state.p, np.float64)
    np.testing.assert_array_equal(p, p.T)  # symmetric by construction
    assert np.linalg.eigvalsh(p).min() > 0  # positive definite
    w = np.linalg.solve(h.T @ h + gamma * np.eye(30), h.T @ np.asarray(ys, np.float64)).T
    w_got = np.asarray(state.w_out, np.float64)
    assert np.max(np.abs(h @ w_got.T - h @ w.T)) < pred_tol  # same predictions as batch ridge
    assert np.max(np.abs(w_got - w)) < 1e-2 * np.max(np.abs(w))


def test_same_key_same_history_other_key_other_history():
    run = jax.jit(LEARNER.run)
    _, a = run(jax.random.key(3), PARAMS)
    _, b = run(jax.random.key(3), PARAMS)
    _, c = run(jax.random.key(4), PARAMS)
    for f in a._fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert not np.array_equal(a.tau, c.tau) and not np.array_equal(a.theta_opt, c.theta_opt)
    assert math.isfinite(float(np.sum(a.r_opt)))


@pytest.mark.parametrize("gamma,forgetting", [(1e-6, 0.5), (1e-6, 0.95), (1e-6, 1.0),
                                              (1e6, 0.5), (1e-5, 0.9)])
def test_os_elm_stays_finite_at_the_ends_of_the_accepted_ranges(gamma, forgetting):
    """1,000 float32 updates at the accepted extremes of γ and λ: W and P finite, and the
    fit as good as the data allows (trace(P) capped at N_H/γ with forgetting)."""
    elm = make_elm([0.0, 0.0], [1.0, 1.0], 30, 4, 2.0, 1.0)
    taus = jax.random.uniform(jax.random.key(1), (1000, 2))
    ys = jnp.concatenate([jnp.sin(3 * taus), taus**2], axis=1)
    run = jax.jit(lambda s: jax.lax.scan(
        lambda c, xy: (elm.update(c, *xy, forgetting, gamma), None), s, (taus, ys))[0])
    state = run(elm.init(jax.random.key(0), gamma))
    assert np.all(np.isfinite(np.asarray(state.w_out))) and np.all(np.isfinite(state.p))
    assert float(jnp.trace(state.p)) <= 30 / gamma * (1 + 1e-4)
    pred = jax.vmap(lambda t: elm.predict(state, t))(taus[-100:])
    tol = 1.0 if gamma >= 1 else 0.1  # a huge ridge underfits; that is not a fault
    assert float(jnp.max(jnp.abs(pred - ys[-100:]))) < tol


def test_learner_runs_under_x64():
    """jax.enable_x64 (or JAX_ENABLE_X64=1) is how a user gets float64: it must just work."""
    with jax.enable_x64(True):
        _, hist = jax.jit(LEARNER.run)(jax.random.key(0), PARAMS)
        assert hist.theta_opt.dtype == jnp.float64 and np.all(hist.rollouts >= 1)
        assert np.array_equal(hist.consolidated, hist.r_opt >= PARAMS.reward_threshold)
