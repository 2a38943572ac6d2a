"""Policy searches: thresholds, masking under vmap, bookkeeping, non-finite rewards, every
search on a shifted sphere and a rotated ellipsoid, polishing, σ₀ resolved once."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import search as searches
from jaxps.search import SearchParams, default_pop_size, es_search, pg_search, search_params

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
        return search.run(key, fn, jnp.zeros(6), search_params(search), threshold, (r0, r0))

    for objective in (sphere_objective, ellipsoid_objective):
        res = jax.jit(jax.vmap(lambda k, c, o=objective: solve(k, c, o)))(keys, centers)
        assert np.all(res.solved), (name, objective.__name__, res.reward, res.n_generations)
        np.testing.assert_array_equal(res.n_rollouts, res.n_generations * 16)


def test_pg_search_with_adam_reaches_1e6_on_a_10d_sphere():
    search = pg_search(10, pop_size=16, max_generations=1000, sigma0=0.5)
    centers = jax.random.uniform(jax.random.key(5), (3, 10), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.key(6), 3)
    run = jax.vmap(lambda k, c: run_sphere(k, c, jnp.zeros(10), -1e-6, search=search,
                                           params=search_params(search)))
    res = jax.jit(run)(keys, centers)
    assert np.all(res.solved) and np.all(-res.reward <= 1e-6), res.reward


def test_polish_goes_on_after_the_threshold(key):
    """5 more generations after r_th, counted, and never a worse result."""
    plain = es_search(F, pop_size=8, max_generations=150)
    polished = es_search(F, pop_size=8, max_generations=150, polish_generations=5)
    center = jnp.ones(F)
    a = jax.jit(lambda k: run_sphere(k, center, jnp.zeros(F), -1e-2, search=plain))(key)
    b = jax.jit(lambda k: run_sphere(k, center, jnp.zeros(F), -1e-2, search=polished))(key)
    assert int(b.n_generations) == int(a.n_generations) + 5 and float(b.reward) >= float(a.reward)
    assert int(b.n_rollouts) == 8 * int(b.n_generations)


def test_sigma0_is_resolved_in_one_place():
    """``search_params``: a σ₀ given, else the search's option, else the task's."""
    from _tiny import TASK

    own = es_search(F, sigma0=0.05)
    assert float(search_params(own, TASK).sigma0) == pytest.approx(0.05)
    assert float(search_params(own, TASK, sigma0=0.2).sigma0) == pytest.approx(0.2)
    assert float(search_params(SEARCH, TASK).sigma0) == pytest.approx(TASK.sigma0)
    with pytest.raises(ValueError, match="no sigma0 option"):
        search_params(SEARCH)


@pytest.mark.parametrize("kwargs,match", [({"num_dims": 0}, "num_dims"),
                                          ({"num_dims": 3, "pop_size": 1}, "pop_size"),
                                          ({"num_dims": 3, "max_generations": 0},
                                           "max_generations"),
                                          ({"num_dims": 3, "strategy": "bogus"}, "strategy"),
                                          ({"num_dims": 3, "solved_first": "no"},
                                           "solved_first"),
                                          ({"num_dims": 3, "polish_generations": -1},
                                           "polish_generations")])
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
