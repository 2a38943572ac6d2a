"""Active task choice: the next training task is the candidate PS is least sure of.

Where the learner may pick its own training tasks (a simulation), it draws K candidates
from the task sampler before every task and trains on

    τ_i = argmax_k u(τ_ik),   k = 1..K,

with u the skill's uncertainty (OS-ELM: hᵀPh, the variance factor of its recursive least
squares; high where PS has seen no task near τ). K = 1 is uniform sampling: the same
tasks, keys and records as ``Learner.run``, bit for bit (da Silva, Konidaris & Barto
2014 and Fabisch & Metzen 2014 choose tasks by expected gain; u is the cheap proxy PS
already computes).

``run_active(learner, key, params, n_candidates)`` is ``jax.jit(jax.vmap(...))``-able
like ``Learner.run``; ``run_active_tasks`` runs a chunk of tasks from a state, so long
runs can report progress between chunks. The chosen tasks are ``TaskRecord.tau``: a
reference on the same tasks runs on those.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.learner import Learner, LearnerParams, LearnerState, TaskRecord


def choose_task(learner: Learner, state: LearnerState, candidates):
    """The candidate (K, E) -> (E,) of the highest skill uncertainty u(τ) (the first of
    equals; a NaN uncertainty counts lowest)."""
    u = jax.vmap(lambda tau: learner.skill.uncertainty(state.ps, tau))(candidates)
    return candidates[jnp.argmax(jnp.where(jnp.isnan(u), -jnp.inf, u))]


def sample_candidates(learner: Learner, key, n_candidates: int):
    """(candidates (N, K, E), held-out tasks (M, E)) of one learner; for K = 1 the tasks
    of ``jaxps.learner.sample_tasks`` (N = ``n_train_tasks``, M = ``n_eval_tasks``)."""
    k_train, k_eval = jax.random.split(key)
    n, task = learner.config.n_train_tasks, learner.task
    train = task.sample_train(k_train, n * n_candidates)
    return (train.reshape(n, n_candidates, task.task_dim),
            task.sample_eval(k_eval, learner.config.n_eval_tasks))


def run_active_tasks(learner: Learner, state: LearnerState, candidates, eval_taus,
                     params: LearnerParams) -> tuple[LearnerState, TaskRecord]:
    """``Learner.run_tasks`` with a choice per task: candidates (n, K, E) -> records of
    the n chosen tasks (``TaskRecord.tau``)."""
    _check(learner)
    e = learner.task.task_dim
    if len(candidates.shape) != 3 or candidates.shape[2] != e or candidates.shape[1] < 1:
        raise ValueError(f"candidates must have shape (n, K, {e}) with K >= 1, got "
                         f"{tuple(candidates.shape)}")

    def step(carry, cands):
        return learner.step(carry, choose_task(learner, carry, cands), eval_taus, params)

    return jax.lax.scan(step, state, candidates)


def run_active(learner: Learner, key, params: LearnerParams, n_candidates: int,
               task_key=None) -> tuple[LearnerState, TaskRecord]:
    """The learner with active task choice among ``n_candidates`` (K) per task; keys as
    in ``Learner.run`` (tasks from ``task_key``, else from ``key``)."""
    _check(learner)
    n_candidates = validation.positive_int("n_candidates", n_candidates, maximum=10_000)
    k_tasks, k_learner = jax.random.split(key)
    candidates, eval_taus = sample_candidates(
        learner, k_tasks if task_key is None else task_key, n_candidates)
    return run_active_tasks(learner, learner.init(k_learner, params), candidates, eval_taus,
                            params)


def _check(learner) -> None:
    if not isinstance(learner, Learner):
        raise TypeError(f"active task choice takes a Learner (from make_learner), got "
                        f"{type(learner).__name__}")
