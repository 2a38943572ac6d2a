"""The reference, CMA-ES from home on the learners' tasks: what it searches on, its keys
in chunks, and its cache file checked against what a search can produce."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS

from jaxps import io, make_batch, make_params, run_scratch
from jaxps.learner import scratch
from jaxps.runner import concat_tasks, run_scratch_tasks

N_SEEDS = 2


@pytest.fixture(scope="module")
def batch():
    return make_batch(LEARNER, 0, N_SEEDS, make_params(LEARNER, alpha=1e-3, ridge=1e-4,
                                                        sigma0=0.1))


def _unregularized(learner, key, taus, params):
    """The reference written out: CMA-ES from home on R alone, its home rollout counted."""
    task, search = learner.task, learner.search
    home = task.theta_home

    def one(k, tau):
        def objective(thetas):
            reward = task.rollout_reward(thetas, tau)[0]
            return reward, reward

        r_home = task.rollout_reward(home[None], tau)[0][0]
        result = search.run(k, objective, home, params.search, params.reward_threshold,
                            (r_home, r_home))
        return result._replace(n_rollouts=result.n_rollouts + 1)

    return jax.vmap(one)(jax.random.split(key, taus.shape[0]), taus)


def test_the_reference_searches_on_the_task_reward_alone_whatever_the_alpha(key):
    """The learners' α does not reach the reference: at α = 0.5 it equals a search on R
    alone, written out here, rollout for rollout (home's start included; θ* up to float
    rounding: the two are different compiled programs)."""
    taus = LEARNER.task.sample_train(key, 3)
    strong = PARAMS._replace(alpha=jnp.float32(0.5))
    got = jax.jit(lambda k: scratch(LEARNER, k, taus, strong))(key)
    want = jax.jit(lambda k: _unregularized(LEARNER, k, taus, strong))(key)
    np.testing.assert_array_equal(got.n_rollouts, want.n_rollouts)
    np.testing.assert_allclose(got.theta, want.theta, rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(got.n_rollouts) == np.asarray(got.n_generations) * 6 + 1)


def test_the_chunked_reference_equals_the_reference_in_one_call(batch):
    """Task i of a seed draws the same key in chunks as in one call (a chunk reusing the
    first chunk's keys differs here)."""
    whole = run_scratch(LEARNER, batch, 1, seed=0)
    parts = [run_scratch_tasks(LEARNER, batch, 1, 0, a, a + 2) for a in (0, 2, 4)]
    chunked = concat_tasks(parts)
    np.testing.assert_array_equal(chunked.n_rollouts, whole.n_rollouts)
    np.testing.assert_array_equal(chunked.theta, whole.theta)
    assert len({tuple(p.n_rollouts.ravel()) for p in parts}) > 1  # the chunks differ


def _tampered(tmp_path, batch, **changes):
    result = run_scratch_tasks(LEARNER, batch, 1, 0, 0, 2)
    fields = {f: np.array(v) for f, v in result._asdict().items()}
    for name, change in changes.items():
        fields[name] = change(fields[name])
    path = tmp_path / "reference.npz"
    io.save_reference(path, 2, type(result)(**fields), {"id": 1})
    return path


@pytest.mark.parametrize("field,change,needle", [
    ("n_rollouts", lambda v: v * 0 - 1000, "n_rollouts are not non-negative integers"),
    ("n_rollouts", lambda v: v.astype(np.float32), "n_rollouts are not non-negative"),
    ("reward", lambda v: v * np.nan, "reward are NaN"),
    ("theta", lambda v: v + np.inf, "theta are not finite"),
    ("n_generations", lambda v: v + 10_000, "n_rollouts are fewer than its generations"),
])
def test_a_reference_file_is_checked_against_what_a_search_makes(tmp_path, batch, field,
                                                                 change, needle):
    path = _tampered(tmp_path, batch, **{field: change})
    with pytest.raises(ValueError, match=needle):
        io.load_reference(path, {"id": 1}, 6)


def test_an_intact_reference_file_loads_as_written(tmp_path, batch):
    path = _tampered(tmp_path, batch)
    done, fields = io.load_reference(path, {"id": 1}, 6)
    assert done == 2 and fields["n_rollouts"].shape == (N_SEEDS, 2)
    assert io.load_reference(path, {"id": 2}, 6) is None  # another reference's: not used
