"""A run of several chunks traces and compiles its chunk once (the tiny planar arm)."""

import logging

import chex
import jax
import numpy as np
from _tiny import CONFIG, LEARNER, PARAMS

from jaxps import make_batch, run_batch


def test_three_chunks_trace_and_compile_the_chunk_once(caplog):
    traced = []

    def counted_run_tasks(state, taus, eval_taus, params):
        traced.append(taus.shape)  # a Python side effect: runs once per trace
        return LEARNER.run_tasks(state, taus, eval_taus, params)

    learner = LEARNER._replace(run_tasks=chex.assert_max_traces(counted_run_tasks, n=1))
    batch = make_batch(learner, 0, 2, PARAMS)  # 2 learners, 6 tasks
    done = []
    with caplog.at_level(logging.WARNING, logger="jax"), jax.log_compiles():
        state, history, timing = run_batch(learner, batch, chunk_size=2, progress=None,
                                           on_chunk=lambda n, s, h: done.append(n))
    assert done == [2, 4, 6]
    assert traced == [(2, 2)]  # one learner's chunk of 2 tasks (E = 2), under vmap
    compiles = [r for r in caplog.records
                if r.getMessage().startswith("Compiling jit(counted_run_tasks)")]
    assert len(compiles) == 1 and timing["compile_s"] > 0
    n = CONFIG.n_train_tasks
    chex.assert_tree_shape_prefix(history, (2, n))
    chex.assert_shape(history.rollouts_by_stage, (2, n, len(learner.stage_names)))
    np.testing.assert_array_equal(history.rollouts, history.rollouts_by_stage.sum(axis=-1))
    chex.assert_tree_shape_prefix(state, (2,))
