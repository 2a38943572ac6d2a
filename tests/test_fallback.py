"""A search that gives up (``policy_search(give_up_window)``), the fallback from home that
takes over (``fallback_from_home``) and the last search from home (``retry_from_home``)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, PARAMS, SEARCH, SKILL, TASK

from jaxps import LearnerConfig, es_search, make_learner, make_params, make_task, nearest_skill
from jaxps import stages as st
from jaxps.search import SearchParams, run_search
from jaxps.stages.retry import retry_search
from jaxps.stages.search import closes_gap_slowly

F, THRESHOLD, WINDOW = 4, -1e-2, 10
GOAL = np.array([0.0, 0.0, 0.3, -0.2])  # near home (0), off it in parameters 2 and 3 only


def _reward(theta, tau):
    """The goal near home (reward 0) and a local optimum of reward −0.5 at 3 · 1."""
    return jnp.maximum(-jnp.sum((theta - GOAL) ** 2), -jnp.sum((theta - 3.0) ** 2) - 0.5)


BASINS = make_task("two_basins", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1, reward=_reward,
                   subspace=[2, 3])
SEARCH_F = es_search(F, pop_size=8, max_generations=80, solved_first=True)
OBJECTIVE = st.regularized_objective(BASINS, jnp.zeros(1), BASINS.theta_home, 0.0)
GIVE_UP, FALLBACK, RETRY = st.policy_search(WINDOW), st.fallback_from_home(), st.retry_from_home()


def _gives_up_reference(history, start_reward, window, progress=0.5):
    """NumPy: the first generation g after which R*_g − R*_{g−W} < p (r_th − R*_g), with
    R*_0 the start's reward and R*_g = ``history[g − 1]`` (None: never)."""
    rewards = np.concatenate([[start_reward], history])
    for g in range(window + 1, len(rewards)):
        gap = THRESHOLD - rewards[g]
        if gap > 0 and rewards[g] - rewards[g - window] < progress * gap:
            return g
    return None


def test_a_search_stuck_in_a_basin_gives_up_where_the_reference_says(key):
    theta0 = jnp.full((F,), 2.8)  # in the local basin: R* creeps toward −0.5
    r0 = OBJECTIVE(theta0[None])[1][0]

    def run(k, stop):
        return run_search(SEARCH_F, k, OBJECTIVE, theta0, SearchParams(jnp.float32(0.05)),
                          jnp.float32(THRESHOLD), (r0, r0), stop=stop)

    gave_up = jax.jit(lambda k: run(k, lambda c: closes_gap_slowly(c, WINDOW, THRESHOLD)))(key)
    g = int(gave_up.n_generations)
    history = np.asarray(gave_up.best_reward_history)[:g]
    assert g == _gives_up_reference(history, float(r0), WINDOW) < SEARCH_F.max_generations
    assert not bool(gave_up.solved) and int(gave_up.n_rollouts) == 8 * g
    stuck = jax.jit(lambda k: run(k, None))(key)
    assert not bool(stuck.solved) and int(stuck.n_generations) == 80  # without it: capped


def _wrong(task, at=2.8):
    """A skill that, once it knows something, points to ``at`` (· 1): into a wrong basin."""
    base = nearest_skill(task, capacity=4)
    return base._replace(predict=lambda state, tau: jnp.where(state.count > 0, 1.0, 0.0)
                         * jnp.broadcast_to(jnp.asarray(at, jnp.float32), (F,)))


@pytest.mark.parametrize("two_stage", [False, True])
def test_the_learner_falls_back_where_ps_points_into_the_wrong_basin(key, two_stage):
    """α = 1 toward a θ_PS in the local basin (once PS knows something) with the thesis's
    ranking: each later search from θ_PS gives up and the search from home, on R alone,
    solves its task (on R_α its optimum lies 0.5 from the goal, outside r_th); the first
    (PS empty: from home) never falls back. Every rollout is counted in its column. The
    fallback's θ* lies in another basin than PS's, but without a memory of solved tasks
    PS learns it: none is lost."""
    fallback = st.fallback_from_home(30 if two_stage else None)
    learner = make_learner(BASINS, _wrong(BASINS), es_search(F, pop_size=8, max_generations=80),
                           config=LearnerConfig(n_train_tasks=4, n_eval_tasks=2),
                           plan=(st.alpha_once_learned(), GIVE_UP, fallback))
    state, hist = jax.jit(learner.run)(key, make_params(learner, alpha=1.0, sigma0=0.1))
    search, fell_back = (np.asarray(hist.rollouts_by_stage[:, i]) for i in (2, 3))
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD)
    np.testing.assert_array_equal(hist.consolidated, [True, True, True, True])
    assert int(state.ps.count) == 4 and fell_back[0] == 0 and np.all(fell_back[1:] > 1)
    assert np.all(search % 8 == 0) and np.all(search[1:] >= (WINDOW + 1) * 8)
    if two_stage:  # the goal is off home in the subspace alone: stage one solves it
        pop = 4 + int(3 * np.log(2))
        assert np.all((fell_back[1:] - 1) % pop == 0)
        np.testing.assert_array_equal(hist.generations, search // 8)
        np.testing.assert_array_equal(np.asarray(hist.theta_opt)[1:, :2], 0.0)
    else:  # home's rollout and the generations left under the shared cap of 80
        assert np.all((fell_back[1:] - 1) % 8 == 0)
        np.testing.assert_array_equal(hist.generations, search // 8 + (fell_back - 1) // 8
                                      * (fell_back > 0))
        assert np.all(np.asarray(hist.generations) <= 80)


def test_a_fallback_that_is_not_due_changes_nothing_and_costs_nothing(key):
    """Where no search gives up (every search from θ_PS solves), the plan with the give-up
    test and the fallback gives the thesis's records bit for bit: the search draws from
    the task key whatever stages stand around it."""
    plain = make_learner(TASK, SKILL, SEARCH, config=CONFIG)
    guarded = make_learner(TASK, SKILL, SEARCH, config=CONFIG,
                           plan=(st.policy_search(3), st.fallback_from_home(), RETRY))
    _, a = jax.jit(plain.run)(key, PARAMS)
    _, b = jax.jit(guarded.run)(key, PARAMS)
    assert np.all(np.asarray(a.r_opt) >= float(PARAMS.reward_threshold))
    for field in ("rollouts", "generations", "r_opt", "theta_opt", "consolidated"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(b.rollouts_by_stage[:, 2:], 0)


def test_the_fallback_keeps_the_given_up_best_unless_it_reaches_its_task_reward(key):
    """θ* of a fallback that does not solve τ: the new best only where its task reward R
    reaches the given-up best's. A given-up best near the goal (R = −0.0144) and a
    fallback with 1 generation left under the cap (from home, R = −0.13): θ* stays."""
    from jaxps.stages.fallback import take_better

    job = st.Job(jnp.asarray(GOAL + 0.06, jnp.float32), jnp.float32(-0.0144), jnp.int32(0),
                 jnp.bool_(False), jnp.float32(0.0), jnp.float32(0.1), jnp.int32(79),
                 jnp.bool_(True), jnp.bool_(True), jnp.zeros(1))
    home = job._replace(theta=jnp.zeros(F), reward=jnp.float32(-0.13))
    result = run_search(SEARCH_F, key, OBJECTIVE, jnp.zeros(F), SearchParams(jnp.float32(0.1)),
                        jnp.float32(THRESHOLD), (home.reward, home.reward),
                        stop=lambda c: c.generation >= 1)
    assert int(result.n_generations) == 1 and float(result.reward) < float(job.reward)
    kept = take_better(job, result, jnp.bool_(True))
    np.testing.assert_array_equal(kept.theta, job.theta)
    assert float(kept.reward) == float(job.reward) and int(kept.generations) == 80
    better = take_better(job, result._replace(reward=jnp.float32(-0.01)), jnp.bool_(True))
    np.testing.assert_array_equal(better.theta, result.theta)
    not_due = take_better(job, result._replace(reward=jnp.float32(-0.001)), jnp.bool_(False))
    np.testing.assert_array_equal(not_due.theta, job.theta)
    assert int(not_due.generations) == 79


GOAL_OFF = np.array([0.3, -0.2, 0.0, 0.0])  # off home in parameters 0 and 1, out of the subspace
DEAD_END = np.array([0.0, 0.0, 0.3, 0.3])  # in the subspace; better than home, never solves


def _dead_end_reward(theta, tau):
    """The goal (reward 0) off home outside the subspace [2, 3], and a local optimum of
    reward −0.05 (home: −0.13) that a subspace search finds."""
    return jnp.maximum(-jnp.sum((theta - GOAL_OFF) ** 2),
                       -jnp.sum((theta - DEAD_END) ** 2) - 0.05)


DEAD_END_TASK = make_task("dead_end", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1,
                          reward=_dead_end_reward, subspace=[2, 3])


def test_a_task_still_unsolved_gets_a_last_search_from_home_with_its_own_cap(key):
    """The subspace search from home walks into the dead end and the search from there
    runs to the cap; the retry, in the full space from home, solves, past the cap (its
    generations and rollouts add up), and PS learns its θ*; with ``pop_size`` 12 its
    generations cost 12 rollouts each, by default twice the search's 8 (IPOP). Whether the
    search from the dead end stays there depends on its key: the first of 8 keys where it
    does is used (one must)."""
    def learner_run(*retry):  # one compile per plan, called with every key it needs
        learner = make_learner(DEAD_END_TASK, nearest_skill(DEAD_END_TASK, capacity=2),
                               SEARCH_F, config=LearnerConfig(n_train_tasks=1, n_eval_tasks=1),
                               plan=(st.subspace_search(30), st.policy_search(), *retry))
        return functools.partial(jax.jit(learner.run), params=make_params(learner, sigma0=0.1))

    without_retry = learner_run()
    runs = ((jax.random.key(k), without_retry(jax.random.key(k))[1]) for k in range(8))
    key, stuck = next((k, h) for k, h in runs if float(h.r_opt[0]) < THRESHOLD)
    assert int(stuck.generations[0]) == 80
    for retry, pop in ((st.retry_from_home(12), 12), (RETRY, 16)):
        state, hist = learner_run(retry)(key)
        by_stage = np.asarray(hist.rollouts_by_stage[0])
        assert bool(hist.r_opt[0] >= THRESHOLD) and bool(hist.consolidated[0])
        assert 80 < int(hist.generations[0]) < 160 and int(state.ps.count) == 1
        np.testing.assert_array_equal(by_stage[:3], stuck.rollouts_by_stage[0])
        n_retry = int(hist.generations[0]) - 80
        assert by_stage[3] == n_retry * pop + 1  # + home's rollout
        np.testing.assert_allclose(float(hist.r_opt[0]),
                                   -np.sum((np.asarray(hist.theta_opt[0]) - GOAL_OFF) ** 2),
                                   rtol=1e-5)


def test_the_retry_where_every_search_solves_changes_nothing(key):
    """Where every search solves, the retry is not due: the records are those without it,
    bit for bit; where PS points into the wrong basin, it solves every capped task."""
    runs = {}
    for wrong in (False, True):
        skill = _wrong(BASINS) if wrong else nearest_skill(BASINS, capacity=4)
        for retry in (False, True):
            plan = (st.alpha_once_learned(), st.policy_search(), *([RETRY] if retry else []))
            learner = make_learner(BASINS, skill, es_search(F, pop_size=8, max_generations=80),
                                   config=LearnerConfig(n_train_tasks=3, n_eval_tasks=2),
                                   plan=plan)
            params = make_params(learner, alpha=1.0 if wrong else 0.0, sigma0=0.1)
            runs[wrong, retry] = jax.jit(learner.run)(key, params)[1]
    capped, retried = runs[True, False], runs[True, True]
    np.testing.assert_array_equal(capped.generations[1:], [80, 80])
    assert np.all(np.asarray(capped.r_opt[1:]) < THRESHOLD)
    assert np.all(np.asarray(retried.r_opt) >= THRESHOLD)
    np.testing.assert_array_equal(retried.consolidated, [True, True, True])
    assert np.all(np.asarray(retried.generations[1:]) > 80)
    without, with_retry = runs[False, False], runs[False, True]
    assert np.all(np.asarray(without.r_opt) >= THRESHOLD)
    for field in ("rollouts", "generations", "r_opt", "theta_opt", "consolidated"):
        np.testing.assert_array_equal(getattr(without, field), getattr(with_retry, field))


def _moving_goal_reward(theta, tau):
    """The goal moves with τ (E = 1): GOAL + 0.3 τ · 1; the local optimum as BASINS'."""
    return jnp.maximum(-jnp.sum((theta - GOAL - 0.3 * tau[0]) ** 2),
                       -jnp.sum((theta - 3.0) ** 2) - 0.5)


def test_a_retried_solution_from_ps_side_goes_into_the_memory_alone(key):
    """With the nearest start, task 2 starts from task 1's θ* (τ = 0 → 1: it misses, but it
    beats home and θ_PS), and α = 1 toward the wrong θ_PS with the thesis's ranking draws
    the search to an optimum outside r_th, to the cap; the retry on R alone solves, and
    its θ* goes into the memory of solved tasks, not into PS."""
    task = make_task("moving_goal", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1,
                     reward=_moving_goal_reward)
    taus, eval_taus = jnp.array([[0.0], [1.0]]), jnp.array([[0.5]])
    runs = {}
    for retry in (False, True):
        plan = (st.alpha_once_learned(), st.nearest_start(), st.policy_search(),
                *([RETRY] if retry else []))
        learner = make_learner(task, _wrong(task), es_search(F, pop_size=8, max_generations=80),
                               config=LearnerConfig(n_train_tasks=2, n_eval_tasks=1), plan=plan)
        params = make_params(learner, alpha=1.0, sigma0=0.1)
        runs[retry] = jax.jit(learner.run_tasks)(learner.init(key, params), taus, eval_taus,
                                                 params)
    (_, capped), (state, hist) = runs[False], runs[True]
    np.testing.assert_array_equal(capped.source, [0, 2])  # task 2 started at the nearest θ*
    assert float(capped.r_opt[1]) < THRESHOLD and int(capped.generations[1]) == 80
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD)
    np.testing.assert_array_equal(hist.consolidated, [True, False])
    assert int(state.ps.count) == 1 and int(state.stages[1].count) == 2


def test_a_retry_after_a_fallback_that_failed_counts_every_rollout(key):
    """PS points into the subspace's dead end; the search from there gives up, the
    fallback from home (its subspace search first, then the generations left under the
    cap, as in the reaching preset) walks into the dead end too and fails; the retry (full
    space from home, a cap of its own) solves. Every rollout is in its stage's column.
    Whether a fallback fails depends on its key: the first of 8 keys with such a task is
    used (one must)."""
    learner = make_learner(
        DEAD_END_TASK, _wrong(DEAD_END_TASK, DEAD_END), SEARCH_F,
        config=LearnerConfig(n_train_tasks=3, n_eval_tasks=1),
        plan=(st.subspace_search(30), GIVE_UP, st.fallback_from_home(30), RETRY))
    run = jax.jit(learner.run)
    params = make_params(learner, sigma0=0.1)

    def both_ran(hist):
        by_stage = np.asarray(hist.rollouts_by_stage)
        return (by_stage[:, 3] > 0) & (by_stage[:, 4] > 0)

    hist = next(h for h in (run(jax.random.key(k), params)[1] for k in range(8))
                if both_ran(h).any())
    by_stage = np.asarray(hist.rollouts_by_stage)
    subspace, search, fallback, retry = (by_stage[:, i] for i in (1, 2, 3, 4))
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD)
    both = both_ran(hist)
    assert np.all(search % 8 == 0) and np.all(search[fallback > 0] >= (WINDOW + 1) * 8)
    stage_pop = 4 + int(3 * np.log(2))
    # the fallback: home, its subspace search (30 generations: the dead end never solves)
    # and the full space for the generations left under the cap of 80
    full = fallback[both] - 1 - 30 * stage_pop
    assert np.all(full % 8 == 0)
    np.testing.assert_array_equal(search[both] // 8 + full // 8, 80)
    np.testing.assert_array_equal((retry[both] - 1) % 16, 0)
    np.testing.assert_array_equal(np.asarray(hist.generations)[both],
                                  80 + (retry[both] - 1) // 16)
    np.testing.assert_array_equal(subspace[1:], 0)  # only the first task starts from home


def test_a_learner_with_the_fallback_and_the_retry_runs_under_x64(key):
    learner = make_learner(TASK, SKILL, SEARCH, config=CONFIG,
                           plan=(st.policy_search(3), st.fallback_from_home(), RETRY))
    with jax.enable_x64(True):
        _, hist = jax.jit(learner.run)(key, PARAMS)
        assert hist.theta_opt.dtype == jnp.float64 and np.all(hist.rollouts >= 1)


def test_bad_options_are_refused():
    for bad, error in ((0, ValueError), (2.5, TypeError), (True, TypeError)):
        with pytest.raises(error, match="give_up_window"):
            st.policy_search(bad)
    with pytest.raises(ValueError, match="give_up_window must be below max_generations - 1"):
        make_learner(TASK, SKILL, SEARCH, config=CONFIG, plan=(st.policy_search(39),))
    with pytest.raises(ValueError, match="subspace"):
        make_learner(TASK, SKILL, SEARCH, config=CONFIG,
                     plan=(GIVE_UP, st.fallback_from_home(30)))
    with pytest.raises(ValueError, match="retry pop_size"):
        st.retry_from_home(1)
    no_population = SEARCH._replace(config={"max_generations": SEARCH.max_generations})
    with pytest.raises(ValueError, match="a search with a pop_size option"):
        make_learner(TASK, SKILL, no_population, config=CONFIG, plan=(GIVE_UP, RETRY))
    even_only = es_search(TASK.num_params, strategy="open_es", pop_size=6, max_generations=40)
    with pytest.raises(ValueError, match="retry pop_size=7: the search 'open_es' cannot"):
        make_learner(TASK, SKILL, even_only, config=CONFIG,
                     plan=(st.policy_search(), st.retry_from_home(7)))
    # the retry's search is the search rebuilt: every option kept, the population its own
    assert retry_search(SEARCH, SEARCH.pop_size).config == SEARCH.config
    assert retry_search(SEARCH, 7).config == {**SEARCH.config, "pop_size": 7}
    assert retry_search(SEARCH, None).pop_size == 2 * SEARCH.pop_size
