"""The tiled skill against sub-skills trained by hand on each cell's stretched tasks, and
the manifold stage on a skill whose manifold holds the solution."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import Job, TaskContext, elm_skill, es_search, make_task, stages, tiled_skill
from jaxps.search import SearchParams
from jaxps.stages.base import Parts

LOW, HIGH = np.array([0.0, -1.0]), np.array([2.0, 1.0])
TASK = make_task("plane", LOW, HIGH, np.zeros(3), -1e-4, 0.1,
                 reward=lambda theta, tau: -jnp.sum((theta - jnp.r_[tau, 0.0]) ** 2))
CELLS = (2, 3)


def numpy_cell(tau):
    """(flat cell index, τ in its cell stretched to the box), written from the docstring."""
    u = (np.asarray(tau, np.float64) - LOW) / (HIGH - LOW)
    idx = np.minimum(np.floor(u * CELLS), np.array(CELLS) - 1).astype(int)
    return idx[0] * CELLS[1] + idx[1], LOW + (u * CELLS - idx) * (HIGH - LOW)


def test_tiled_skill_equals_one_sub_skill_per_cell(key, rng):
    tiled = tiled_skill(TASK, cells=CELLS, n_hidden=6)
    base = elm_skill(TASK, n_hidden=6)
    params = tiled.default_params._replace(ridge=jnp.float32(1e-2))  # well conditioned in f32
    taus = LOW + rng.uniform(size=(40, 2)) * (HIGH - LOW)
    offsets = rng.normal(size=(40, 3)).astype(np.float32)
    state = tiled.init(key, params)
    for tau, off in zip(taus, offsets, strict=True):
        state = tiled.update(state, jnp.asarray(tau, jnp.float32), jnp.asarray(off), params)
    # the reference: C independent base skills with the keys the tiled one splits
    subs = [base.init(k, params) for k in jax.random.split(key, 6)]
    for tau, off in zip(taus, offsets, strict=True):
        c, local = numpy_cell(tau)
        subs[c] = base.update(subs[c], jnp.asarray(local, jnp.float32), jnp.asarray(off), params)
    probe = LOW + rng.uniform(size=(20, 2)) * (HIGH - LOW)
    for tau in probe:
        c, local = numpy_cell(tau)
        local = jnp.asarray(local, jnp.float32)
        np.testing.assert_allclose(tiled.predict(state, jnp.asarray(tau, jnp.float32)),
                                   base.predict(subs[c], local), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(tiled.uncertainty(state, jnp.asarray(tau, jnp.float32)),
                                   base.uncertainty(subs[c], local), rtol=1e-4)
        # count: the pairs consolidated in τ's own cell (the sub-skill's n_updates)
        assert int(tiled.count(state, jnp.asarray(tau, jnp.float32))) == int(subs[c].n_updates)
    assert int(tiled.count(tiled.init(key, params), jnp.asarray(LOW, jnp.float32))) == 0
    norms = np.array([base.complexity(s) for s in subs])
    np.testing.assert_allclose(tiled.complexity(state), np.sqrt(np.sum(norms**2)), rtol=1e-5)
    assert int(np.sum(norms > 0)) == 6  # 40 random tasks reached every cell


def test_tiled_skill_rejects_bad_cells():
    with pytest.raises(ValueError, match="one count per task dimension"):
        tiled_skill(TASK, cells=(2,))
    with pytest.raises(ValueError, match="cells"):
        tiled_skill(TASK, cells=(0, 2))
    with pytest.raises(ValueError, match="base"):
        tiled_skill(TASK, base="gp")


def test_manifold_stage_finds_the_task_a_biased_skill_solves(key):
    """PS(τ′) = (τ′ + shift, 0): PS(τ) misses τ by the shift, PS(τ − shift) solves it; the
    stage, run alone on one task, moves the job's start there and counts its rollouts."""
    shift = jnp.array([0.3, -0.2])
    stage = stages.manifold_search(generations=40, sigma=0.1)
    tau = jnp.array([1.0, 0.2])
    predict = lambda t: jnp.r_[t + shift, 0.0]  # noqa: E731
    theta_ps = predict(tau)
    r_ps = TASK.rollout_reward(theta_ps[None], tau)[0][0]

    def run(k, known):
        ctx = TaskContext(Parts(TASK, None, es_search(3), 1), tau, theta_ps, r_ps,
                          jnp.bool_(known), jnp.float32(1.0), jnp.float32(TASK.reward_threshold),
                          SearchParams(jnp.float32(0.1)), predict, 3)
        job = Job(theta_ps, r_ps, jnp.int32(0), jnp.bool_(False), jnp.float32(0.0),
                  jnp.float32(0.1), jnp.int32(0), jnp.bool_(False), jnp.bool_(True), tau)
        return stage.run(k, job, ctx, None)

    job, n = jax.jit(lambda k: run(k, True))(key)
    pop = 4 + int(3 * np.log(2))
    assert float(job.reward) >= TASK.reward_threshold and 0 < int(n) < 40 * pop
    assert int(n) % pop == 0 and int(job.source) == 3
    np.testing.assert_allclose(job.theta[:2], tau, atol=1e-2)
    skipped, n0 = run(key, False)  # PS knows nothing at τ: no manifold to search
    assert int(n0) == 0 and int(skipped.source) == 0
    np.testing.assert_allclose(skipped.theta, theta_ps, atol=1e-6)
    with pytest.raises(ValueError, match="manifold generations"):
        stages.manifold_search(generations=0, sigma=0.1)
