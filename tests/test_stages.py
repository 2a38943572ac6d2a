"""The stages of a plan (``jaxps.stages``): starts, the manifold search, α and σ₀ from
what PS knows, hindsight labels, a stage of a user's own, and every preset's accounting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, SKILL, TASK

from jaxps import (
    Job,
    Stage,
    TaskContext,
    load_skill,
    make_learner,
    make_params,
    nearest_skill,
    sample_tasks,
    save_skill,
    stages,
    tiled_skill,
)
from jaxps.learner import scratch
from jaxps.stages import try_start
from jaxps.stages.sigma0 import Corrections, averaged_in, sigma_from

SEARCH_STAGE = stages.policy_search()


def _learner(*plan, skill=SKILL, task=TASK, search=SEARCH):
    return make_learner(task, skill, search, config=CONFIG, plan=(*plan, SEARCH_STAGE))


# A stage of a user's own, defined here, with no edit under jaxps/: where PS fails, start
# from the previous solved task's θ* (its state: that θ*, and whether there is one).
def previous_start() -> Stage:
    def init(key, parts):
        return jnp.zeros(parts.task.num_params), jnp.bool_(False)

    def run(key, job: Job, ctx: TaskContext, state):
        theta, some = state
        return try_start(job, ctx, theta, (job.reward < ctx.threshold) & some,
                         from_home=False)

    def learn(state, job: Job, ctx: TaskContext, into_ps):
        solved = job.reward >= ctx.threshold
        return (jnp.where(solved, job.theta, state[0]), state[1] | solved)

    return Stage("previous", run, init=init, learn=learn)


def test_a_stage_of_ones_own_runs_in_a_learner(key):
    learner = _learner(previous_start())
    assert learner.stage_names == ("ps", "previous", "search")
    state, hist = jax.jit(learner.run)(key, PARAMS)
    by_stage = np.asarray(hist.rollouts_by_stage)
    np.testing.assert_array_equal(hist.rollouts, by_stage.sum(axis=1))
    np.testing.assert_array_equal(by_stage[:, 2], hist.generations * 6)
    solved = np.asarray(hist.r_opt) >= float(PARAMS.reward_threshold)
    ps_failed = np.asarray(hist.r_ps) < float(PARAMS.reward_threshold)
    after_a_solution = np.cumsum(solved) - solved > 0
    # one rollout of the previous θ* exactly where PS failed after a solved task
    np.testing.assert_array_equal(by_stage[:, 1], ps_failed & after_a_solution)
    won = np.asarray(hist.source) == 1
    assert not np.any(won & ~(ps_failed & after_a_solution))
    state_theta, some = state.stages[0]
    assert bool(some)
    np.testing.assert_array_equal(state_theta, np.asarray(hist.theta_opt)[solved][-1])


def test_a_start_from_home_is_rolled_out_where_ps_fails_and_knows_something(key):
    learner = _learner(stages.home_start())
    _, hist = jax.jit(learner.run)(key, PARAMS)
    ps_failed = np.asarray(hist.r_ps) < float(PARAMS.reward_threshold)
    known = np.cumsum(hist.consolidated) - np.asarray(hist.consolidated) > 0
    np.testing.assert_array_equal(hist.rollouts_by_stage[:, 1], ps_failed & known)
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1 + (ps_failed & known))
    assert not np.any((np.asarray(hist.source) == 1) & ~(ps_failed & known))


def test_a_start_from_the_nearest_solved_task_reuses_its_theta(key, tmp_path):
    """A PS that cannot learn (γ = 1e6: θ_PS stays near home) fails the same task again,
    and the θ* remembered from its first solution solves it: 2 rollouts (θ_PS and the
    nearest θ*), no search; the memory travels with a saved skill."""
    learner = _learner(stages.nearest_start())
    params = PARAMS._replace(skill=PARAMS.skill._replace(ridge=jnp.float32(1e6)))
    tau = jnp.asarray([0.5, 0.2], jnp.float32)
    _, eval_taus = sample_tasks(learner, jax.random.key(1))
    state, hist = jax.jit(learner.run_tasks)(learner.init(key, params), jnp.stack([tau] * 3),
                                             eval_taus, params)
    assert int(hist.generations[0]) > 0 and int(hist.source[0]) == 0  # memory empty
    assert int(hist.rollouts[0]) == int(hist.generations[0]) * 6 + 1
    assert np.all(hist.r_ps[1:] < float(params.reward_threshold))
    np.testing.assert_array_equal(hist.rollouts[1:], 2)
    np.testing.assert_array_equal(hist.generations[1:], 0)
    np.testing.assert_array_equal(hist.source[1:], 1)
    assert np.all(hist.consolidated)
    np.testing.assert_array_equal(hist.theta_opt[1], hist.theta_opt[0])
    memory = state.stages[0]
    assert int(memory.count) == 3
    save_skill(tmp_path / "s.npz", learner, state)
    loaded_learner, loaded, _ = load_skill(tmp_path / "s.npz", task=TASK)
    assert loaded_learner.stage_names == learner.stage_names
    jax.tree.map(np.testing.assert_array_equal, loaded.stages[0], memory)


def test_a_tiled_skill_is_empty_cell_by_cell(key):
    """With a tiled skill, "PS knows nothing at τ" is decided in τ's cell (Skill.count): the
    first task of a second cell skips the manifold search although another cell has
    learned (its manifold points belong to the other cell), and the memory of solved tasks
    is tiled too (no nearest θ* from the other cell, no rollout paid)."""
    skill = tiled_skill(TASK, cells=(2, 1), n_hidden=8)
    learner = _learner(stages.nearest_start(), stages.manifold_search(1), skill=skill)
    taus = jnp.asarray([[0.45, 0.2], [0.55, 0.2]], jnp.float32)  # cell 0, then cell 1
    _, eval_taus = sample_tasks(learner, jax.random.key(1))
    _, hist = jax.jit(learner.run_tasks)(learner.init(key, PARAMS), taus, eval_taus, PARAMS)
    assert np.all(hist.consolidated) and np.all(hist.generations > 0)
    np.testing.assert_array_equal(hist.rollouts_by_stage[:, 1:3], 0)
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1)


@pytest.mark.parametrize("pop_size,per_generation", [(None, 6), (4, 4)])
def test_the_manifold_search_counts_its_rollouts(key, pop_size, per_generation):
    """The manifold stage runs only where PS fails and knows something, in whole
    generations of ``pop_size`` rollouts (None: 4 + ⌊3 ln E⌋ = 6)."""
    learner = _learner(stages.manifold_search(2, pop_size=pop_size))
    _, hist = jax.jit(learner.run)(key, PARAMS)
    manifold = np.asarray(hist.rollouts_by_stage[:, 1])
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1 + manifold)
    assert np.all(manifold % per_generation == 0) and manifold.sum() > 0
    assert np.all(manifold <= 2 * per_generation)
    ps_solved = np.asarray(hist.r_ps) >= float(PARAMS.reward_threshold)
    assert np.all(manifold[ps_solved] == 0)
    assert manifold[0] == 0 and not ps_solved[0]  # an empty skill's manifold is one point
    won = np.asarray(hist.source) == 1
    assert np.all(manifold[won] > 0)
    with pytest.raises((TypeError, ValueError), match="manifold generations"):
        stages.manifold_search(-1)


def test_alpha_once_learned_leaves_the_first_search_unregularized(key):
    """The first task (empty PS, θ_PS = home) is searched as with α = 0; later tasks are
    regularized again."""
    once = _learner(stages.alpha_once_learned())
    strong = PARAMS._replace(alpha=jnp.float32(0.3))
    _, a = jax.jit(once.run)(key, strong)
    _, b = jax.jit(LEARNER.run)(key, PARAMS._replace(alpha=jnp.float32(0.0)))
    _, c = jax.jit(LEARNER.run)(key, strong)
    assert int(a.generations[0]) > 0
    np.testing.assert_array_equal(a.rollouts[0], b.rollouts[0])
    np.testing.assert_allclose(a.theta_opt[0], b.theta_opt[0], rtol=1e-6, atol=1e-7)
    assert not np.allclose(a.theta_opt[0], c.theta_opt[0])  # the thesis regularizes task 1
    assert not np.array_equal(a.rollouts[1:], b.rollouts[1:])  # α is back from task 2 on


def _sigma_reference(history, sigma_search, min_fraction, rate=0.3):
    """NumPy: σ₀ before each task from (θ*, θ_PS, u, learned) of the tasks before it."""
    r2 = u_bar = None
    out = []
    for theta, theta_ps, u, learned in history:
        if r2 is None:
            out.append(sigma_search)
        else:
            sigma = 2 * np.sqrt(r2) * np.sqrt(u / u_bar)
            out.append(float(np.clip(sigma, min_fraction * sigma_search, sigma_search)))
        if learned:
            d2 = float(np.mean((theta - theta_ps) ** 2))
            r2 = d2 if r2 is None else (1 - rate) * r2 + rate * d2
            u_bar = u if u_bar is None else (1 - rate) * u_bar + rate * u
    return out


def test_sigma0_from_the_uncertainty_matches_a_numpy_reference(rng):
    history = [(rng.normal(size=4), rng.normal(size=4), float(rng.uniform(0.1, 2)),
                bool(rng.uniform() < 0.7)) for _ in range(8)]
    stats = Corrections(jnp.float32(0.0), jnp.float32(0.0), jnp.int32(0), jnp.int32(0))
    got = []
    for theta, theta_ps, u, learned in history:
        got.append(float(sigma_from(stats, jnp.float32(u), jnp.float32(0.1), 0.05)))
        if learned:
            stats = averaged_in(stats, jnp.asarray(theta, jnp.float32),
                                jnp.asarray(theta_ps, jnp.float32), jnp.float32(u))
    np.testing.assert_allclose(got, _sigma_reference(history, 0.1, 0.05), rtol=1e-5)


def test_the_sigma0_stage_sets_the_searches_sigma0_and_costs_nothing(key):
    learner = _learner(stages.home_start(), stages.uncertainty_sigma0(0.05))
    _, hist = jax.jit(learner.run)(key, PARAMS)
    np.testing.assert_array_equal(hist.rollouts_by_stage[:, 2], 0)
    sigma = np.asarray(hist.sigma0)
    assert np.all(sigma <= 0.1 + 1e-7) and np.all(sigma >= 0.1 * 0.05 - 1e-7)
    assert sigma[0] == pytest.approx(0.1) and np.any(sigma < 0.1 - 1e-6)
    from_home = np.asarray(hist.source) == 1  # a search from home keeps the search's σ₀
    np.testing.assert_allclose(sigma[from_home], 0.1)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="min_fraction"):
            stages.uncertainty_sigma0(bad)


def _hand_of_tiny_arm(thetas):
    """NumPy forward kinematics of the tests' 4-link arm (links of 0.25 m): (N, 2)."""
    phi = np.cumsum(np.asarray(thetas), axis=1)
    return np.stack([np.cos(phi).sum(1), np.sin(phi).sum(1)], axis=1) / 4


def _hindsight(skill, task=TASK, *first):
    return make_learner(task, skill, SEARCH, config=CONFIG,
                        plan=(*first, SEARCH_STAGE, stages.hindsight_label()))


def test_hindsight_labels_consolidate_at_the_achieved_task(key):
    """A nearest-neighbour skill stores θ* at the task it reaches (the hand of a NumPy
    forward-kinematics reference), not at the target τ it was searched for."""
    skill = nearest_skill(TASK, capacity=CONFIG.n_train_tasks)
    learner = _hindsight(skill)
    state, hist = jax.jit(learner.run)(key, PARAMS)
    consolidated = np.asarray(hist.consolidated)
    count = int(state.ps.count)
    assert count == consolidated.sum() > 0
    taus, offsets = np.asarray(state.ps.taus[:count]), np.asarray(state.ps.offsets[:count])
    home = np.asarray(TASK.theta_home)
    np.testing.assert_allclose(offsets, np.asarray(hist.theta_opt)[consolidated] - home,
                               atol=1e-6)
    hand = _hand_of_tiny_arm(home + offsets)
    np.testing.assert_allclose(taus, hand, atol=1e-5)
    np.testing.assert_allclose(np.asarray(hist.label)[consolidated], hand, atol=1e-5)
    missed = np.linalg.norm(hand - np.asarray(hist.tau)[consolidated], axis=1)
    assert np.all(missed <= 0.03 + 1e-6) and np.max(missed) > 1e-3  # within r_th, not τ
    plain, plain_hist = jax.jit(make_learner(TASK, skill, SEARCH, config=CONFIG).run)(
        key, PARAMS)
    stored = np.asarray(plain_hist.consolidated)
    np.testing.assert_array_equal(plain.ps.taus[:stored.sum()],
                                  np.asarray(plain_hist.tau)[stored])
    # an outcome the reward does not confirm (1 m off): the label stays τ; the memory of
    # solved tasks (nearest_start) gets the same labels as the skill
    wrong = TASK._replace(outcome=lambda theta: TASK.outcome(theta) + 1.0)
    for task in (wrong, TASK):
        state, hist = jax.jit(_hindsight(skill, task, stages.nearest_start()).run)(key, PARAMS)
        stored = np.asarray(hist.consolidated)
        labels = (np.asarray(hist.tau)[stored] if task is wrong
                  else _hand_of_tiny_arm(np.asarray(hist.theta_opt)[stored]))
        for part in (state.ps, state.stages[0]):
            np.testing.assert_allclose(part.taus[:stored.sum()], labels, atol=1e-5)
    for bad, match in ((None, "has none"), (5, "must be a function"),
                       (lambda theta: theta, "outcome must map")):
        with pytest.raises(ValueError, match=match):
            _hindsight(skill, TASK._replace(outcome=bad))


def test_plans_are_data_and_stages_are_registered():
    spec = [{"name": "home"}, {"name": "manifold", "generations": 3, "sigma": 0.05,
                               "pop_size": None}, {"name": "search", "give_up_window": None}]
    plan = stages.build_plan(spec)
    assert [stages.stage_spec(s) for s in plan] == spec
    with pytest.raises(ValueError, match="unknown stage"):
        stages.build_plan([{"name": "nope"}])
    with pytest.raises(ValueError, match="already registered"):
        stages.register("search", stages.policy_search)
    with pytest.raises(ValueError, match="a plan spec"):
        stages.build_plan({"name": "search"})


def _check_accounting(learner, hist):
    """Every column of rollouts_by_stage counts what its stage does."""
    by = {n: np.asarray(hist.rollouts_by_stage[..., i])
          for i, n in enumerate(learner.stage_names)}
    np.testing.assert_array_equal(hist.rollouts, np.asarray(hist.rollouts_by_stage).sum(-1))
    np.testing.assert_array_equal(by.pop("ps"), 1)
    pop = learner.search.pop_size
    generations = by.pop("search") // pop
    for name in ("home", "nearest"):
        assert set(np.unique(by.pop(name, 0))) <= {0, 1}
    for name in ("alpha_once_learned", "sigma0"):
        np.testing.assert_array_equal(by.pop(name, 0), 0)
    solved = np.asarray(hist.r_opt) >= learner.task.reward_threshold
    np.testing.assert_array_equal(by.pop("hindsight", solved), solved)  # R(θ*; τ′) once
    assert np.all(by.pop("manifold", 0) % 4 == 0)
    subspace_pop = 4 + int(3 * np.log(7))  # reaching's 7 goal offsets
    assert np.all(by.pop("subspace", 0) % subspace_pop == 0)
    retry = by.pop("retry", np.zeros_like(generations))
    assert np.all((retry - (retry > 0)) % (2 * pop) == 0)
    generations = generations + (retry - (retry > 0)) // (2 * pop)
    fallback = by.pop("fallback", np.zeros_like(generations))
    assert not by  # every stage's column is checked
    if not np.any(fallback):  # (a fallback's column mixes its subspace and full space)
        np.testing.assert_array_equal(generations, hist.generations)
    assert np.all(np.isin(np.asarray(hist.source), np.arange(len(learner.stage_names))))


@pytest.mark.parametrize("name", ["planar-arm", "planar-arm-efficient", "reaching",
                                  "reaching-gpu", "reaching-thesis"])
def test_every_preset_counts_every_rollout_by_stage(key, name):
    import dataclasses

    from jaxps import LearnerConfig
    from jaxps.app.presets import get_experiment

    exp = get_experiment(name)
    if exp.task["name"] == "reaching":
        exp = exp.with_task(n_steps=20)
    at_once = 3 if exp.config.tasks_at_once > 1 else 1  # (the 3 tasks as one group)
    exp = dataclasses.replace(exp, config=LearnerConfig(n_train_tasks=3, n_eval_tasks=2,
                                                        tasks_at_once=at_once))
    learner = exp.build()
    rows = []
    counted = _counting(learner, rows)
    params = make_params(learner, alpha=exp.alphas[-1], **exp.params)
    _, hist = jax.jit(counted.run)(key, params)
    _check_accounting(learner, hist)
    # an independent counter: the rows the simulator ran are the counted rollouts and the
    # held-out evaluations (M = 2 after each of the 3 tasks)
    assert sum(rows) == int(np.sum(hist.rollouts)) + 3 * 2
    rows.clear()
    reference = _counting(exp.reference_learner(), rows)
    taus = jnp.asarray(hist.tau)
    result = jax.jit(lambda k: scratch(reference, k, taus, params))(key)
    assert sum(rows) == int(np.sum(result.n_rollouts))  # home's start rollout included


def _counting(learner, rows):
    """The learner with its task's rollouts counted on the host, an entry of ``rows`` per
    rollout call (every learner of a vmapped batch in one): its rows that run. A row whose
    θ is NaN is not due (``rollout_where``, a stopped search under vmap) and not run."""
    task = learner.task
    inner = task.rollout_reward

    def host(due):
        rows.append(int(np.sum(due)))
        return np.zeros(due.shape, np.float32)

    def rollout_reward(thetas, tau):
        # (τ in it too: a θ that vmap does not batch, home, is still one row per learner)
        due = jnp.all(jnp.isfinite(thetas), axis=-1) & jnp.all(jnp.isfinite(tau))
        zero = jax.pure_callback(host, jax.ShapeDtypeStruct(due.shape, jnp.float32), due,
                                 vmap_method="expand_dims")
        reward, info = inner(thetas, tau)  # (a pure callback whose output is unused is dropped)
        return reward + zero, info._replace(error=info.error + zero)

    return make_learner(task._replace(rollout_reward=rollout_reward), learner.skill,
                        learner.search, plan=learner.plan, config=learner.config)
