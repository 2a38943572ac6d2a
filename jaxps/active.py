"""Active task choice: the next training task is the candidate a score ranks highest.

Where the learner may pick its own training tasks (a simulation), it draws K candidates
from the task sampler before every task and trains on

    τ_i = argmax_k s(τ_ik),   k = 1..K,

with s a score of the skill's state. Two scores are built in (``SCORES``):

* ``uncertainty``: s(τ_k) = u(τ_k), the skill's uncertainty (OS-ELM: hᵀPh, the variance
  factor of its recursive least squares; high where PS has seen no task near τ);
* ``variance_reduction``: s(τ_k) = Σ_j [u(τ_j) − u_k(τ_j)], j = 1..K, the expected gain
  of a pair at τ_k: how much it lowers the uncertainty summed over the candidates (a
  sample of the task distribution), u_k being u after the update with (τ_k, PS(τ_k))
  (the built-in skills' u does not depend on the label). Cohn, Ghahramani & Jordan's
  (1996) integrated variance criterion on a sample of K (τ_k's own term included, so it
  leans toward u where u is large); it prefers tasks that stand for many others to the
  outliers at the rim of the task box that u alone picks. It costs K hypothetical
  updates per task (a refit each for ``gcv``), and approximates where the pair that
  enters is another (``hindsight`` labels) or displaces one (a full memory).

A score is any function (learner, state, candidates (K, E), params) -> (K,), closed over
(not a traced argument) under ``jit``; a NaN score counts lowest, the first of equals
wins. K = 1 is uniform sampling: the same tasks, keys and records as ``Learner.run``,
bit for bit, whatever the score (da Silva, Konidaris & Barto 2014 and Fabisch & Metzen
2014 choose tasks by expected gain).

A learner whose ``LearnerConfig`` sets ``n_candidates`` K > 1 chooses this way in its
own ``run`` and ``run_tasks`` (``choosing``), so ``jaxps run`` and ``run_batch`` choose too.
With ``tasks_at_once`` T > 1 the T tasks of a group are each chosen among their own K
candidates, all scored by the PS before the group.
``run_active(learner, key, params, n_candidates, score=...)`` is
``jax.jit(jax.vmap(...))``-able like ``Learner.run``; ``run_active_tasks`` runs a chunk
of tasks from a state, so long runs can report progress between chunks. The chosen tasks
are ``TaskRecord.tau``: a reference on the same tasks runs on those.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.learner import Learner, LearnerParams, LearnerState, TaskRecord, run_chosen_tasks

Score = Callable[[Learner, LearnerState, jax.Array, LearnerParams], jax.Array]


def uncertainty(learner: Learner, state: LearnerState, candidates, params) -> jax.Array:
    """u(τ_k) of the candidates (K, E) -> (K,)."""
    del params
    return jax.vmap(lambda tau: learner.skill.uncertainty(state.ps, tau))(candidates)


def variance_reduction(learner: Learner, state: LearnerState, candidates,
                       params: LearnerParams) -> jax.Array:
    """Σ_j [u(τ_j) − u_k(τ_j)] of the candidates (K, E) -> (K,): the uncertainty a pair
    at τ_k removes (u_k: after ``skill.update(τ_k, PS(τ_k))``), term by term, so a term it
    leaves alone (another cell of a tiled skill; an infinite one) adds exactly 0."""
    skill = learner.skill

    def uncertainties(ps):
        return jax.vmap(lambda tau: skill.uncertainty(ps, tau))(candidates)

    before = uncertainties(state.ps)

    def gain(tau):
        after = uncertainties(skill.update(state.ps, tau, skill.predict(state.ps, tau),
                                           params.skill))
        return jnp.sum(jnp.where(after == before, 0.0, before - after))

    return jax.vmap(gain)(candidates)


SCORES: dict[str, Score] = {"uncertainty": uncertainty,
                            "variance_reduction": variance_reduction}


def score_function(score: str | Score) -> Score:
    """A score by name (``SCORES``) or the function itself."""
    if callable(score):
        return score
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}; known: {', '.join(SCORES)} or a function "
                         "(learner, state, candidates, params) -> (K,)")
    return SCORES[score]


def choose_task(learner: Learner, state: LearnerState, candidates, params: LearnerParams,
                score: str | Score = "uncertainty"):
    """The candidate (K, E) -> (E,) of the highest score (the first of equals; a NaN
    score counts lowest)."""
    s = score_function(score)(learner, state, candidates, params)
    if jnp.shape(s) != candidates.shape[:1]:
        raise ValueError(f"a score gives one value per candidate, shape "
                         f"{candidates.shape[:1]}, got {jnp.shape(s)}")
    return candidates[jnp.argmax(jnp.where(jnp.isnan(s), -jnp.inf, s))]


def sample_candidates(learner: Learner, key, n_candidates: int):
    """(candidates (N, K, E), held-out tasks (M, E)) of one learner; for K = 1 the tasks
    of ``jaxps.learner.sample_tasks`` (N = ``n_train_tasks``, M = ``n_eval_tasks``)."""
    k_train, k_eval = jax.random.split(key)
    n, task = learner.config.n_train_tasks, learner.task
    train = task.sample_train(k_train, n * n_candidates)
    return (train.reshape(n, n_candidates, task.task_dim),
            task.sample_eval(k_eval, learner.config.n_eval_tasks))


def run_active_tasks(learner: Learner, state: LearnerState, candidates, eval_taus,
                     params: LearnerParams, score: str | Score = "uncertainty"
                     ) -> tuple[LearnerState, TaskRecord]:
    """``Learner.run_tasks`` with a choice per task: candidates (n, K, E) -> records of
    the n chosen tasks (``TaskRecord.tau``)."""
    _check(learner)
    score = score_function(score)
    e = learner.task.task_dim
    if len(candidates.shape) != 3 or candidates.shape[2] != e or candidates.shape[1] < 1:
        raise ValueError(f"candidates must have shape (n, K, {e}) with K >= 1, got "
                         f"{tuple(candidates.shape)}")

    def choose(st, group):  # (T, K, E): each task of the group chosen from the same PS
        return jax.vmap(lambda c: choose_task(learner, st, c, params, score))(group)

    return run_chosen_tasks(learner, state, candidates, eval_taus, params, choose)


def run_active(learner: Learner, key, params: LearnerParams, n_candidates: int,
               task_key=None, score: str | Score = "uncertainty"
               ) -> tuple[LearnerState, TaskRecord]:
    """The learner with active task choice among ``n_candidates`` (K) per task by
    ``score``; keys as in ``Learner.run`` (tasks from ``task_key``, else from ``key``)."""
    _check(learner)
    n_candidates = validation.positive_int("n_candidates", n_candidates, maximum=10_000)
    k_tasks, k_learner = jax.random.split(key)
    candidates, eval_taus = sample_candidates(
        learner, k_tasks if task_key is None else task_key, n_candidates)
    return run_active_tasks(learner, learner.init(k_learner, params), candidates, eval_taus,
                            params, score)


def choosing(learner: Learner) -> Learner:
    """The learner with its config's task choice (``LearnerConfig.n_candidates`` K,
    ``score``): ``run_tasks(state, candidates (n, K, E), eval_taus, params)`` trains on
    each step's highest-scoring candidate, and ``run(key, params, task_key=None)`` draws
    the candidates (``run_active``). ``make_learner`` applies it where K > 1."""
    k, score = learner.config.n_candidates, learner.config.score

    def run_tasks(state, candidates, eval_taus, params):
        return run_active_tasks(learner, state, candidates, eval_taus, params, score)

    def run(key, params, task_key=None):
        return run_active(learner, key, params, k, task_key, score)

    return learner._replace(run_tasks=run_tasks, run=run)


def _check(learner) -> None:
    if not isinstance(learner, Learner):
        raise TypeError(f"active task choice takes a Learner (from make_learner), got "
                        f"{type(learner).__name__}")
