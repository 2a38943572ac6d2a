"""The margin stage on one task against NumPy distances, and on a task whose solution is
an exact smooth function of τ (tests/_smooth.py): PS alone then solves the last third."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _smooth import TOLERANCE, make_smooth, solution_numpy

import jaxps
from jaxps import Job, TaskContext, es_search, make_task, skills, stages
from jaxps.search import SearchParams
from jaxps.stages.base import Parts

TASK = make_smooth()
R_TH = -(TOLERANCE**2)
SEARCH = es_search(4, max_generations=100)


_COMPILED = {}


def run_margin(key, theta, stage, tau=np.array([0.3, -0.4])):
    """((job, rollouts) after the stage, the job before) for θ (F,) solving τ or not;
    compiled once per stage setting."""
    def one(k, theta, tau):
        reward = TASK.rollout_reward(theta[None], tau)[0][0]
        ctx = TaskContext(Parts(TASK, None, SEARCH, 1), tau, theta, reward, jnp.bool_(True),
                          jnp.float32(1.0), jnp.float32(R_TH), SearchParams(jnp.float32(0.3)),
                          lambda t: theta, 1)
        job = Job(theta, reward, jnp.int32(0), jnp.bool_(False), jnp.float32(1e-3),
                  jnp.float32(0.02), jnp.int32(3), jnp.bool_(False), jnp.bool_(True), tau)
        return stage.run(k, job, ctx, None), job

    spec = tuple(sorted(stage.options.items()))
    if spec not in _COMPILED:
        _COMPILED[spec] = jax.jit(one)
    return _COMPILED[spec](key, theta, jnp.asarray(tau, jnp.float32))


def on_sphere(tau, radius, rng):
    direction = rng.normal(size=4)
    return jnp.asarray(solution_numpy(tau) + radius * direction / np.linalg.norm(direction),
                       jnp.float32)


@pytest.mark.parametrize("fraction", [0.5, 0.3])
def test_a_label_on_the_rim_moves_inside_the_margin(key, rng, fraction):
    tau = np.array([0.3, -0.4])
    theta = on_sphere(tau, 0.95 * TOLERANCE, rng)  # solved, on the rim
    (job, n), before = run_margin(key, theta, stages.label_margin(fraction, 40, 0.5), tau)
    error = np.linalg.norm(np.asarray(job.theta, np.float64) - solution_numpy(tau))
    assert error <= fraction * TOLERANCE * 1.001
    assert float(job.reward) >= float(before.reward)
    pop = SEARCH.pop_size
    assert 0 < int(n) <= 40 * pop and int(n) % pop == 0
    assert int(job.generations) == 3  # the margin's are not the solving searches'
    np.testing.assert_array_equal(job.label, before.label)  # the label's τ is unchanged


def test_margin_costs_nothing_inside_the_margin_or_where_unsolved(key, rng):
    tau = np.array([0.3, -0.4])
    stage = stages.label_margin(0.5, 10, 0.5)
    for radius in (0.3 * TOLERANCE, 2.0 * TOLERANCE):  # already inside / not solved
        theta = on_sphere(tau, radius, rng)
        (job, n), before = run_margin(key, theta, stage, tau)
        assert int(n) == 0 and int(job.generations) == 3
        np.testing.assert_array_equal(job.theta, before.theta)


def test_margin_with_a_small_cap_keeps_the_best_it_found(key, rng):
    tau = np.array([0.3, -0.4])
    theta = on_sphere(tau, 0.99 * TOLERANCE, rng)
    (job, n), before = run_margin(key, theta, stages.label_margin(0.1, 1, 0.5), tau)
    assert int(n) == SEARCH.pop_size  # one generation
    assert float(job.reward) >= float(before.reward) >= R_TH


def test_margin_rejects_bad_options_and_a_reward_without_an_error_scale():
    for bad in ({"error_fraction": 1.0}, {"error_fraction": 0.0}, {"generations": 0},
                {"sigma_fraction": 1.5}):
        with pytest.raises(ValueError, match="margin"):
            stages.label_margin(**bad)
    positive = make_task("up", [0.0], [1.0], jnp.zeros(2), 1.0, 0.1,
                         reward=lambda theta, tau: -jnp.sum(theta**2))
    with pytest.raises(ValueError, match="r_th < 0"):
        jaxps.make_learner(positive, plan=(stages.policy_search(), stages.label_margin()))
    assert stages.stage_spec(stages.make("margin", error_fraction=0.3)) == {
        "name": "margin", "error_fraction": 0.3, "generations": 5, "sigma_fraction": 0.5}


@pytest.mark.slow
def test_ps_alone_solves_the_last_third_of_a_smooth_task():
    """θ*(τ) exact and smooth (tests/_smooth.py), 90 tasks, 8 seeds from 2000 (chosen on
    seeds 0–7): with the GCV skill and labels within 0.3 tolerances PS alone solves ≥ 95 %
    of the last 30 training tasks before any search (median over seeds); the OS-ELM at
    γ = 1e-5 with labels on the rim stays far below."""
    plan_start = (stages.alpha_once_learned(), stages.home_start(), stages.uncertainty_sigma0(),
                  stages.policy_search())
    keys = jax.vmap(jax.random.key)(jnp.arange(2000, 2008))
    solved = {}
    for name, skill, plan in (
            ("gcv_margin", skills.make("gcv", TASK),
             (*plan_start, stages.label_margin(0.3, 10, 0.5))),
            ("elm", jaxps.elm_skill(TASK), plan_start)):
        learner = jaxps.make_learner(TASK, skill, SEARCH, plan=plan,
                                     config=jaxps.LearnerConfig(90, 20))
        _, rec = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(
            keys, jaxps.make_params(learner, alpha=1e-3))
        solved[name] = float(np.median(np.mean(np.asarray(rec.r_ps[:, 60:]) >= R_TH, axis=1)))
    print("last third solved by θ_PS (median of 8 seeds):", solved)
    assert solved["gcv_margin"] >= 0.95
    assert solved["elm"] < 0.8
