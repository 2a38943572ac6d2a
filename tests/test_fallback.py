"""The fallback (``jaxps.fallback``): a search that stops closing its gap gives up, and
the search from home (in two stages where the task has a subspace) takes over."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, PARAMS, SEARCH, SKILL, TASK

from jaxps import LearnerConfig, es_search, make_learner, make_params, make_task, nearest_skill
from jaxps.bootstrap import _retry_search, regularized_objective
from jaxps.fallback import give_up_test, search_from_home
from jaxps.search import SearchParams
from jaxps.search.base import run_search
from jaxps.subspace import make_subspace_search

F, THRESHOLD, WINDOW = 4, -1e-2, 10
GOAL = np.array([0.0, 0.0, 0.3, -0.2])  # near home (0), off it in parameters 2 and 3 only


def _reward(theta, tau):
    """The goal near home (reward 0) and a local optimum of reward −0.5 at 3 · 1."""
    return jnp.maximum(-jnp.sum((theta - GOAL) ** 2), -jnp.sum((theta - 3.0) ** 2) - 0.5)


BASINS = make_task("two_basins", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1, reward=_reward,
                   subspace=[2, 3])
SEARCH_F = es_search(F, pop_size=8, max_generations=80, solved_first=True)
OBJECTIVE = regularized_objective(BASINS, jnp.zeros(1), BASINS.theta_home, 0.0)


def _gives_up_reference(history, start_reward, window, progress=0.5):
    """NumPy: the first generation g after which R*_g − R*_{g−W} < p (r_th − R*_g), with
    R*_0 the start's reward and R*_g = ``history[g − 1]`` (None: never)."""
    rewards = np.concatenate([[start_reward], history])
    for g in range(window + 1, len(rewards)):
        gap = THRESHOLD - rewards[g]
        if gap > 0 and rewards[g] - rewards[g - window] < progress * gap:
            return g
    return None


def _given_up(key, theta0):
    r0 = OBJECTIVE(theta0[None])[1][0]
    stop = give_up_test(WINDOW, jnp.float32(THRESHOLD), jnp.bool_(True))
    return run_search(SEARCH_F, key, OBJECTIVE, theta0, SearchParams(jnp.float32(0.05)),
                      jnp.float32(THRESHOLD), (r0, r0), stop=stop), r0


@pytest.mark.parametrize("two_stage", [False, True])
def test_a_search_stuck_in_a_basin_gives_up_and_the_search_from_home_solves(key, two_stage):
    theta0 = jnp.full((F,), 2.8)  # in the local basin: R* creeps toward −0.5
    gave_up, r0 = jax.jit(lambda k: _given_up(k, theta0))(key)
    r0 = float(r0)
    g = int(gave_up.n_generations)
    history = np.asarray(gave_up.best_reward_history)[:g]
    assert g == _gives_up_reference(history, r0, WINDOW) < SEARCH_F.max_generations
    assert not bool(gave_up.solved) and int(gave_up.n_rollouts) == 8 * g
    stuck = jax.jit(lambda k: SEARCH_F.run(k, OBJECTIVE, theta0, SearchParams(
        jnp.float32(0.05)), THRESHOLD, (r0, r0)))(key)
    assert not bool(stuck.solved) and int(stuck.n_generations) == 80  # without it: capped
    subspace = make_subspace_search(BASINS, 30, True) if two_stage else None
    result, n_stage, n_home = jax.jit(lambda k: search_from_home(
        BASINS, SEARCH_F, subspace, k, OBJECTIVE, gave_up, SearchParams(jnp.float32(0.1)),
        jnp.float32(THRESHOLD), jnp.bool_(True)))(key)
    assert bool(result.solved) and int(n_home) == 1 and int(result.n_restarts) == 1
    theta = np.asarray(result.theta)
    np.testing.assert_allclose(float(result.reward), -np.sum((theta - GOAL) ** 2), rtol=1e-5)
    # the generation count goes on from the given-up search's, within the same cap
    assert g <= int(result.n_generations) <= SEARCH_F.max_generations
    np.testing.assert_array_equal(np.asarray(result.best_reward_history)[:g], history)
    if two_stage:  # the goal is off home in the subspace alone: stage one solves it
        pop = subspace.pop_size
        assert 0 < int(n_stage) <= 30 * pop and int(n_stage) % pop == 0
        assert int(result.n_generations) == g
        np.testing.assert_array_equal(theta[:2], [0.0, 0.0])
    else:
        assert int(n_stage) == 0 and int(result.n_generations) > g


def test_the_fallback_solves_after_an_anchor_in_the_wrong_basin_and_its_own_restarts(key):
    """The given-up search ran on α > 0 toward θ_PS in the local basin with the seed's
    ranking (not solved_first); the fallback searches R alone (as the learner runs it)
    and its solution near home wins, though the given-up best has the higher R_α; the
    full-space search's own restart rule tests the new run from its start, so it does not
    restart the fallback before W generations of its own."""
    objective = regularized_objective(BASINS, jnp.zeros(1), jnp.full((F,), 2.8), 0.2)
    restarting = es_search(F, pop_size=8, max_generations=80, restart_window=WINDOW + 5)
    theta0 = jnp.full((F,), 2.8)

    def run(k):
        r0 = objective(theta0[None])
        gave_up = run_search(restarting, k, objective, theta0, SearchParams(
            jnp.float32(0.05)), jnp.float32(THRESHOLD), (r0[0][0], r0[1][0]),
            stop=give_up_test(WINDOW, jnp.float32(THRESHOLD), jnp.bool_(True)))
        return gave_up, search_from_home(BASINS, restarting, None, k, OBJECTIVE, gave_up,
                                         SearchParams(jnp.float32(0.1)),
                                         jnp.float32(THRESHOLD), jnp.bool_(True))

    gave_up, (result, _, n_home) = jax.jit(run)(key)
    g = int(gave_up.n_generations)
    assert int(gave_up.n_restarts) == 0 and g < 80  # gave up before its restart rule fired
    assert bool(result.solved) and float(result.reward) > float(gave_up.reward)
    theta = result.theta[None]  # under the given-up search's R_α it would have lost
    assert float(objective(theta)[0][0]) < float(gave_up.objective)
    # the fallback alone: the restart rule did not fire on the new run's first generations
    assert int(result.n_restarts) == 1 and int(n_home) == 1 and int(result.n_generations) > g


def test_a_fallback_that_is_not_due_changes_nothing_and_costs_nothing(key):
    gave_up, _ = jax.jit(lambda k: _given_up(k, jnp.full((F,), 2.8)))(key)
    result, n_stage, n_home = jax.jit(lambda k: search_from_home(
        BASINS, SEARCH_F, make_subspace_search(BASINS, 30, True), k, OBJECTIVE, gave_up,
        SearchParams(jnp.float32(0.1)), jnp.float32(THRESHOLD), jnp.bool_(False)))(key)
    for a, b in zip(result, gave_up, strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(n_stage) == 0 and int(n_home) == 0
    # and a search that is not to give up (active False) runs to its cap
    r0 = OBJECTIVE(jnp.full((1, F), 2.8))[1][0]
    res = jax.jit(lambda k: run_search(
        SEARCH_F, k, OBJECTIVE, jnp.full((F,), 2.8), SearchParams(jnp.float32(0.05)),
        jnp.float32(THRESHOLD), (r0, r0),
        stop=give_up_test(WINDOW, jnp.float32(THRESHOLD), jnp.bool_(False))))(key)
    assert int(res.n_generations) == SEARCH_F.max_generations


@pytest.mark.parametrize("own_cap", [None, True])
def test_the_learner_falls_back_where_ps_points_into_the_wrong_basin(key, own_cap):
    """A skill that, once it knows something, points into the local basin (2.8 · 1), and
    α = 1 toward it (once PS knows something) with the seed's ranking: each later search
    from θ_PS gives up and the search from home, on R alone, solves its task (on R_α its
    optimum lies 0.5 from the goal, outside r_th); the first (PS empty: from home) never
    falls back. Every rollout is counted."""
    base = nearest_skill(BASINS, capacity=4)
    wrong = base._replace(predict=lambda state, tau: jnp.where(state.count > 0, 2.8, 0.0)
                          * jnp.ones(F))
    config = LearnerConfig(n_train_tasks=4, n_eval_tasks=2, fallback_window=WINDOW,
                           alpha_once_learned=True,  # the first search on R alone
                           fallback_own_cap=own_cap)
    learner = make_learner(BASINS, config, wrong, SEARCH_F)
    state, hist = jax.jit(learner.run)(key, make_params(learner, alpha=1.0, sigma0=0.1))
    restarts, generations = np.asarray(hist.restarts), np.asarray(hist.generations)
    np.testing.assert_array_equal(restarts, [0, 1, 1, 1])
    # a fallback's θ* is the task's solution; it lies in another basin than PS's, but
    # without a memory of solved tasks (start_from_nearest) PS learns it: none is lost
    np.testing.assert_array_equal(hist.consolidated, [True, True, True, True])
    assert int(state.ps.count) == 4 and int(state.stats.count) == 4
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD) and np.all(generations < 80)
    # both searches' generations, θ_PS's check, home's check and stage one
    np.testing.assert_array_equal(hist.rollouts, generations * 8 + 1 + restarts
                                  + np.asarray(hist.subspace_rollouts))
    assert np.all(np.asarray(hist.subspace_rollouts) == 0)  # subspace_generations unset
    # the fallback's share: home's rollout and its generations (home misses r_th: one at
    # least); the rest is the given-up search's generations (it is tested after W + 1 of
    # them) and θ_PS's check
    fallback = np.asarray(hist.fallback_rollouts)
    assert fallback[0] == 0 and np.all(fallback[1:] > 1) and np.all((fallback[1:] - 1) % 8 == 0)
    given_up = np.asarray(hist.rollouts)[1:] - fallback[1:] - 1
    assert np.all(given_up % 8 == 0) and np.all(given_up >= (WINDOW + 1) * 8)
    assert np.all(np.asarray(hist.retry_rollouts) == 0)


@pytest.mark.parametrize("own_cap", [None, True])
def test_a_learner_with_the_fallback_runs_under_x64(key, own_cap):
    """Under jax.enable_x64 both searches' carries are float64 (the continuation is traced
    whether or not a search gives up)."""
    learner = make_learner(TASK, CONFIG._replace(fallback_window=3, fallback_own_cap=own_cap,
                                                 retry_from_home=own_cap),
                           SKILL, SEARCH)
    with jax.enable_x64(True):
        _, hist = jax.jit(learner.run)(key, PARAMS)
        assert hist.theta_opt.dtype == jnp.float64 and np.all(hist.rollouts >= 1)


def test_bad_fallback_options_are_refused():
    for bad, match in ((0, "fallback_window"), (39, "fallback_window must be below max_gen"),
                       (2.5, "fallback_window")):
        with pytest.raises((TypeError, ValueError), match=match):
            make_learner(TASK, CONFIG._replace(fallback_window=bad), SKILL, SEARCH)
    for bad, match in (({"fallback_own_cap": True}, "need fallback_window"),
                       ({"fallback_after_subspace": True}, "need fallback_window"),
                       ({"fallback_window": 3, "fallback_after_subspace": True},
                        "needs subspace_generations"),
                       ({"retry_pop_size": 12}, "retry_pop_size needs retry_from_home"),
                       ({"retry_from_home": True, "retry_pop_size": 1}, "retry_pop_size")):
        with pytest.raises(ValueError, match=match):
            make_learner(TASK, CONFIG._replace(**bad), SKILL, SEARCH)
    for bad, match in (({"fallback_window": 3, "fallback_own_cap": 1}, "fallback_own_cap"),
                       ({"retry_from_home": "yes"}, "retry_from_home")):  # not a bool
        with pytest.raises(TypeError, match=match):
            make_learner(TASK, CONFIG._replace(**bad), SKILL, SEARCH)
    retry = CONFIG._replace(retry_from_home=True, retry_pop_size=7)
    no_population = SEARCH._replace(config={"max_generations": SEARCH.max_generations})
    with pytest.raises(ValueError, match="a search with a pop_size option"):
        make_learner(TASK, retry, SKILL, no_population)
    even_only = es_search(TASK.num_params, strategy="open_es", pop_size=6, max_generations=40)
    with pytest.raises(ValueError, match="retry_pop_size=7: the search 'open_es' cannot"):
        make_learner(TASK, retry, SKILL, even_only)
    # the retry's search is the search rebuilt: every option kept, the population its own
    rebuilt = _retry_search(retry._replace(retry_pop_size=SEARCH.pop_size), SEARCH)
    assert rebuilt.config == SEARCH.config and rebuilt.pop_size == SEARCH.pop_size
    assert _retry_search(retry, SEARCH).config == {**SEARCH.config, "pop_size": 7}


GOAL_OFF = np.array([0.3, -0.2, 0.0, 0.0])  # off home in parameters 0 and 1, out of the subspace
DEAD_END = np.array([0.0, 0.0, 0.3, 0.3])  # in the subspace; better than home, never solves


def _dead_end_reward(theta, tau):
    """The goal (reward 0) off home outside the subspace [2, 3], and a local optimum of
    reward −0.05 (home: −0.13) that stage one finds in the subspace."""
    return jnp.maximum(-jnp.sum((theta - GOAL_OFF) ** 2),
                       -jnp.sum((theta - DEAD_END) ** 2) - 0.05)


DEAD_END_TASK = make_task("dead_end", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1,
                          reward=_dead_end_reward, subspace=[2, 3])


def test_a_two_stage_search_from_home_that_stalls_falls_back_to_the_full_space(key):
    """fallback_after_subspace: stage one walks into a dead end of the subspace, the
    full-space search from there stalls and gives up, and the full-space search from home
    (no stage one) solves; its θ* is consolidated into PS (PS knew nothing at τ)."""
    config = LearnerConfig(n_train_tasks=1, n_eval_tasks=1, subspace_generations=30,
                           fallback_window=WINDOW)
    params = None
    for after in (None, True):
        learner = make_learner(DEAD_END_TASK, config._replace(fallback_after_subspace=after),
                               nearest_skill(DEAD_END_TASK, capacity=2), SEARCH_F)
        params = make_params(learner, sigma0=0.1) if params is None else params
        _, hist = jax.jit(learner.run)(key, params)
        if after is None:  # without it: the search from stage one's best runs to the cap
            assert not bool(hist.r_opt[0] >= THRESHOLD) and int(hist.generations[0]) == 80
            assert int(hist.restarts[0]) == 0
            continue
        assert bool(hist.r_opt[0] >= THRESHOLD) and int(hist.restarts[0]) == 1
        assert bool(hist.consolidated[0]) and int(hist.generations[0]) < 80
        pop = learner.search.pop_size
        # stage one once (not again in the fallback), θ_PS's check, home's, both searches
        n_stage = int(hist.subspace_rollouts[0])
        # stage one ran its 30 generations (the dead end never solves), and once only
        assert n_stage == 30 * make_subspace_search(DEAD_END_TASK, 30, True).pop_size
        assert int(hist.rollouts[0]) == int(hist.generations[0]) * pop + 2 + n_stage
        # the fallback's share: home's rollout and its generations after the given-up's
        n_fallback = int(hist.fallback_rollouts[0])
        given_up = int(hist.rollouts[0]) - n_fallback - 1 - n_stage  # - θ_PS's check
        assert given_up % pop == 0 and given_up >= (WINDOW + 1) * pop and n_fallback > 1
        assert int(hist.retry_rollouts[0]) == 0


def test_a_fallback_with_its_own_cap_runs_past_the_given_up_searchs_cap(key):
    """fallback_own_cap: a search that gave up 2 generations before the cap still gets a
    full search from home (its generations and rollouts add to the given-up search's);
    under the shared cap the same fallback has 2 generations and fails."""
    gave_up, _ = jax.jit(lambda k: _given_up(k, jnp.full((F,), 2.8)))(key)
    # the same search as if it had given up at generation 78 (its history is the real one)
    late = gave_up._replace(n_generations=jnp.int32(78), n_rollouts=jnp.int32(78 * 8))
    results = {}
    for own_cap in (False, True):
        results[own_cap] = jax.jit(lambda k, own=own_cap: search_from_home(
            BASINS, SEARCH_F, None, k, OBJECTIVE, late, SearchParams(jnp.float32(0.1)),
            jnp.float32(THRESHOLD), jnp.bool_(True), own_cap=own))(key)[0]
    shared, own = results[False], results[True]
    assert int(shared.n_generations) == 80 and not bool(shared.solved)
    assert bool(own.solved) and 80 < int(own.n_generations) < 78 + 80
    assert int(own.n_rollouts) == 8 * int(own.n_generations)
    assert int(own.n_restarts) == 1  # the fallback alone: no restart rule here


def test_the_fallback_keeps_the_given_up_best_unless_it_reaches_its_task_reward(key):
    """θ* of a fallback that does not solve τ: the new best only if its task reward R
    reaches the given-up best's, not where it merely beats the given-up best's R_α (a
    given-up best of R = −0.0144, R_α = −1.0; 1 generation from home (R = −0.13) does
    not reach it)."""
    gave_up, _ = jax.jit(lambda k: _given_up(k, jnp.full((F,), 2.8)))(key)
    theta_up = jnp.asarray(GOAL + 0.06, jnp.float32)  # a miss near the goal
    late = gave_up._replace(theta=theta_up, objective=jnp.float32(-1.0),
                            reward=OBJECTIVE(theta_up[None])[1][0],
                            n_generations=jnp.int32(79), n_rollouts=jnp.int32(79 * 8))
    result, _, _ = jax.jit(lambda k: search_from_home(
        BASINS, SEARCH_F, None, k, OBJECTIVE, late, SearchParams(jnp.float32(0.1)),
        jnp.float32(THRESHOLD), jnp.bool_(True)))(key)
    assert not bool(result.solved) and int(result.n_generations) == 80
    new_best = float(result.best_reward_history[-1])  # the new search's best R (= its R_α)
    assert -1.0 < new_best < float(late.reward)  # beats R_α, misses R: the given-up stays
    np.testing.assert_array_equal(result.theta, theta_up)
    assert float(result.reward) == float(late.reward) and float(result.objective) == -1.0


def test_a_task_still_unsolved_gets_a_last_search_from_home_with_its_own_cap(key):
    """retry_from_home: the two-stage search from home walks into the subspace's dead end
    and runs to the cap (no fallback_window); the retry, in the full space from home,
    solves, past the cap (its generations and rollouts add up), and PS learns its θ*;
    with ``retry_pop_size`` 16 its generations cost 16 rollouts each (the search's 8)."""
    config = LearnerConfig(n_train_tasks=1, n_eval_tasks=1, subspace_generations=30)
    results = {}
    for retry, pop in ((None, None), (True, None), (True, 16)):
        learner = make_learner(DEAD_END_TASK, config._replace(retry_from_home=retry,
                                                              retry_pop_size=pop),
                               nearest_skill(DEAD_END_TASK, capacity=2), SEARCH_F)
        results[retry, pop] = jax.jit(learner.run)(key, make_params(learner, sigma0=0.1))
    _, stuck = results[None, None]
    assert not bool(stuck.r_opt[0] >= THRESHOLD) and int(stuck.generations[0]) == 80
    assert int(stuck.retry_rollouts[0]) == int(stuck.fallback_rollouts[0]) == 0
    for pop in (None, 16):
        state, hist = results[True, pop]
        assert bool(hist.r_opt[0] >= THRESHOLD) and int(hist.restarts[0]) == 1
        assert 80 < int(hist.generations[0]) < 160 and bool(hist.consolidated[0])
        assert int(state.ps.count) == 1
        n_stage = int(hist.subspace_rollouts[0])  # stage one once, not again in the retry
        assert n_stage == int(stuck.subspace_rollouts[0]) > 0
        # the search's 80 and the retry's generations, θ_PS's check, home's, stage one
        n_retry = int(hist.generations[0]) - 80
        assert int(hist.rollouts[0]) == 80 * 8 + n_retry * (pop or 8) + 2 + n_stage
        assert int(hist.retry_rollouts[0]) == n_retry * (pop or 8) + 1  # + home's
        assert int(hist.fallback_rollouts[0]) == 0
        np.testing.assert_allclose(float(hist.r_opt[0]),
                                   -np.sum((np.asarray(hist.theta_opt[0]) - GOAL_OFF) ** 2),
                                   rtol=1e-5)


def test_the_retry_after_a_search_from_ps_side_and_where_every_search_solves(key):
    """A skill pointing into the local basin, α = 1 toward it, no fallback: each search
    from θ_PS caps; the retry on R alone solves, and, as this learner keeps no memory of
    solved tasks (start_from_nearest off), PS learns its θ* (the next test: with a
    memory). Where every search solves, the retry is not due: the records are those
    without it, bit for bit."""
    base = nearest_skill(BASINS, capacity=4)
    wrong = base._replace(predict=lambda state, tau: jnp.where(state.count > 0, 2.8, 0.0)
                          * jnp.ones(F))
    config = LearnerConfig(n_train_tasks=3, n_eval_tasks=2, alpha_once_learned=True)
    runs = {}
    for skill in (wrong, base):
        for retry in (None, True):
            learner = make_learner(BASINS, config._replace(retry_from_home=retry), skill,
                                   SEARCH_F)
            params = make_params(learner, alpha=1.0 if skill is wrong else 0.0, sigma0=0.1)
            runs[skill is wrong, retry] = jax.jit(learner.run)(key, params)[1]
    capped, retried = runs[True, None], runs[True, True]
    np.testing.assert_array_equal(capped.generations[1:], [80, 80])
    assert np.all(np.asarray(capped.r_opt[1:]) < THRESHOLD)
    assert np.all(np.asarray(retried.r_opt) >= THRESHOLD)
    np.testing.assert_array_equal(retried.restarts, [0, 1, 1])
    np.testing.assert_array_equal(retried.consolidated, [True, True, True])
    assert np.all(np.asarray(retried.generations[1:]) > 80)
    without, with_retry = runs[False, None], runs[False, True]  # every search solves
    assert np.all(np.asarray(without.r_opt) >= THRESHOLD)
    for a, b in zip(without, with_retry, strict=True):
        np.testing.assert_array_equal(a, b)


def _moving_goal_reward(theta, tau):
    """The goal moves with τ (E = 1): GOAL + 0.3 τ · 1; the local optimum as BASINS'."""
    return jnp.maximum(-jnp.sum((theta - GOAL - 0.3 * tau[0]) ** 2),
                       -jnp.sum((theta - 3.0) ** 2) - 0.5)


def test_a_retried_solution_from_ps_side_goes_into_the_memory_alone(key):
    """With start_from_nearest, task 2 starts from task 1's θ* (τ = 0 → 1: it misses, but
    it beats home and θ_PS), and α = 1 toward the wrong θ_PS with the seed's ranking draws
    the search to an optimum outside r_th, to the cap; the retry on R alone solves, and its
    θ* goes into the memory of solved tasks (a later target nearby starts from it), not
    into PS."""
    task = make_task("moving_goal", [0.0], [1.0], np.zeros(F), THRESHOLD, 0.1,
                     reward=_moving_goal_reward)
    base = nearest_skill(task, capacity=4)
    wrong = base._replace(predict=lambda state, tau: jnp.where(state.count > 0, 2.8, 0.0)
                          * jnp.ones(F))
    seed_ranking = es_search(F, pop_size=8, max_generations=80)
    config = LearnerConfig(n_train_tasks=2, n_eval_tasks=1, alpha_once_learned=True,
                           start_from_nearest=True)
    taus, eval_taus = jnp.array([[0.0], [1.0]]), jnp.array([[0.5]])
    runs = {}
    for retry in (None, True):
        learner = make_learner(task, config._replace(retry_from_home=retry), wrong,
                               seed_ranking)
        params = make_params(learner, alpha=1.0, sigma0=0.1)
        runs[retry] = jax.jit(learner.run_tasks)(learner.init(key, params), taus, eval_taus,
                                                 params)
    (_, capped), (state, hist) = runs[None], runs[True]
    np.testing.assert_array_equal(capped.from_nearest, [False, True])
    assert float(capped.r_opt[1]) < THRESHOLD and int(capped.generations[1]) == 80
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD)
    np.testing.assert_array_equal(hist.restarts, [0, 1])
    np.testing.assert_array_equal(hist.consolidated, [True, False])
    assert int(state.ps.count) == 1 and int(state.memory.count) == 2


def test_a_retry_after_a_fallback_that_failed_counts_every_rollout(key):
    """PS points into the subspace's dead end; the search from there gives up, the
    two-stage fallback from home (the generations left under the cap, as in the reaching
    preset) walks into the dead end too and fails; the retry (full space from home, a cap
    of its own) solves. Every rollout is counted: the searches' generations, stage one's,
    θ_PS's check and one home rollout per fallback or retry. (A fallback with its own cap
    and the retry run under x64 above.)"""
    base = nearest_skill(DEAD_END_TASK, capacity=4)
    wrong = base._replace(predict=lambda state, tau: jnp.where(
        state.count > 0, 1.0, 0.0) * jnp.asarray(DEAD_END, jnp.float32))
    config = LearnerConfig(n_train_tasks=3, n_eval_tasks=1, subspace_generations=30,
                           fallback_window=WINDOW, retry_from_home=True)
    learner = make_learner(DEAD_END_TASK, config, wrong, SEARCH_F)
    _, hist = jax.jit(learner.run)(key, make_params(learner, sigma0=0.1))
    restarts, generations = np.asarray(hist.restarts), np.asarray(hist.generations)
    assert np.all(np.asarray(hist.r_opt) >= THRESHOLD)
    assert restarts.max() == 2  # a fallback and the retry on one task
    np.testing.assert_array_equal(hist.rollouts, generations * 8 + 1 + restarts
                                  + np.asarray(hist.subspace_rollouts))
    assert np.all(generations[restarts == 2] > 80) and np.all(generations < 2 * 80)
    # each task's shares: the retry's past the cap (its home rollout and generations) and
    # the fallback's up to the cap (home, stage one, its generations after the given-up's)
    retry, fallback = np.asarray(hist.retry_rollouts), np.asarray(hist.fallback_rollouts)
    retried, fell_back = retry > 0, fallback > 0
    both = retried & fell_back  # the fallback failed, the retry solved
    np.testing.assert_array_equal(restarts, retried.astype(int) + fell_back)
    np.testing.assert_array_equal(retry[retried], (generations[retried] - 80) * 8 + 1)
    after_stage = (fallback - 1 - np.asarray(hist.subspace_rollouts))[fell_back]
    assert np.all(after_stage % 8 == 0) and np.all(after_stage > 0)  # (PS's side: no
    # stage one of its own; the dead end never solves it) and the given-up search's
    # generations and θ_PS's check
    given_up = (np.asarray(hist.rollouts) - retry - fallback - 1)[fell_back]
    assert np.all(given_up % 8 == 0) and np.all(given_up >= (WINDOW + 1) * 8)
    # a fallback that failed ran to the shared cap: both searches' generations are 80
    np.testing.assert_array_equal((given_up + after_stage)[both[fell_back]], 80 * 8)
