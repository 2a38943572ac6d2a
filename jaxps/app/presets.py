"""Named experiments (presets): a task, a skill, a search, a plan, sizes and conditions.

Each part is given by its registry name and options, so that an experiment is plain data:
``Experiment.build()`` turns it into a Learner, ``Experiment.quick()`` is its small
setting, and ``jaxps.app.workflow.run_experiment`` runs one. The reference of every run is
the thesis's search from home (``Experiment.reference``) on the same tasks.

* ``planar-arm``: the thesis's plan, a search from θ_PS;
* ``planar-arm-efficient``: ``EFFICIENT``, the search (Nλ = 4), hindsight labels;
* ``reaching``: ``EFFICIENT`` (without ``sigma0``) with the nearest start, the subspace
  search, a search that may give up, a fallback and a retry from home; a local linear fit
  per opening of the grid, SNES searches, each target chosen among 4 candidates by
  variance reduction (``jaxps.active``);
* ``reaching-elm``: the same plan with ``sigma0``, one ELM per opening, CMA-ES searches
  and uniform targets;
* ``reaching-gpu``: ``reaching`` for a GPU: 10 targets at once (batched bootstrapping,
  ``LearnerConfig.tasks_at_once``), SNES with 32 candidates for 60 generations, the
  plan without the subspace, fallback and retry stages, the reference in one chunk;
* ``reaching-thesis``: the thesis's plan.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp

from jaxps import tasks
from jaxps.learner import Learner, LearnerConfig, LearnerParams, build_learner, make_params

# The stages every efficient plan begins with: no α toward an empty PS, a start from home
# where PS fails, the hybrid search on the skill's task manifold (5 generations of 4
# rollouts, σ 5 % of the task box), σ₀ from the skill's uncertainty.
EFFICIENT = ({"name": "alpha_once_learned"}, {"name": "home"},
             {"name": "manifold", "generations": 5, "sigma": 0.05, "pop_size": 4},
             {"name": "sigma0", "min_fraction": 0.05})
THESIS = ({"name": "search"},)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A named bootstrapping experiment.

    Attributes:
        name: CLI name. description: one line for ``jaxps list``.
        task, skill, search: ``{"name": ..., **options}`` of each part's registry.
        plan: the stages' specs, in order (``jaxps.stages``).
        config: the full setting's sizes; seeds: its number of seeds.
        quick: what ``--quick`` changes: ``n_train_tasks``, ``n_eval_tasks``, ``seeds``.
        alphas: conditions, the weights α of the regularization of reward (learners =
            seeds × α).
        params: further LearnerParams by name (e.g. ``{"ridge": 1e-5}``).
        reference: the search spec of the reference, CMA-ES from home with the task's σ₀
            (None: ``search``).
        chunk_size: tasks per compiled chunk (progress and checkpoint granularity).
        reference_chunk: tasks per chunk of the reference (None: ``chunk_size``; the
            quick setting's tasks where fewer). Its tasks are independent: on a GPU, where
            the cost is sequential generations, one chunk of all of them costs about one.
        efficient: the name of this experiment's efficient variant (``--efficient``).
        figures: optional (out_dir, learner, state, batch) -> None, extra plots.
    """

    name: str
    description: str
    task: dict
    config: LearnerConfig
    seeds: int
    quick: dict
    skill: dict = dataclasses.field(default_factory=lambda: {"name": "elm"})
    search: dict = dataclasses.field(default_factory=lambda: {"name": "cma_es"})
    plan: tuple = THESIS
    alphas: tuple[float, ...] = (0.0, 1e-3)
    params: dict = dataclasses.field(default_factory=dict)
    reference: dict | None = None
    chunk_size: int = 10
    reference_chunk: int | None = None
    efficient: str | None = None
    figures: Callable | None = None

    def small(self) -> Experiment:
        """The ``--quick`` setting: fewer tasks and seeds, the same parts."""
        quick = dict(self.quick)
        seeds = quick.pop("seeds", self.seeds)
        return dataclasses.replace(self, config=self.config._replace(**quick), seeds=seeds)

    def setting(self, quick: bool) -> Experiment:
        """The quick or the full setting."""
        return self.small() if quick else self

    def build(self) -> Learner:
        """The Learner of this experiment."""
        return build_learner(tasks.make(**self.task), self.skill, self.search,
                             list(self.plan), self.config)

    def reference_learner(self) -> Learner:
        """The learner whose ``scratch`` is the reference: the thesis's plan with the
        reference's search."""
        return dataclasses.replace(self, plan=THESIS,
                                   search=self.reference or self.search).build()

    def learner_params(self, learner: Learner) -> LearnerParams:
        """The LearnerParams of ``learner`` (this experiment's or its reference's) with
        α = ``alphas`` (fields (C,)) and this experiment's ``params``."""
        return make_params(learner, alpha=jnp.asarray(self.alphas), **self.params)

    def with_task(self, **options) -> Experiment:
        """This experiment with task options changed (e.g. ``backend="mjx"``)."""
        return dataclasses.replace(self, task={**self.task, **options})


def _reaching_figures(out, learner, state, batch) -> None:
    from jaxps.app.reaching_figures import save_reaching_figures

    save_reaching_figures(out, learner, state, batch)


EXPERIMENTS: dict[str, Experiment] = {}


def register(experiment: Experiment, replace: bool = False) -> None:
    """Add an experiment (``jaxps run NAME`` finds it); a name already taken only with
    ``replace=True``. Its chunk size must divide its full and quick task counts."""
    if experiment.name in EXPERIMENTS and replace is not True:
        raise ValueError(f"experiment {experiment.name!r} is already registered; pass "
                         "replace=True to replace it")
    if experiment.config.n_candidates > 1 and len(experiment.alphas) > 1:
        raise ValueError(f"experiment {experiment.name!r}: a learner that chooses its "
                         "tasks (n_candidates > 1) trains each α on other tasks; give one α "
                         "(the reference runs on the chosen tasks)")
    if experiment.chunk_size % experiment.config.tasks_at_once:
        raise ValueError(f"experiment {experiment.name!r}: chunk_size "
                         f"{experiment.chunk_size} must be a multiple of tasks_at_once "
                         f"{experiment.config.tasks_at_once}")
    for setting in (experiment, experiment.small()):
        n = setting.config.n_train_tasks
        if n % min(experiment.reference_chunk or experiment.chunk_size, n):
            raise ValueError(f"experiment {experiment.name!r}: reference_chunk "
                             f"{experiment.reference_chunk} must divide its {n} training "
                             "tasks (or exceed them)")
        if setting.config.n_train_tasks % experiment.chunk_size:
            raise ValueError(f"experiment {experiment.name!r}: chunk_size "
                             f"{experiment.chunk_size} must divide its "
                             f"{setting.config.n_train_tasks} training tasks")
    EXPERIMENTS[experiment.name] = experiment


def get_experiment(name: str, efficient: bool = False) -> Experiment:
    """Look up an experiment by name (``efficient``: its efficient variant); ValueError
    listing the known names otherwise."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(sorted(EXPERIMENTS))}")
    exp = EXPERIMENTS[name]
    return EXPERIMENTS[exp.efficient] if efficient and exp.efficient else exp


_ARM = dict(task={"name": "planar-arm"}, config=LearnerConfig(n_train_tasks=100, n_eval_tasks=64),
            seeds=16, quick={"n_train_tasks": 60, "n_eval_tasks": 32, "seeds": 4},
            params={"ridge": 1e-5}, reference={"name": "cma_es", "max_generations": 200})
register(Experiment(
    name="planar-arm", efficient="planar-arm-efficient",
    description="10-DOF planar arm, static postures reaching 2-D targets (the thesis's "
                "Fig. 3.6/3.7), the thesis's plan",
    search={"name": "cma_es", "max_generations": 200}, **_ARM))
register(Experiment(
    name="planar-arm-efficient", efficient="planar-arm-efficient",
    description="planar-arm with the efficient plan (Nλ = 4, hindsight labels)",
    search={"name": "cma_es", "max_generations": 200, "pop_size": 4, "solved_first": True},
    plan=(*EFFICIENT, {"name": "search"}, {"name": "hindsight"}), **_ARM))

_REACHING = dict(task={"name": "reaching", "n_kernels": 3, "n_steps": 60},
                 config=LearnerConfig(n_train_tasks=50, n_eval_tasks=20), seeds=8,
                 quick={"n_train_tasks": 40, "n_eval_tasks": 10, "seeds": 3}, alphas=(1e-3,),
                 params={"ridge": 1e-5}, reference={"name": "cma_es", "max_generations": 200},
                 efficient="reaching", figures=_reaching_figures)
_REACHING_SEARCH = {"max_generations": 200, "polish_generations": 1, "sigma0": 0.07,
                    "solved_first": True}
_REACHING_TAIL = ({"name": "subspace", "generations": 60},
                  {"name": "search", "give_up_window": 80},
                  {"name": "fallback", "subspace_generations": 60}, {"name": "retry"})
register(Experiment(
    name="reaching",
    description="humanoid upper body reaching through a 2 x 2 grid (the thesis's Fig. 3.2): "
                "a local linear fit per opening, each target the one of 4 candidates whose "
                "pair lowers PS's uncertainty most, SNES searches; MuJoCo C or MJX",
    skill={"name": "tiled", "cells": [2, 2], "base": "local"},
    search={"name": "snes", **_REACHING_SEARCH},
    plan=(*EFFICIENT[:2], {"name": "nearest"}, EFFICIENT[2], *_REACHING_TAIL),
    **{**_REACHING, "params": {},
       "config": _REACHING["config"]._replace(n_candidates=4, score="variance_reduction")}))
_FLAGSHIP = EXPERIMENTS["reaching"]
register(dataclasses.replace(
    _FLAGSHIP, name="reaching-gpu",
    description="reaching for a GPU, where sequential generations cost, not rollouts: "
                "10 targets at once from the same PS, SNES with 32 candidates and 60 "
                "generations, no subspace, fallback or retry stages",
    search={**_FLAGSHIP.search, "max_generations": 60, "pop_size": 32},
    plan=(*EFFICIENT[:2], {"name": "nearest"}, {"name": "search"}), reference_chunk=50,
    config=_FLAGSHIP.config._replace(tasks_at_once=10)))
register(Experiment(
    name="reaching-elm",
    description="reaching with one ELM per opening of the grid, uniform targets and CMA-ES "
                "searches (the efficient plan with sigma0)",
    skill={"name": "tiled", "cells": [2, 2], "n_hidden": 50},
    search={"name": "cma_es", **_REACHING_SEARCH},
    plan=(*EFFICIENT[:2], {"name": "nearest"}, *EFFICIENT[2:], *_REACHING_TAIL),
    **_REACHING))
register(Experiment(
    name="reaching-thesis",
    description="reaching with the thesis's plan (one ELM, a search from θ_PS)",
    skill={"name": "elm", "n_hidden": 50}, search={"name": "cma_es", "max_generations": 200},
    **_REACHING))
