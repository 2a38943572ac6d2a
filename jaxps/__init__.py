"""jaxps: incremental bootstrapping of parameterized motor skills in JAX.

A parameterized skill PS(τ) (an ELM readout, seed Eq. 3.2) maps a task τ to policy
parameters θ; every new task starts a policy search (CMA-ES) from PS(τ), and each success
is consolidated back into PS by a regularized OS-ELM update, so that rollouts per task
fall towards zero. A learner is made of three parts a user can swap: a Task
(``jaxps.tasks``), a Skill (``jaxps.skills``) and a Search (``jaxps.search``).

Public API (benchmarks and notebooks use only this and ``jaxps.tasks``):
"""

import ctypes.util as _ctypes_util
import importlib as _importlib
import os as _os

# Headless with an EGL library: MuJoCo's offscreen renderer through EGL. Without one,
# leave MuJoCo's default (importing mujoco with MUJOCO_GL=egl and no libEGL fails).
if not _os.environ.get("DISPLAY") and "MUJOCO_GL" not in _os.environ:
    if _ctypes_util.find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"

# Every public name, and the module that defines it: imported on first use, so that
# ``import jaxps`` (and the CLI's ``--help``) does not pay for JAX, MuJoCo or matplotlib.
_EXPORTS = {
    "Learner": "jaxps.bootstrap",
    "LearnerConfig": "jaxps.bootstrap",
    "LearnerParams": "jaxps.bootstrap",
    "LearnerState": "jaxps.bootstrap",
    "TaskRecord": "jaxps.bootstrap",
    "build_learner": "jaxps.bootstrap",
    "evaluate": "jaxps.bootstrap",
    "make_learner": "jaxps.bootstrap",
    "make_params": "jaxps.bootstrap",
    "regularized_objective": "jaxps.bootstrap",
    "sample_tasks": "jaxps.bootstrap",
    "scratch": "jaxps.bootstrap",
    "search_task": "jaxps.bootstrap",
    "DMP": "jaxps.dmp",
    "DMPConfig": "jaxps.dmp",
    "Trajectory": "jaxps.dmp",
    "make_dmp": "jaxps.dmp",
    "ELM": "jaxps.elm",
    "ELMState": "jaxps.elm",
    "make_elm": "jaxps.elm",
    "readout_norm": "jaxps.elm",
    "EFFICIENT": "jaxps.app.presets",
    "EXPERIMENTS": "jaxps.app.presets",
    "Experiment": "jaxps.app.presets",
    "Setting": "jaxps.app.presets",
    "get_experiment": "jaxps.app.presets",
    "load_history": "jaxps.io",
    "load_skill": "jaxps.io",
    "save_history": "jaxps.io",
    "save_skill": "jaxps.io",
    "device_description": "jaxps.app.report",
    "ratio_interval": "jaxps.app.report",
    "ratio_with_interval": "jaxps.app.report",
    "summarize": "jaxps.app.report",
    "tail_comparison": "jaxps.app.report",
    "Batch": "jaxps.runner",
    "make_batch": "jaxps.runner",
    "run_batch": "jaxps.runner",
    "run_scratch": "jaxps.runner",
    "Search": "jaxps.search",
    "SearchParams": "jaxps.search",
    "SearchResult": "jaxps.search",
    "default_pop_size": "jaxps.search",
    "es_search": "jaxps.search",
    "pg_search": "jaxps.search",
    "make_contextual_cmaes": "jaxps.search",
    "ELMParams": "jaxps.skills",
    "Skill": "jaxps.skills",
    "elm_skill": "jaxps.skills",
    "nearest_skill": "jaxps.skills",
    "tiled_skill": "jaxps.skills",
    "RolloutInfo": "jaxps.tasks",
    "Task": "jaxps.tasks",
    "finite_or_worst": "jaxps.tasks",
    "make_task": "jaxps.tasks",
    "uniform_box_sampler": "jaxps.tasks",
    "make_planar_arm": "jaxps.tasks.planar_arm",
    "run_experiment": "jaxps.app.workflow",
}
_MODULES = {"tasks": "jaxps.tasks", "plot": "jaxps.plot", "studies": "jaxps.studies",
            "search": "jaxps.search", "skills": "jaxps.skills", "io": "jaxps.io",
            "distributed": "jaxps.distributed"}

__version__ = "0.2.0"  # also jaxps.app.cli.VERSION



def __getattr__(name):
    if name in _MODULES:
        return _importlib.import_module(_MODULES[name])
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxps' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_EXPORTS, *_MODULES])


__all__ = [
    "DMP", "DMPConfig", "Trajectory", "make_dmp",
    "ELM", "ELMState", "make_elm", "readout_norm",
    "Skill", "ELMParams", "elm_skill", "nearest_skill", "tiled_skill",
    "Search", "SearchParams", "SearchResult", "default_pop_size", "es_search", "pg_search",
    "make_contextual_cmaes",
    "Task", "RolloutInfo", "make_task", "make_planar_arm", "finite_or_worst",
    "uniform_box_sampler",
    "Learner", "LearnerConfig", "LearnerParams", "LearnerState", "TaskRecord",
    "make_learner", "make_params", "build_learner", "evaluate", "sample_tasks", "scratch",
    "search_task", "regularized_objective",
    "Batch", "make_batch", "run_batch", "run_scratch",
    "EFFICIENT", "EXPERIMENTS", "Experiment", "Setting", "get_experiment", "run_experiment",
    "device_description", "ratio_interval", "ratio_with_interval", "summarize", "tail_comparison",
    "save_skill", "load_skill", "save_history", "load_history",
    "tasks", "skills", "search", "plot", "studies", "io", "distributed",
]
