"""Tiny parts shared by the tests: one set of function objects, so jit caches are shared
across test files (compiles dominate the suite's time)."""

from jaxps import LearnerConfig, elm_skill, es_search, make_learner, make_params
from jaxps.tasks.planar_arm import make_planar_arm

TASK = make_planar_arm(n_links=4, tolerance=0.03, target_low=(0.4, 0.1), target_high=(0.6, 0.3))
CONFIG = LearnerConfig(n_train_tasks=6, n_eval_tasks=4)
SKILL = elm_skill(TASK, n_hidden=8)
SEARCH = es_search(TASK.num_params, pop_size=6, max_generations=40, sigma0=0.1)
LEARNER = make_learner(TASK, SKILL, SEARCH, config=CONFIG)
PARAMS = make_params(LEARNER, alpha=1e-3, ridge=1e-4, sigma0=0.1)
