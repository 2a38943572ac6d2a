"""CMA-ES policy search: thresholds, masking under vmap, bookkeeping, non-finite rewards."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps.search import default_pop_size, make_cma_search

F = 5
SEARCH = make_cma_search(F, pop_size=8, max_generations=150)


def sphere_objective(center):
    def fn(thetas):
        r = -jnp.sum((thetas - center) ** 2, axis=-1)
        return r, r

    return fn


def run_sphere(key, center, start, threshold, start_done=False):
    fn = sphere_objective(center)
    r0 = fn(start[None])[0][0]
    return SEARCH.run(key, fn, start, 0.5, threshold, (r0, r0), start_done)


def test_default_pop_size():
    assert default_pop_size(10) == 4 + int(np.floor(3 * np.log(10))) == 10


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
    res = jax.jit(lambda k: SEARCH.run(k, fn, jnp.zeros(F), 0.3, -1e-3, (r0, r0)))(key)
    assert bool(res.solved) and np.isfinite(res.reward) and np.all(np.isfinite(res.theta))


@pytest.mark.parametrize("kwargs,match", [({"num_dims": 0}, "num_dims"),
                                          ({"num_dims": 3, "pop_size": 1}, "pop_size"),
                                          ({"num_dims": 3, "max_generations": 0},
                                           "max_generations")])
def test_bad_sizes(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make_cma_search(**kwargs)
