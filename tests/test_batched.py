"""Batched bootstrapping (``LearnerConfig.tasks_at_once`` T): T tasks' plans run side by
side from the same PS, their θ* consolidated in order; checked against the algorithm
replayed by hand, task by task, and against a host counter of rollout calls."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, PARAMS, SEARCH, SKILL, TASK

from jaxps import make_learner
from jaxps.learner import sample_tasks

T = 3  # tasks at once: CONFIG's 6 tasks are two groups


def _run(config, key, task=TASK):
    learner = make_learner(task, SKILL, SEARCH, config=config)
    k_tasks, k_learner = jax.random.split(key)
    taus, eval_taus = sample_tasks(learner, k_tasks)
    state0 = learner.init(k_learner, PARAMS)
    state, hist = jax.jit(learner.run_tasks)(state0, taus, eval_taus, PARAMS)
    return learner, state0, state, jax.device_get(hist), taus, eval_taus


def _held_out(ps, eval_taus):
    """PS alone on the held-out tasks, by hand: (success rate, mean error)."""
    thetas = TASK.theta_home + jax.vmap(lambda t: SKILL.predict(ps, t))(eval_taus)
    infos = [TASK.rollout_reward(th[None], t)[1] for th, t in zip(thetas, eval_taus,
                                                                  strict=True)]
    return (np.mean([bool(i.success[0]) for i in infos]),
            np.mean([float(i.error[0]) for i in infos]))


@pytest.mark.parametrize("one_call_site", [False, True])
def test_tasks_at_once_start_from_the_same_ps_and_are_consolidated_in_order(key,
                                                                           one_call_site):
    """(``one_call_site``: the held-out evaluation rides in the next group's PS check.)"""
    learner, state0, state, hist, taus, eval_taus = _run(
        CONFIG._replace(tasks_at_once=T), key, TASK._replace(one_call_site=one_call_site))
    home, threshold = np.asarray(TASK.theta_home), float(PARAMS.reward_threshold)
    ps = state0.ps
    for g in range(CONFIG.n_train_tasks // T):
        before = ps  # every plan of the group starts from the PS before it
        for i in range(g * T, (g + 1) * T):
            theta_ps = home + SKILL.predict(before, taus[i])
            r_ps = TASK.rollout_reward(theta_ps[None], taus[i])[0][0]
            np.testing.assert_allclose(hist.r_ps[i], r_ps, rtol=1e-5, atol=1e-6)
            solved = hist.r_opt[i] >= threshold and np.all(np.isfinite(hist.theta_opt[i]))
            assert hist.consolidated[i] == solved
            if solved:  # in order: task i's pair after those of the tasks before it
                ps = SKILL.update(ps, hist.label[i], hist.theta_opt[i] - home, PARAMS.skill)
            success, error = _held_out(ps, eval_taus)
            assert hist.eval_success_rate[i] == pytest.approx(success)
            assert hist.eval_error[i] == pytest.approx(error, rel=1e-4, abs=1e-6)
    # (the ELM's float32 recursive least squares rounds differently compiled and eager:
    # compared by what PS predicts)
    predicted = [jax.vmap(lambda t, p=p: SKILL.predict(p, t))(eval_taus) for p in (state.ps, ps)]
    np.testing.assert_allclose(*predicted, rtol=1e-3, atol=1e-4)
    assert int(state.n_consolidated) == int(hist.consolidated.sum())
    np.testing.assert_array_equal(hist.rollouts, hist.rollouts_by_stage.sum(-1))


def _calls_task(calls: list):
    """TASK with each rollout call counted on the host: (calls, finite rows) per call,
    however the caller vmaps (one call for every row of the batch)."""
    inner = TASK.rollout_reward

    def host(thetas):
        rows = thetas.reshape(-1, thetas.shape[-1])
        calls.append(int(np.all(np.isfinite(rows), axis=1).sum()))
        return np.zeros(thetas.shape[:-1], np.float32)

    def rollout_reward(thetas, tau):
        zero = jax.pure_callback(host, jax.ShapeDtypeStruct(thetas.shape[:-1], jnp.float32),
                                 thetas, vmap_method="expand_dims")
        reward, info = inner(thetas, tau)  # (a pure callback whose output is unused is dropped)
        return reward + zero, info._replace(error=info.error + zero)

    return TASK._replace(rollout_reward=rollout_reward)


@pytest.mark.parametrize("one_call_site", [False, True])
@pytest.mark.parametrize("t", [1, 6])
def test_tasks_at_once_share_each_generations_rollout_call(key, t, one_call_site):
    """All 6 tasks at once: the rollout calls are those of the slowest task's plan and one
    held-out evaluation; one at a time, every task's plan and evaluation in turn. With
    ``one_call_site`` each evaluation rides in the next group's PS check, and one more
    call evaluates the last. Every row is rolled out once and counted."""
    calls = []
    task = _calls_task(calls)._replace(one_call_site=one_call_site)
    learner = make_learner(task, SKILL, SEARCH, config=CONFIG._replace(tasks_at_once=t))
    _, hist = jax.jit(learner.run)(key, PARAMS)
    jax.effects_barrier()
    hist = jax.device_get(hist)
    n, m = CONFIG.n_train_tasks, CONFIG.n_eval_tasks
    assert sum(calls) == hist.rollouts.sum() + n * m
    plan_calls = 1 + hist.rollouts_by_stage[:, 1] // SEARCH.pop_size  # PS check + gens
    if t == 1:
        assert len(calls) == plan_calls.sum() + (1 if one_call_site else n)
    else:
        assert len(calls) <= plan_calls.max() + 1 + 1  # (+1: the last one's finishing call)
    if one_call_site:
        assert calls[-1] == t * m  # the last call: the held-out rows alone


@pytest.mark.parametrize("t", [1, 3])
def test_the_evaluation_riding_in_the_ps_check_changes_no_result(key, t):
    """``Task.one_call_site`` moves the held-out rollouts into the next PS check's call:
    every record (the held-out ones included) and the final PS are those of the
    evaluation by a call of its own."""
    config = CONFIG._replace(tasks_at_once=t)
    apart, riding = (_run(config, key, TASK._replace(one_call_site=flag))
                     for flag in (False, True))
    for field in apart[3]._fields:
        np.testing.assert_allclose(getattr(riding[3], field), getattr(apart[3], field),
                                   rtol=1e-6, atol=1e-7, err_msg=field)
    for a, b in zip(jax.tree.leaves(riding[2]), jax.tree.leaves(apart[2]), strict=True):
        if jnp.issubdtype(a.dtype, jnp.inexact):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_tasks_at_once_must_split_the_tasks():
    with pytest.raises(ValueError, match="tasks_at_once=4 must divide n_train_tasks=6"):
        make_learner(TASK, SKILL, SEARCH, config=CONFIG._replace(tasks_at_once=4))
    learner = make_learner(TASK, SKILL, SEARCH, config=CONFIG._replace(tasks_at_once=T))
    state = learner.init(jax.random.key(0), PARAMS)
    taus, eval_taus = sample_tasks(learner, jax.random.key(1))
    with pytest.raises(ValueError, match="groups of tasks_at_once=3"):
        learner.run_tasks(state, taus[:4], eval_taus, PARAMS)


def test_tasks_at_once_are_each_chosen_among_their_candidates_by_the_ps_before(key):
    """With K = 3 candidates per task and T = 3 tasks at once, every task of a group is
    the candidate of highest uncertainty under the PS before the group."""
    from jaxps.active import sample_candidates, uncertainty

    config = CONFIG._replace(n_candidates=3, tasks_at_once=T)
    learner = make_learner(TASK, SKILL, SEARCH, config=config)
    plain = make_learner(TASK, SKILL, SEARCH, config=config._replace(n_candidates=1))
    k_tasks, k_learner = jax.random.split(key)
    candidates, eval_taus = sample_candidates(learner, k_tasks, 3)
    state0 = learner.init(k_learner, PARAMS)
    _, hist = jax.jit(learner.run_tasks)(state0, candidates, eval_taus, PARAMS)
    hist = jax.device_get(hist)
    home, ps = np.asarray(TASK.theta_home), state0.ps
    for g in range(CONFIG.n_train_tasks // T):
        before = state0._replace(ps=ps)
        for i in range(g * T, (g + 1) * T):
            u = uncertainty(plain, before, candidates[i], PARAMS)
            np.testing.assert_allclose(hist.tau[i], candidates[i][int(np.argmax(u))])
            if hist.consolidated[i]:
                ps = SKILL.update(ps, hist.label[i], hist.theta_opt[i] - home, PARAMS.skill)
