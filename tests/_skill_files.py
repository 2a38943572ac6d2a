"""Skill files of tiny learners for the tests of ``jaxps show`` and ``jaxps export``: an
untrained ELM skill whose readout is drawn at random, so that PS(τ) leaves home and varies
with τ."""

import jax

from jaxps import LearnerConfig, elm_skill, es_search, make_learner, make_params, save_skill


def write_skill(path, task, seed: int = 0, scale: float = 0.3):
    """Save a tiny learner of ``task`` (8 hidden units, readout ~ N(0, scale²)) to ``path``.

    Returns:
        (learner, state) as saved.
    """
    learner = make_learner(task, elm_skill(task, n_hidden=8),
                           es_search(task.num_params, pop_size=4, max_generations=2),
                           config=LearnerConfig(n_train_tasks=2, n_eval_tasks=2))
    state = learner.init(jax.random.key(seed), make_params(learner))
    w_out = scale * jax.random.normal(jax.random.key(seed + 1), state.ps.w_out.shape)
    state = state._replace(ps=state.ps._replace(w_out=w_out.astype(state.ps.w_out.dtype)))
    save_skill(path, learner, state)
    return learner, state
