"""Policy searches: thresholds, masking under vmap, bookkeeping, non-finite rewards, every
search on a shifted sphere and a rotated ellipsoid, restarts and polishing."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import search as searches
from jaxps.search import SearchParams, default_pop_size, es_search, pg_search
from jaxps.search.base import RestartRule, make_search

F = 5
SEARCH = es_search(F, pop_size=8, max_generations=150)
HALF = SearchParams(jnp.float32(0.5))


def sphere_objective(center):
    def fn(thetas):
        r = -jnp.sum((thetas - center) ** 2, axis=-1)
        return r, r

    return fn


def run_sphere(key, center, start, threshold, start_done=False, search=SEARCH, params=HALF):
    fn = sphere_objective(center)
    r0 = fn(start[None])[0][0]
    return search.run(key, fn, start, params, threshold, (r0, r0), start_done)


def test_default_pop_size():
    assert default_pop_size(10) == 4 + int(np.floor(3 * np.log(10))) == 10
    assert es_search(28, "pgpe").pop_size == 14  # 13 rounded up to even
    with pytest.raises(ValueError, match="even"):
        es_search(3, "open_es", pop_size=7)


def test_reaches_threshold_on_shifted_sphere_under_jit_vmap(key):
    n = 6
    keys = jax.random.split(key, n)
    centers = jax.random.uniform(jax.random.key(1), (n, F), minval=-3, maxval=3)
    start = jnp.full((n, F), 2.0)  # arbitrary start, far from every center
    thresholds = jnp.array([-1e-2, -1e-3, -1e-4, -1e-2, -1e-3, -1e-4])
    res = jax.jit(jax.vmap(run_sphere))(keys, centers, start, thresholds)
    assert np.all(res.solved)
    assert np.all(res.reward >= thresholds)
    np.testing.assert_allclose(-jnp.sum((res.theta - centers) ** 2, -1), res.reward, rtol=1e-5)
    # bookkeeping: rollouts = generations x pop_size, each search stops on its own
    np.testing.assert_array_equal(res.n_rollouts, res.n_generations * 8)
    assert len(set(np.asarray(res.n_generations).tolist())) > 1
    # stricter thresholds need at least as many generations on the same problem
    assert res.n_generations[2] >= res.n_generations[0]
    # a finished search is frozen: its history is constant after it stopped
    for i in range(n):
        g = int(res.n_generations[i])
        hist = np.asarray(res.best_reward_history[i])
        assert np.all(hist[g - 1:] == hist[g - 1]) and hist[g - 1] >= thresholds[i]
        assert np.all(np.diff(hist) >= 0)


def test_vmapped_search_equals_single_search(key):
    center = jnp.arange(F, dtype=jnp.float32) / F
    single = jax.jit(run_sphere)(key, center, jnp.zeros(F), -1e-3)
    batched = jax.jit(jax.vmap(run_sphere, in_axes=(0, None, None, 0)))(
        jnp.stack([key, jax.random.key(9)]), center, jnp.zeros(F), jnp.array([-1e-3, -1e-1]))
    assert int(batched.n_generations[0]) == int(single.n_generations)
    np.testing.assert_allclose(batched.theta[0], single.theta, atol=1e-4)


def test_start_done_and_generation_cap(key):
    center = jnp.ones(F)
    done = jax.jit(run_sphere, static_argnums=4)(key, center, jnp.zeros(F), -1e-3, True)
    assert int(done.n_rollouts) == 0 and int(done.n_generations) == 0
    np.testing.assert_array_equal(done.theta, jnp.zeros(F))
    capped = jax.jit(run_sphere)(key, center, jnp.zeros(F), 1.0)  # unreachable threshold
    assert int(capped.n_generations) == 150 and not bool(capped.solved)


def test_non_finite_rewards_rank_worst(key):
    center = jnp.full((F,), 0.5)

    def fn(thetas):
        r = -jnp.sum((thetas - center) ** 2, axis=-1)
        bad = thetas[:, 0] > 0.7  # a region that "blows up"
        r = jnp.where(bad, jnp.nan, r)
        r = r.at[0].set(jnp.inf)  # and one +inf per generation
        return r, r

    r0 = fn(jnp.zeros((2, F)))[0][1]
    params = SearchParams(jnp.float32(0.3))
    res = jax.jit(lambda k: SEARCH.run(k, fn, jnp.zeros(F), params, -1e-3, (r0, r0)))(key)
    assert bool(res.solved) and np.isfinite(res.reward) and np.all(np.isfinite(res.theta))


# Every search, 4 seeds each under jit(vmap), F = 6, from 0 with σ₀ = 0.5 (threshold, cap).
ALL_SEARCHES = {
    "cma_es": (-1e-4, 150), "sep_cma_es": (-1e-4, 150), "snes": (-1e-4, 200),
    "xnes": (-1e-4, 300), "cr_fm_nes": (-1e-4, 150), "pg": (-1e-4, 300),
    "open_es": (-2e-2, 400), "pgpe": (-2e-2, 400),  # fixed-rate gradient methods: slower
}
ROTATION = np.linalg.qr(np.random.default_rng(0).normal(size=(6, 6)))[0]
SCALES = np.logspace(0, 1, 6)  # condition number 100 of the quadratic form


def ellipsoid_objective(center):
    def fn(thetas):
        z = (thetas - center) @ jnp.asarray(ROTATION.T, jnp.float32)
        r = -jnp.sum((jnp.asarray(SCALES, jnp.float32) * z) ** 2, axis=-1) / 10.0
        return r, r

    return fn


@pytest.mark.parametrize("name", sorted(ALL_SEARCHES))
def test_every_search_solves_shifted_sphere_and_rotated_ellipsoid(name):
    threshold, cap = ALL_SEARCHES[name]
    search = searches.make(name, 6, pop_size=16, max_generations=cap, sigma0=0.5)
    centers = jax.random.uniform(jax.random.key(2), (4, 6), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.key(3), 4)

    def solve(key, center, objective):
        fn = objective(center)
        r0 = fn(jnp.zeros((1, 6)))[0][0]
        return search.run(key, fn, jnp.zeros(6), search.default_params, threshold, (r0, r0))

    for objective in (sphere_objective, ellipsoid_objective):
        res = jax.jit(jax.vmap(lambda k, c, o=objective: solve(k, c, o)))(keys, centers)
        assert np.all(res.solved), (name, objective.__name__, res.reward, res.n_generations)
        np.testing.assert_array_equal(res.n_rollouts, res.n_generations * 16)


def test_pg_search_with_adam_reaches_1e6_on_a_10d_sphere():
    search = pg_search(10, pop_size=16, max_generations=1000, sigma0=0.5)
    centers = jax.random.uniform(jax.random.key(5), (3, 10), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.key(6), 3)
    run = jax.vmap(lambda k, c: run_sphere(k, c, jnp.zeros(10), -1e-6, search=search,
                                           params=search.default_params))
    res = jax.jit(run)(keys, centers)
    assert np.all(res.solved) and np.all(-res.reward <= 1e-6), res.reward


def test_restarts_leave_a_stuck_start_and_polish_goes_on(key):
    # A flat plateau around the start (reward 0 below the threshold everywhere there):
    # without restarts CMA-ES from the start is stuck; restarting near the goal solves it.
    goal = jnp.full((F,), 3.0)

    def fn(thetas):
        d2 = jnp.sum((thetas - goal) ** 2, axis=-1)
        r = jnp.where(d2 < 1.0, -d2, -1.0)
        return r, r

    params = SearchParams(jnp.float32(0.05))
    stuck = es_search(F, pop_size=8, max_generations=100)
    restarting = es_search(F, pop_size=8, max_generations=100, restart_after=10)
    restart = (goal + 0.3, SearchParams(jnp.float32(0.3)))
    start = (jnp.float32(-1.0), jnp.float32(-1.0))
    res0 = jax.jit(lambda k: stuck.run(k, fn, jnp.zeros(F), params, -1e-3, start))(key)
    res1 = jax.jit(lambda k: restarting.run(k, fn, jnp.zeros(F), params, -1e-3, start,
                                            restart=restart))(key)
    assert not bool(res0.solved) and int(res0.n_restarts) == 0
    assert bool(res1.solved) and int(res1.n_restarts) >= 1
    assert int(res1.n_rollouts) == 8 * int(res1.n_generations) <= 8 * 100
    # polishing: 5 more generations after r_th, counted, and never a worse result
    plain = es_search(F, pop_size=8, max_generations=150)
    polished = es_search(F, pop_size=8, max_generations=150, polish_generations=5)
    center = jnp.ones(F)
    a = jax.jit(lambda k: run_sphere(k, center, jnp.zeros(F), -1e-2, search=plain))(key)
    b = jax.jit(lambda k: run_sphere(k, center, jnp.zeros(F), -1e-2, search=polished))(key)
    assert int(b.n_generations) == int(a.n_generations) + 5 and float(b.reward) >= float(a.reward)


def _two_basins(thetas):
    """A local optimum of reward −0.5 at 0 and the goal, reward 0, at 3 · 1; r_th = −1e-2
    is reached only near the goal."""
    near = -jnp.sum(thetas**2, axis=-1) - 0.5
    far = -jnp.sum((thetas - 3.0) ** 2, axis=-1)
    r = jnp.maximum(near, far)
    return r, r


def _slow_progress_reference(gen_rewards, start_reward, window, progress, threshold,
                             max_restarts=None):
    """NumPy statement of the rule: the generations after which a search restarts, from
    the highest task reward of each generation's candidates. R*_g is the run's running
    maximum (the first run starts at the start's reward, a restarted one at −inf);
    restart after generation g when g − 1 − W >= the run's start, the task is unsolved,
    and R*_g − R*_{g−W} < p (r_th − R*_g)."""
    restarts, hist, best, solved, run_start = [], [], start_reward, False, 0
    for g, m in enumerate(gen_rewards, start=1):
        best = max(best, m)
        hist.append(best)
        solved = solved or m >= threshold
        due = (g - 1 - window >= run_start and not solved
               and best - hist[g - 1 - window] < progress * (threshold - best))
        if due and (max_restarts is None or len(restarts) < max_restarts):
            restarts.append(g)
            best, run_start = -np.inf, g
    return restarts


def _trace_restarts(search, key, start_theta, params, threshold, restart):
    """Run ``search`` generation by generation (jitted): (highest reward of each
    generation's candidates, generations after which n_restarts grew, final carry)."""
    seen = []

    def objective(thetas):
        r, _ = _two_basins(thetas)
        jax.debug.callback(lambda x: seen.append(float(np.max(x))), r)
        return r, r

    start = _two_basins(start_theta[None])[0][0]
    carry = search.init(key, start_theta, params, (start, start), restart=restart)
    step = jax.jit(lambda c: search.generation(c, objective, params, threshold))
    restarts = []
    while int(carry.generation) < search.max_generations and not bool(carry.done):
        before = int(carry.n_restarts)
        carry = jax.block_until_ready(step(carry))
        if int(carry.n_restarts) > before:
            restarts.append(int(carry.generation))
    return seen, restarts, carry, float(start)


def test_slow_progress_restarts_where_the_reference_says(key):
    threshold, params, window = -1e-2, SearchParams(jnp.float32(0.05)), 10
    theta0 = jnp.full((F,), 0.3)  # in the local basin: R* creeps from −0.95 toward −0.5
    # (a) restarting near the goal: restarts at the reference's generations, then solved
    search = es_search(F, pop_size=8, max_generations=80, restart_window=window)
    near_goal = (jnp.full((F,), 2.5), SearchParams(jnp.float32(0.3)))
    seen, restarts, carry, r0 = _trace_restarts(search, key, theta0, params, threshold,
                                                near_goal)
    assert restarts == _slow_progress_reference(seen, r0, window, 0.5, threshold)
    assert restarts and restarts[0] > window + 1  # the first run crept for a while first
    assert float(carry.best_reward) >= threshold
    res = jax.jit(lambda k: search.run(k, _two_basins, theta0, params, threshold,
                                       (r0, r0), restart=near_goal))(key)
    assert bool(res.solved) and int(res.n_restarts) == len(restarts)
    assert int(res.n_generations) == len(seen) and int(res.n_rollouts) == 8 * len(seen)
    # (b) restarting in the local basin again: every run creeps; max_restarts caps them
    capped = es_search(F, pop_size=8, max_generations=80, restart_window=window,
                       max_restarts=2)
    local = (jnp.full((F,), 0.2), SearchParams(jnp.float32(0.05)))
    seen, restarts, carry, r0 = _trace_restarts(capped, key, theta0, params, threshold, local)
    assert restarts == _slow_progress_reference(seen, r0, window, 0.5, threshold, 2)
    assert len(restarts) == 2 and restarts[1] - restarts[0] > window  # a run waits W + 1
    assert len(_slow_progress_reference(seen, r0, window, 0.5, threshold)) > 2  # cap bit
    assert float(carry.best_reward) < threshold and len(seen) == 80
    # without the rule the search stays in the local basin
    stuck = es_search(F, pop_size=8, max_generations=80)
    res0 = jax.jit(lambda k: stuck.run(k, _two_basins, theta0, params, threshold,
                                       (r0, r0), restart=near_goal))(key)
    assert not bool(res0.solved) and int(res0.n_restarts) == 0
    # the options travel in the config, and a rebuilt search is the same search
    assert capped.config["restart_window"] == 10 and capped.config["max_restarts"] == 2
    assert "restart_window" not in stuck.config
    assert searches.make("cma_es", F, **capped.config).config == capped.config
    with pytest.raises(ValueError, match="needs a restart rule"):
        es_search(F, max_restarts=1)


def test_restart_defaults_agree():
    # the signatures' defaults are the RestartRule's (a search's config leaves them out)
    rule = RestartRule()
    for fn in (es_search, pg_search, make_search):
        params = inspect.signature(fn).parameters
        assert params["restart_window"].default == rule.window
        assert params["restart_progress"].default == rule.progress
        assert params["max_restarts"].default == rule.maximum


@pytest.mark.parametrize("kwargs,match", [({"num_dims": 0}, "num_dims"),
                                          ({"num_dims": 3, "pop_size": 1}, "pop_size"),
                                          ({"num_dims": 3, "max_generations": 0},
                                           "max_generations"),
                                          ({"num_dims": 3, "strategy": "bogus"}, "strategy"),
                                          ({"num_dims": 3, "restart_after": 0},
                                           "restart_after"),
                                          ({"num_dims": 3, "restart_window": 0},
                                           "restart_window"),
                                          ({"num_dims": 3, "max_generations": 20,
                                            "restart_window": 19}, "restart_window"),
                                          ({"num_dims": 3, "restart_progress": -1.0},
                                           "restart_progress"),
                                          ({"num_dims": 3, "max_restarts": 0},
                                           "max_restarts")])
def test_bad_sizes(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        es_search(**kwargs)
    with pytest.raises(ValueError, match="unknown search"):
        searches.make("bogus", 3)


def test_polish_never_trades_a_solved_result_for_a_nearer_unsolved_one(key):
    """With α > 0 the objective can prefer a candidate nearer the anchor whose task reward
    is below r_th; once solved, polishing must keep a solved best."""
    anchor = jnp.array([1.0, 0.0])

    def fn(thetas):  # R = −|θ|², R_α = R − 1·|θ − anchor|: its optimum |θ| = 0.5 fails r_th
        reward = -jnp.sum(thetas**2, axis=-1)
        return reward - jnp.linalg.norm(thetas - anchor, axis=-1), reward

    search = es_search(2, pop_size=8, max_generations=200, polish_generations=30)
    start = jnp.array([0.05, 0.05])
    obj0, r0 = fn(start[None])
    res = jax.jit(lambda k: search.run(k, fn, start, SearchParams(jnp.float32(0.3)), -1e-2,
                                       (obj0[0], r0[0])))(key)
    assert bool(res.solved) and float(res.reward) >= -1e-2


def test_solved_first_stops_at_the_first_success_and_equals_the_default_without_alpha(key):
    """solved_first ranks by (solves r_th, objective). R = −|θ|², R_α = R − 0.4|θ − (1, 0)|:
    the objective's optimum |θ| = 0.2 misses r_th = −0.1², so ranking by the objective
    alone never takes a solving candidate; solved_first stops at the first one."""
    anchor = jnp.array([1.0, 0.0])

    def fn(thetas):
        reward = -jnp.sum(thetas**2, axis=-1)
        return reward - 0.4 * jnp.linalg.norm(thetas - anchor, axis=-1), reward

    start = jnp.array([0.2, 0.0])
    obj0, r0 = fn(start[None])
    params = SearchParams(jnp.float32(0.1))
    results = {}
    for first in (False, True):
        search = es_search(2, pop_size=8, max_generations=60, solved_first=first)
        results[first] = jax.jit(lambda k, s=search: s.run(k, fn, start, params, -1e-2,
                                                          (obj0[0], r0[0])))(key)
    assert not bool(results[False].solved) and int(results[False].n_generations) == 60
    assert bool(results[True].solved) and int(results[True].n_generations) < 60
    assert float(jnp.sum(results[True].theta ** 2)) <= 1e-2
    # without regularization the two rankings agree bit for bit
    plain = es_search(F, pop_size=8, max_generations=150, solved_first=True)
    a = jax.jit(lambda k: run_sphere(k, jnp.ones(F), jnp.zeros(F), -1e-2))(key)
    b = jax.jit(lambda k: run_sphere(k, jnp.ones(F), jnp.zeros(F), -1e-2, search=plain))(key)
    assert int(a.n_generations) == int(b.n_generations)
    np.testing.assert_array_equal(a.theta, b.theta)
