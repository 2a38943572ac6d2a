"""The plan's loop (``jaxps.stages.loop``): one rollout call site per chunk for every
preset and for the reference, a stage written as steps by a user, a stage with ``run``
alone between loops, and every row the loop asks for rolled out and counted once."""

import dataclasses
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _benchmarks import load_benchmark
from _tiny import CONFIG, PARAMS, SEARCH, SKILL, TASK
from test_stages import SEARCH_STAGE, _counting, previous_start

from jaxps import Stage, make_batch, make_learner
from jaxps.app.presets import EXPERIMENTS, get_experiment
from jaxps.learner import scratch_tasks
from jaxps.stages import loop
from jaxps.stages.steps import rollout_step

CALL_SITES = load_benchmark("call_sites")


def _sites(fn, *args) -> int:
    return CALL_SITES.call_sites(jax.make_jaxpr(fn)(*args))


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_preset_chunk_holds_one_rollout_call_and_one_for_the_evaluation(name):
    """However many stages, the chunk's jaxpr calls the task's rollout from two places:
    the plan's loop and the held-out evaluation; from one where the task's rollout is
    a large program (``Task.one_call_site``: the evaluation rides in the loop's call).
    The reference calls it from one."""
    exp = get_experiment(name).setting(True)
    exp = dataclasses.replace(exp, config=exp.config._replace(
        n_train_tasks=2, n_eval_tasks=2, tasks_at_once=min(exp.config.tasks_at_once, 2)))
    learner = CALL_SITES.marked(exp.build())
    batch = make_batch(learner, 0, 2 // len(exp.alphas) or 1, exp.learner_params(learner))
    state = jax.vmap(learner.init)(batch.keys, batch.params)
    inputs = (state, batch.taus, batch.eval_taus, batch.params)
    assert _sites(jax.vmap(learner.run_tasks), *inputs) == 2
    one = make_learner(learner.task._replace(one_call_site=True), learner.skill,
                       learner.search, plan=learner.plan, config=learner.config)
    assert _sites(jax.vmap(one.run_tasks), *inputs) == 1
    reference = CALL_SITES.marked(exp.reference_learner())
    taus = batch.taus if batch.taus.ndim == 3 else batch.taus[:, :, 0]
    keys = jax.vmap(lambda k: jax.random.split(k, taus.shape[1]))(batch.keys)
    assert _sites(jax.vmap(lambda k, t, p: scratch_tasks(reference, k, t, p)), keys, taus,
                  batch.params) == 1


# A stage of a user's own written as steps (no edit under jaxps/): where the task is
# unsolved, roll out the mirror image of θ_PS through home; keep it if it does better.
def mirror_start() -> Stage:
    def prepare(key, job, ctx, state, prev):
        home = ctx.parts.task.theta_home
        return None, 2 * home - ctx.theta_ps, ctx.tau, job.reward < ctx.threshold

    def finish(aux, reward, due, job, ctx):
        better = due & (jnp.nan_to_num(reward, nan=-jnp.inf) > job.reward)
        theta = jnp.where(better, 2 * ctx.parts.task.theta_home - ctx.theta_ps, job.theta)
        return job._replace(theta=theta, reward=jnp.where(better, reward, job.reward),
                            source=jnp.where(better, ctx.position, job.source)), \
            jnp.int32(due)

    return Stage("mirror", steps=lambda parts: (rollout_step(prepare, finish),))


def test_a_stage_written_as_steps_shares_the_loop_and_counts_each_row_once(key):
    plain = make_learner(TASK, SKILL, SEARCH, config=CONFIG,
                         plan=(mirror_start(), SEARCH_STAGE))
    assert _sites(CALL_SITES.marked(plain).run, key, PARAMS) == 2  # the loop, evaluation
    rows = []
    learner = _counting(plain, rows)
    state, hist = jax.jit(learner.run)(key, PARAMS)
    jax.effects_barrier()
    by_stage = np.asarray(hist.rollouts_by_stage)
    ps_failed = np.asarray(hist.r_ps) < float(PARAMS.reward_threshold)
    np.testing.assert_array_equal(by_stage[:, 1], ps_failed)
    np.testing.assert_array_equal(by_stage[:, 2], np.asarray(hist.generations) * 6)
    n_eval = CONFIG.n_train_tasks * CONFIG.n_eval_tasks
    assert sum(rows) == by_stage.sum() + n_eval


def test_a_stage_with_run_alone_runs_between_two_loops(key):
    """``previous_start`` (tests/test_stages.py) calls the rollout itself: the plan runs
    the PS check in one loop, the stage, then the search in a second loop."""
    learner = CALL_SITES.marked(make_learner(TASK, SKILL, SEARCH, config=CONFIG,
                                             plan=(previous_start(), SEARCH_STAGE)))
    assert _sites(learner.run, key, PARAMS) == 4  # 2 loops, the stage's own, evaluation


def test_learners_at_different_steps_share_each_generation(key):
    """Under vmap the loop's generations serve every learner at whatever step it is: the
    rollout calls per task are those of the slowest learner's whole plan, not the sum over
    stages of each stage's slowest learner."""
    rows = []
    learner = _counting(make_learner(TASK, SKILL, SEARCH, config=CONFIG._replace(
        n_train_tasks=1), plan=(mirror_start(), SEARCH_STAGE)), rows)
    keys = jax.random.split(key, 4)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (4,)), PARAMS)
    _, hist = jax.jit(jax.vmap(learner.run))(keys, params)
    jax.effects_barrier()
    # the counter runs once per call for all 4 learners; the last call is the held-out
    # evaluation after the task
    calls = len(rows) - 1
    by_stage = np.asarray(hist.rollouts_by_stage)[:, 0]  # (learners, stages)
    steps = 1 + (by_stage[:, 1] > 0) + by_stage[:, 2] // 6  # generations per learner
    assert calls <= steps.max() + 1  # (+1: the call in which the last learner finishes)
    assert rows[-1] == 4 * CONFIG.n_eval_tasks
    assert sum(rows) == by_stage.sum() + 4 * CONFIG.n_eval_tasks


def _reductions(exp) -> int:
    """``stablehlo.reduce`` ops in the lowered chunk of ``exp`` (1 learner, 2 tasks)."""
    learner = exp.build()
    batch = make_batch(learner, 0, 1, exp.learner_params(learner))
    state = jax.vmap(learner.init)(batch.keys, batch.params)
    text = jax.jit(jax.vmap(learner.run_tasks)).lower(
        state, batch.taus, batch.eval_taus, batch.params).as_text()
    return len(re.findall(r"stablehlo\.reduce\b", text))


def test_ordering_the_lapack_steps_costs_at_most_one_reduction_per_tie(monkeypatch):
    """``_after`` ties a step's inputs to what the step before computed with at most one
    small reduction, however many leaves either has (one per leaf gives reaching-elm's
    chunk 3.6 × the HLO and more than twice the compile time)."""
    exp = get_experiment("planar-arm-efficient").setting(True)
    exp = dataclasses.replace(exp, config=exp.config._replace(n_train_tasks=2))
    after, ties = loop._after, []

    def counted(x, before):
        leaves = [] if before is None else jax.tree.leaves(before)
        ties.extend([1] if any(loop._floating(leaf) for leaf in leaves) else [])
        return after(x, before)

    monkeypatch.setattr(loop, "_after", counted)
    ordered = _reductions(exp)
    assert len(ties) > 3  # (the plan's CMA-ES steps are ordered)
    monkeypatch.setattr(loop, "_after", lambda x, before: x)
    assert 0 < ordered - _reductions(exp) <= len(ties)  # (a tie traced twice counts twice)


# reaching-elm's plan holds several CMA-ES steps; 3 learners x 2 tasks, its quick setting
# otherwise, is a shape where, with the steps' functions side by side, two batched eigh
# kernels deadlocked XLA's CPU thread pool on 2 cores (every run of this script hung).
_SEVERAL_EIGH = """
import dataclasses, jax
from jaxps.app.presets import get_experiment
from jaxps.runner import make_batch, run_batch
exp = get_experiment("reaching-elm").setting(True)
exp = dataclasses.replace(exp, config=exp.config._replace(n_train_tasks=2))
learner = exp.build()
batch = make_batch(learner, 0, 3, exp.learner_params(learner))
_, hist, _ = run_batch(learner, batch, chunk_size=2, progress=None)
print("rollouts", hist.rollouts.tolist(), flush=True)
"""


def test_a_plan_of_several_cma_es_steps_finishes_under_vmap():
    """The loop computes every step's functions each generation; it orders them (one
    step's after the previous one's), so that no two batched LAPACK kernels run side by
    side. Run apart, with a timeout: a deadlock would never return."""
    try:
        out = subprocess.run([sys.executable, "-c", _SEVERAL_EIGH], timeout=300,
                             capture_output=True, text=True, check=True)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"reaching-elm's chunk did not finish in 300 s (a deadlock?): {e.stdout}")
    assert out.stdout.startswith("rollouts")
