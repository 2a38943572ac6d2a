"""The bootstrapping learner: loop vs scan, consolidation rule, modes, recompiles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, SKILL, TASK

from jaxps import es_search, make_learner, make_params, sample_tasks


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
    # bookkeeping: rollouts = generations * pop + the PS check; first task starts from home
    np.testing.assert_array_equal(scanned.rollouts, scanned.generations * 6 + 1)
    assert scanned.rollouts.shape == (6,) and scanned.theta_opt.shape == (6, 4)


def test_only_successful_results_are_consolidated(key):
    # An unreachable threshold: no search succeeds, so PS must stay untouched.
    params = PARAMS._replace(reward_threshold=jnp.float32(1.0))
    state, hist = jax.jit(LEARNER.run)(key, params)
    assert not np.any(hist.consolidated)
    assert np.all(np.asarray(state.ps.w_out) == 0.0) and int(state.ps.n_updates) == 0
    np.testing.assert_array_equal(hist.rollouts, 40 * 6 + 1)
    # A reachable one: consolidated exactly when r_opt >= r_th
    state, hist = jax.jit(LEARNER.run)(key, PARAMS)
    np.testing.assert_array_equal(hist.consolidated, hist.r_opt >= PARAMS.reward_threshold)
    assert int(state.ps.n_updates) == int(np.sum(hist.consolidated)) > 0


def test_mode_always_optimizes_every_task(key):
    learner = make_learner(TASK, CONFIG._replace(mode="always"), SKILL, SEARCH)
    _, hist = jax.jit(learner.run)(key, PARAMS)
    assert np.all(hist.generations >= 1)
    _, hist_default = jax.jit(LEARNER.run)(key, PARAMS)
    skipped = hist_default.r_ps >= PARAMS.reward_threshold
    np.testing.assert_array_equal(hist_default.generations[skipped], 0)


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
                                          ({"reward_threshold": float("nan")},
                                           "reward_threshold")])
def test_bad_params(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_params(LEARNER, **kwargs)


def test_bad_config():
    with pytest.raises(ValueError, match="mode"):
        make_learner(TASK, CONFIG._replace(mode="sometimes"), SKILL, SEARCH)
    with pytest.raises(ValueError, match="F=5"):
        make_learner(TASK, CONFIG, SKILL, es_search(5))
    with pytest.raises(ValueError, match="unknown params"):
        make_params(LEARNER, learning_rate=0.1)


def test_warm_start_options_count_every_rollout(key):
    """start_from_home: the home rollout counts when PS failed; mode "always" too."""
    for mode in ("when_ps_fails", "always"):
        config = CONFIG._replace(mode=mode, start_from_home=True, sigma0_rule="uncertainty")
        learner = make_learner(TASK, config, SKILL, SEARCH)
        _, hist = jax.jit(learner.run)(key, PARAMS)
        searched = np.asarray(hist.generations) > 0
        checks = np.where(searched | (mode == "always"), 2, 1)
        np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + checks)
        assert hist.from_home.dtype == bool and not np.any(hist.from_home & ~searched)
        assert np.all(hist.sigma0 <= 0.1 + 1e-7) and np.all(hist.sigma0 >= 0.1 * 0.05 - 1e-7)


@pytest.mark.parametrize("pop_size,rollouts_per_generation", [(None, 6), (4, 4)])
def test_hybrid_search_counts_its_manifold_rollouts(key, pop_size, rollouts_per_generation):
    """manifold_generations: stage one runs only where PS fails, in whole generations of
    ``manifold_pop_size`` rollouts (None: 4 + ⌊3 ln E⌋ = 6), and every one of its rollouts
    is in ``rollouts``."""
    config = CONFIG._replace(manifold_generations=2, manifold_pop_size=pop_size)
    learner = make_learner(TASK, config, SKILL, SEARCH)
    _, hist = jax.jit(learner.run)(key, PARAMS)
    manifold = np.asarray(hist.manifold_rollouts)
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1 + manifold)
    assert np.all(manifold % rollouts_per_generation == 0) and manifold.sum() > 0
    assert np.all(manifold <= 2 * rollouts_per_generation)
    ps_solved = np.asarray(hist.r_ps) >= float(PARAMS.reward_threshold)
    assert np.all(manifold[ps_solved] == 0)
    assert manifold[0] == 0 and not ps_solved[0]  # an empty skill's manifold is one point
    with pytest.raises(ValueError, match="manifold_generations"):
        make_learner(TASK, CONFIG._replace(manifold_generations=-1), SKILL, SEARCH)


def test_alpha_once_learned_leaves_the_first_search_unregularized(key):
    """alpha_once_learned: the first task (empty PS, θ_PS = home) is searched as with α = 0;
    later tasks are regularized again."""
    once = make_learner(TASK, CONFIG._replace(alpha_once_learned=True), SKILL, SEARCH)
    strong = PARAMS._replace(alpha=jnp.float32(0.3))
    _, a = jax.jit(once.run)(key, strong)
    _, b = jax.jit(LEARNER.run)(key, PARAMS._replace(alpha=jnp.float32(0.0)))
    _, c = jax.jit(LEARNER.run)(key, strong)
    assert int(a.generations[0]) > 0
    np.testing.assert_array_equal(a.rollouts[0], b.rollouts[0])
    np.testing.assert_allclose(a.theta_opt[0], b.theta_opt[0], rtol=1e-6, atol=1e-7)
    assert not np.allclose(a.theta_opt[0], c.theta_opt[0])  # the seed regularizes task 1
    assert not np.array_equal(a.rollouts[1:], b.rollouts[1:])  # α is back from task 2 on


def test_start_from_nearest_reuses_a_solved_theta(key, tmp_path):
    """start_from_nearest: a PS that cannot learn (γ = 1e6: θ_PS stays near home) fails
    the same task again, and the θ* remembered from its first solution solves it: 2
    rollouts (θ_PS and the nearest θ*), no search, θ* consolidated again."""
    from jaxps import load_skill, save_skill

    learner = make_learner(TASK, CONFIG._replace(start_from_nearest=True), SKILL, SEARCH)
    params = PARAMS._replace(skill=PARAMS.skill._replace(ridge=jnp.float32(1e6)))
    tau = jnp.asarray([0.5, 0.2], jnp.float32)
    _, eval_taus = sample_tasks(learner, jax.random.key(1))
    state, hist = jax.jit(learner.run_tasks)(learner.init(key, params), jnp.stack([tau] * 3),
                                             eval_taus, params)
    assert int(hist.generations[0]) > 0 and not hist.from_nearest[0]  # memory empty: 1 check
    assert int(hist.rollouts[0]) == int(hist.generations[0]) * 6 + 1
    assert np.all(hist.r_ps[1:] < float(params.reward_threshold))
    np.testing.assert_array_equal(hist.rollouts[1:], 2)
    np.testing.assert_array_equal(hist.generations[1:], 0)
    assert np.all(hist.from_nearest[1:]) and np.all(hist.consolidated)
    np.testing.assert_array_equal(hist.theta_opt[1], hist.theta_opt[0])
    assert int(state.memory.count) == 3
    # the memory travels with a saved skill
    save_skill(tmp_path / "s.npz", learner, state)
    _, loaded, _ = load_skill(tmp_path / "s.npz", task=TASK)
    jax.tree.map(np.testing.assert_array_equal, loaded.memory, state.memory)
    # mode "always" searches every task, from the nearest θ*, and pays its rollout
    always = make_learner(TASK, CONFIG._replace(start_from_nearest=True, mode="always"),
                          SKILL, SEARCH)
    _, hist = jax.jit(always.run_tasks)(always.init(key, params), jnp.stack([tau] * 3),
                                        eval_taus, params)
    assert np.all(hist.generations > 0) and np.all(hist.from_nearest[1:])
    np.testing.assert_array_equal(hist.rollouts, np.asarray(hist.generations) * 6 + [1, 2, 2])


def test_choose_start_takes_an_alternative_only_where_ps_fails():
    from jaxps.warm_start import START_HOME, START_NEAREST, START_PS, choose_start

    def rollout_reward(thetas, tau):  # reward = the first parameter
        return thetas[:, 0], None

    ps, home, near = (jnp.array([x, 0.0]) for x in (-2.0, -1.0, -0.5))
    alts = ((home, START_HOME, jnp.bool_(True)), (near, START_NEAREST, jnp.bool_(True)))
    r_ps, start, r_start, source = choose_start(rollout_reward, None, ps, -0.1, alts)
    assert (float(r_ps), float(r_start), int(source)) == (-2.0, -0.5, START_NEAREST)
    np.testing.assert_array_equal(start, near)
    unavailable = (alts[0], (near, START_NEAREST, jnp.bool_(False)))
    assert int(choose_start(rollout_reward, None, ps, -0.1, unavailable)[3]) == START_HOME
    assert int(choose_start(rollout_reward, None, ps, -3.0, alts)[3]) == START_PS  # PS solves
    tie = ((ps, START_HOME, jnp.bool_(True)),)
    assert int(choose_start(rollout_reward, None, ps, -0.1, tie)[3]) == START_PS


def test_a_tiled_skill_is_empty_cell_by_cell(key):
    """With a tiled skill, "PS knows nothing at τ" is decided in τ's cell (Skill.count): the
    first task of a second cell skips the hybrid search's first stage although another
    cell has learned (its manifold points belong to the other cell), and the memory of
    solved tasks is tiled too (no nearest θ* from the other cell, no rollout paid)."""
    from jaxps import tiled_skill

    skill = tiled_skill(TASK, cells=(2, 1), n_hidden=8)
    config = CONFIG._replace(manifold_generations=1, start_from_nearest=True)
    learner = make_learner(TASK, config, skill, SEARCH)
    taus = jnp.asarray([[0.45, 0.2], [0.55, 0.2]], jnp.float32)  # cell 0, then cell 1
    _, eval_taus = sample_tasks(learner, jax.random.key(1))
    _, hist = jax.jit(learner.run_tasks)(learner.init(key, PARAMS), taus, eval_taus, PARAMS)
    assert np.all(hist.consolidated) and np.all(hist.generations > 0)
    np.testing.assert_array_equal(hist.manifold_rollouts, 0)
    np.testing.assert_array_equal(hist.rollouts, hist.generations * 6 + 1)


def _hand_of_tiny_arm(thetas):
    """NumPy forward kinematics of the tests' 4-link arm (links of 0.25 m): (N, 2)."""
    phi = np.cumsum(np.asarray(thetas), axis=1)
    return np.stack([np.cos(phi).sum(1), np.sin(phi).sum(1)], axis=1) / 4


def test_hindsight_consolidates_at_the_achieved_task(key):
    """``hindsight``: a nearest-neighbour skill stores θ* at the task it reaches (the hand
    of a NumPy forward-kinematics reference), not at the target τ it was searched for."""
    from jaxps import nearest_skill

    skill = nearest_skill(TASK, capacity=CONFIG.n_train_tasks)
    learner = make_learner(TASK, CONFIG._replace(hindsight=True), skill, SEARCH)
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
    missed = np.linalg.norm(hand - np.asarray(hist.tau)[consolidated], axis=1)
    assert np.all(missed <= 0.03 + 1e-6) and np.max(missed) > 1e-3  # within r_th, not τ
    for off in (None, False):  # off: at τ
        plain, plain_hist = jax.jit(make_learner(TASK, CONFIG._replace(hindsight=off), skill,
                                                 SEARCH).run)(key, PARAMS)
        stored = np.asarray(plain_hist.consolidated)
        np.testing.assert_array_equal(plain.ps.taus[:stored.sum()],
                                      np.asarray(plain_hist.tau)[stored])
    # an outcome the reward does not confirm (1 m off): the label stays τ; the memory of
    # solved tasks (start_from_nearest) gets the same labels as the skill
    wrong = TASK._replace(outcome=lambda theta: TASK.outcome(theta) + 1.0)
    config = CONFIG._replace(hindsight=True, start_from_nearest=True)
    for task in (wrong, TASK):
        state, hist = jax.jit(make_learner(task, config, skill, SEARCH).run)(key, PARAMS)
        stored = np.asarray(hist.consolidated)
        labels = (np.asarray(hist.tau)[stored] if task is wrong
                  else _hand_of_tiny_arm(np.asarray(hist.theta_opt)[stored]))
        for part in (state.ps, state.memory):
            np.testing.assert_allclose(part.taus[:stored.sum()], labels, atol=1e-5)
    for bad, match in ((None, "has none"), (5, "must be a function"),
                       (lambda theta: theta, "outcome must map")):
        with pytest.raises(ValueError, match=match):
            make_learner(TASK._replace(outcome=bad), CONFIG._replace(hindsight=True), skill,
                         SEARCH)


def test_search_shape_matches_a_numpy_reference():
    """M = Σ d̂ d̂ᵀ over the consolidated searches that moved; A = C₀^½ with
    C₀ = (1 − β) I + β F M / n, β = w n / (n + n₀); C₀ = I where it does not apply."""
    from jaxps import warm_start as ws

    rng = np.random.default_rng(0)
    starts, optima = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    shape = ws.init_shape(4)
    for start, opt in zip(starts, optima, strict=True):
        shape = ws.update_shape(shape, jnp.bool_(True), jnp.asarray(opt), jnp.asarray(start))
    unchanged = ws.update_shape(shape, jnp.bool_(False), jnp.ones(4), jnp.zeros(4))
    unchanged = ws.update_shape(unchanged, jnp.bool_(True), jnp.ones(4), jnp.ones(4))
    d = optima - starts
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(shape.moments, d.T @ d, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(unchanged.moments, shape.moments)
    assert int(shape.count) == int(unchanged.count) == 3
    beta = 0.6 * 3 / (3 + ws.SHAPE_PRIOR_COUNT)
    cov = (1 - beta) * np.eye(4) + beta * 4 * d.T @ d / 3
    a, a_inv = (np.asarray(x) for x in ws.shape_transform(shape, 0.6))
    np.testing.assert_allclose(a @ a, cov, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(a, a.T, atol=1e-6)
    np.testing.assert_allclose(a @ a_inv, np.eye(4), atol=1e-4)
    assert np.trace(a @ a) == pytest.approx(4.0, rel=1e-4)  # σ₀ keeps its scale
    for off in (ws.shape_transform(shape, 0.6, jnp.bool_(False)),
                ws.shape_transform(ws.init_shape(4), 0.6)):
        np.testing.assert_allclose(off[0], np.eye(4), atol=1e-6)


def test_a_shaped_search_reports_theta_and_learns_where_ps_knows(key, tmp_path):
    """With ``search_shape`` the search runs over u, θ = start + A u: the θ* it reports
    rolls out to the reward it reports, and the shape learns from every consolidated
    search after the first consolidation (before it PS knows nothing)."""
    learner = make_learner(TASK, CONFIG._replace(search_shape=0.5), SKILL, SEARCH)
    state, hist = jax.jit(learner.run)(key, PARAMS)
    taus = np.asarray(hist.tau)
    rewards = [float(TASK.rollout_reward(hist.theta_opt[i][None], taus[i])[0][0])
               for i in range(len(taus))]
    np.testing.assert_allclose(rewards, hist.r_opt, rtol=1e-4, atol=1e-6)
    consolidated = np.asarray(hist.consolidated)
    known = np.cumsum(consolidated) - consolidated > 0  # something consolidated before
    moved = consolidated & known & (np.asarray(hist.generations) > 0)
    assert int(state.shape.count) == int(moved.sum()) > 0
    from jaxps import load_skill, save_skill

    save_skill(tmp_path / "s.npz", learner, state)
    _, loaded, _ = load_skill(tmp_path / "s.npz", task=TASK)
    np.testing.assert_array_equal(loaded.shape.moments, state.shape.moments)
    assert int(loaded.shape.count) == int(state.shape.count)
    with pytest.raises(ValueError, match="search_shape"):
        make_learner(TASK, CONFIG._replace(search_shape=1.0), SKILL, SEARCH)


def test_a_shaped_search_runs_in_u_and_maps_back():
    """``_run_shaped``: the search runs over u from 0 on objective(start + A u), a restart
    goes to A⁻¹(home − start), and the θ it reports is start + A u*."""
    from jaxps import warm_start as ws
    from jaxps.bootstrap import _run_shaped
    from jaxps.search import SearchResult

    rng = np.random.default_rng(1)
    shape = ws.init_shape(3)
    for _ in range(4):
        shape = ws.update_shape(shape, jnp.bool_(True), jnp.asarray(rng.normal(size=3)),
                                jnp.zeros(3))
    a, _ = (np.asarray(x) for x in ws.shape_transform(shape, 0.9))
    start, home, u_best = (jnp.asarray(rng.normal(size=3), jnp.float32) for _ in range(3))
    seen = {}

    class FakeSearch:
        def run(self, key, objective_fn, mean, params, threshold, start_value, skip,
                restart=None):
            seen.update(mean=mean, restart=restart[0], value=objective_fn(u_best[None]))
            return SearchResult(u_best, *(jnp.float32(0),) * 7)

    def objective_fn(thetas):
        return -jnp.sum(thetas ** 2, axis=-1), jnp.sum(thetas, axis=-1)

    result = _run_shaped(FakeSearch(), 0.9, shape, jnp.bool_(True), None, objective_fn, start,
                         None, 0.0, (0.0, 0.0), False, (home, None))
    theta = np.asarray(start) + a @ np.asarray(u_best)
    np.testing.assert_array_equal(seen["mean"], np.zeros(3))
    np.testing.assert_allclose(result.theta, theta, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(seen["value"][0], [-np.sum(theta ** 2)], rtol=1e-5)
    np.testing.assert_allclose(a @ np.asarray(seen["restart"]), np.asarray(home - start),
                               rtol=1e-4, atol=1e-5)


def test_the_search_sigma0_option_sets_the_learners_sigma0():
    """σ₀ of the learner's searches: an override, else the search's ``sigma0`` option
    (reaching's --efficient sets 0.07), else the task's."""
    def sigma0(search_sigma0, **override):
        search = es_search(TASK.num_params, pop_size=6, max_generations=40,
                           sigma0=search_sigma0)
        learner = make_learner(TASK, CONFIG, SKILL, search)
        return float(make_params(learner, **override).search.sigma0)

    assert TASK.sigma0 != pytest.approx(0.05)
    assert sigma0(None) == pytest.approx(TASK.sigma0)
    assert sigma0(0.05) == pytest.approx(0.05)
    assert sigma0(0.05, sigma0=0.2) == pytest.approx(0.2)
