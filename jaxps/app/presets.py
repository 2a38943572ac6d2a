"""Named experiments (presets): a task, a skill, a search, learner settings and conditions.

Each part is given by its registry name and config, so that an experiment is plain data:
``Setting.build()`` turns it into a Learner. ``jaxps.app.workflow.run_experiment`` runs one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from jaxps import tasks
from jaxps.bootstrap import Learner, LearnerConfig, build_learner

# What ``--efficient`` turns on for every task (learner options, search options): the
# combination that paid in the warm-start ablation (benchmarks/warm_start.py,
# benchmarks/README.md): a start from home when PS fails, σ₀ from the skill's
# uncertainty, the hybrid search (up to 5 generations of 4 rollouts on the task manifold
# first, σ₀ 5 % of the task box: PS's misses are near), no regularization toward a PS that
# holds nothing yet, and a search whose first success becomes its best (it stops there
# unless the preset polishes). Restarts are left out: they cost more than they save on
# every task. A setting may add learner and search options and name its own skill
# (planar arm: Nλ = 4 and hindsight labels; reaching: one ELM per opening of the grid, a
# start from the nearest solved target of the same opening, a search from home that moves
# the goal offsets first, a fallback and a last search from home with twice the
# population, and 1 generation of polish).
EFFICIENT = ({"sigma0_rule": "uncertainty", "start_from_home": True, "manifold_generations": 5,
              "manifold_pop_size": 4, "manifold_sigma": 0.05, "alpha_once_learned": True},
             {"solved_first": True})


@dataclasses.dataclass(frozen=True)
class Setting:
    """One setting (full or quick) of an experiment.

    Attributes:
        task: ``{"name": ..., **config}`` for ``jaxps.tasks.make``.
        skill: ``{"name": ..., **config}`` for ``jaxps.skills.make`` (default: the ELM).
        search: ``{"name": ..., **config}`` for ``jaxps.search.make`` (default: CMA-ES);
            its σ₀ defaults to the task's.
        config: LearnerConfig.
        seeds: default number of seeds.
        chunk_size: tasks per compiled chunk (progress and checkpoint granularity).
        efficient_skill: the skill ``efficient()`` uses (default: ``skill``).
        efficient_config: LearnerConfig options ``efficient()`` adds to ``EFFICIENT``'s.
        efficient_search: search options ``efficient()`` adds to ``EFFICIENT``'s.
    """

    task: dict
    config: LearnerConfig
    skill: dict = dataclasses.field(default_factory=lambda: {"name": "elm"})
    search: dict = dataclasses.field(default_factory=lambda: {"name": "cma_es"})
    seeds: int = 8
    chunk_size: int = 10
    efficient_skill: dict | None = None
    efficient_config: dict = dataclasses.field(default_factory=dict)
    efficient_search: dict = dataclasses.field(default_factory=dict)

    def efficient(self) -> Setting:
        """This setting with the warm-start options of ``EFFICIENT`` (and its
        ``efficient_skill``, ``efficient_config`` and ``efficient_search``) turned on."""
        learner_opts, search_opts = EFFICIENT
        return dataclasses.replace(
            self, config=self.config._replace(**{**learner_opts, **self.efficient_config}),
            search={**self.search, **search_opts, **self.efficient_search},
            skill=self.efficient_skill or self.skill)

    def build(self) -> Learner:
        """The Learner of this setting."""
        return build_learner(tasks.make(**self.task), self.config, self.skill, self.search)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A named bootstrapping experiment.

    Attributes:
        name: CLI name. description: one line for ``jaxps list``.
        full, quick: the two Settings (``--quick`` selects the second).
        alphas: conditions, the regularization-of-reward weights α (learners = seeds × α).
        params: further LearnerParams by name (e.g. ``{"ridge": 1e-5}``).
        figures: optional (out_dir, learner, state, batch) -> None, extra plots written
            after the standard outputs.
    """

    name: str
    description: str
    full: Setting
    quick: Setting
    alphas: tuple[float, ...] = (0.0, 1e-3)
    params: dict = dataclasses.field(default_factory=dict)
    figures: Callable | None = None

    def setting(self, quick: bool, efficient: bool = False) -> Setting:
        setting = self.quick if quick else self.full
        return setting.efficient() if efficient else setting


def _reaching_figures(out, learner, state, batch) -> None:
    from jaxps.tasks.reaching_figures import save_reaching_figures

    save_reaching_figures(out, learner, state, batch)


EXPERIMENTS: dict[str, Experiment] = {}


def register(experiment: Experiment) -> None:
    """Add an experiment to the registry (``jaxps run NAME`` finds it)."""
    EXPERIMENTS[experiment.name] = experiment


def get_experiment(name: str) -> Experiment:
    """Look up an experiment by name; ValueError listing the known names otherwise."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(sorted(EXPERIMENTS))}")
    return EXPERIMENTS[name]


_ARM_SEARCH = {"name": "cma_es", "max_generations": 200}
# --efficient: Nλ = 4 instead of 4 + ⌊3 ln F⌋ = 10 (the reward is smooth: CMA-ES from home
# needs 207 rollouts per task instead of 320; it needs solved_first, which EFFICIENT has).
# Not on reaching: there Nλ = 8 solves 82.5 % of the targets from home within the cap
# against 95 % (a probe, benchmarks/README.md "Session 8")
_ARM_SMALL_POPULATION = {"pop_size": 4}
# --efficient: hindsight labels (θ* consolidated at the hand position it reaches, not at the
# target it missed by up to 1 cm): 32 seeds, total 753 -> 540 (10 links) and 788 -> 588
# (20 links), held-out success 0.95 -> 1.00 (benchmarks/README.md, "Session 10"). Not on
# reaching: totals within the noise, held-out success lower in both sets of 16 seeds
_ARM_HINDSIGHT = {"hindsight": True}
register(Experiment(
    name="planar-arm",
    description="10-DOF planar arm, static postures reaching 2-D targets (seed Fig. 3.6/3.7)",
    full=Setting(task={"name": "planar-arm"}, search=_ARM_SEARCH, seeds=16,
                 efficient_search=_ARM_SMALL_POPULATION, efficient_config=_ARM_HINDSIGHT,
                 config=LearnerConfig(n_train_tasks=100, n_eval_tasks=64)),
    quick=Setting(task={"name": "planar-arm"}, search=_ARM_SEARCH, seeds=4,
                  efficient_search=_ARM_SMALL_POPULATION, efficient_config=_ARM_HINDSIGHT,
                  config=LearnerConfig(n_train_tasks=60, n_eval_tasks=32)),
    alphas=(0.0, 1e-3),
    params={"ridge": 1e-5},
))

_REACHING_TASK = {"name": "reaching", "n_kernels": 3, "n_steps": 60}
_REACHING_SKILL = {"name": "elm", "n_hidden": 50}  # the seed's N_H for joint space
# CMA-ES from home needs a median 63 generations on the 2 x 2 grid; within 200 it solves
# 97 % of the targets (120: 84 %), see benchmarks/README.md
_REACHING_SEARCH = {"name": "cma_es", "max_generations": 200}
# --efficient: one ELM per opening of the 2 x 2 grid (a 2 x 2 tiling of the target box),
# so that no prediction blends the solutions of two openings, and 3 generations of polish
# (the first success is a rough solution; a polished θ* keeps PS consistent), and where PS
# fails, a start from the θ* of the nearest solved target of the same opening too; and a
# search from home first moves the goal offsets alone, for up to 60 generations
# (``jaxps.subspace``): the first search of each opening costs about half as much (16
# seeds, total 10,228 -> 7,768; benchmarks/README.md, "Session 11"); and a search from
# PS's side that stops closing its gap for 80 generations gives up for the search from
# home (``jaxps.fallback``): capped searches on targets scratch solves 12 -> 6 and 4 -> 3
# in two sets of 16 seeds, the totals within the noise ("Session 12"); since session 13
# the fallback searches R alone (within the same cap; a cap of its own, the option
# fallback_own_cap, came out within the noise) and polish is 1 generation, not 3: totals
# 8,144 -> 8,176 and 8,688 -> 7,614, capped where scratch solves 3 -> 2 and 6 -> 2
# ("Session 13"); since session 14 a task still unsolved gets a last search from home
# with a cap of its own (``retry_from_home``): capped searches 2 -> 0 and 2 -> 0 in the two
# sets, 2 retries in each (one in 400 tasks, 550-1,670 rollouts each), and 11 -> 4 on a
# third set (seeds 200-215), whose mean total rises 10 % ("Session 14"); since session 15
# the last search has twice the population (``retry_pop_size`` 26 = 2 × the search's Nλ
# for F = 28, IPOP-style): CMA-ES from home alone, 4 keys on each of 60 targets where a
# fallback or a retry ran, solves 96 % within the cap with Nλ = 26 against 81 % with 13,
# and the capped searches on targets scratch solves are 0, 0, 0 in the three sets
# ("Session 15"); since session 17 the learner's searches start with σ₀ = 0.07 instead of
# the task's 0.1 (a search from home, and the upper clip of the σ₀ from what PS knows):
# over 64 seeds scratch/PS 5.09 -> 5.61 (90 % CI 4.21-6.01 -> 5.35-6.25), >= 5 on each of
# the four sets of 16, held-out success 0.475-0.55 -> 0.55-0.60, and 4.82 -> 5.02 on a
# fifth set run after the choice; σ₀ 0.2 made it worse (seeds 0-15: 8,952 -> 13,586)
# ("Session 17"). The reference, CMA-ES from home, keeps
# the task's σ₀ (the seed's algorithm)
_REACHING_TILED = {"name": "tiled", "cells": [2, 2], "n_hidden": 50}
_REACHING_EFFICIENT_SEARCH = {"polish_generations": 1, "sigma0": 0.07}
_REACHING_STARTS = {"start_from_nearest": True, "subspace_generations": 60,
                    "fallback_window": 80, "retry_from_home": True, "retry_pop_size": 26}
register(Experiment(
    name="reaching",
    description="humanoid upper body reaching through a grid, MuJoCo C or MJX (seed Fig. 3.2)",
    full=Setting(task=_REACHING_TASK, skill=_REACHING_SKILL, efficient_skill=_REACHING_TILED,
                 efficient_config=_REACHING_STARTS, efficient_search=_REACHING_EFFICIENT_SEARCH,
                 search=_REACHING_SEARCH, seeds=8,
                 config=LearnerConfig(n_train_tasks=50, n_eval_tasks=20)),
    quick=Setting(task=_REACHING_TASK, skill=_REACHING_SKILL, efficient_skill=_REACHING_TILED,
                  efficient_config=_REACHING_STARTS, efficient_search=_REACHING_EFFICIENT_SEARCH,
                  search=_REACHING_SEARCH, seeds=3,
                  config=LearnerConfig(n_train_tasks=40, n_eval_tasks=10)),
    alphas=(1e-3,),
    params={"ridge": 1e-5},
    figures=_reaching_figures,
))
