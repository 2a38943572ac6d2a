"""jaxps: incremental bootstrapping of parameterized motor skills in JAX.

A parameterized skill PS(τ) (an ELM readout, the thesis's Eq. 3.2) maps a task τ to
policy parameters θ; every new task starts a policy search (CMA-ES) from PS(τ), and each
success is consolidated back into PS by a regularized OS-ELM update, so that rollouts per
task fall towards zero. A learner is made of parts a user can swap: a Task
(``jaxps.tasks``), a Skill (``jaxps.skills``), a Search (``jaxps.search``) and a plan of
stages (``jaxps.stages``). The named experiments and ``jaxps run`` are the application
layer, ``jaxps.app``.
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
    "Learner": "jaxps.learner",
    "LearnerConfig": "jaxps.learner",
    "LearnerParams": "jaxps.learner",
    "LearnerState": "jaxps.learner",
    "TaskRecord": "jaxps.learner",
    "build_learner": "jaxps.learner",
    "evaluate": "jaxps.learner",
    "make_learner": "jaxps.learner",
    "make_params": "jaxps.learner",
    "sample_tasks": "jaxps.learner",
    "scratch": "jaxps.learner",
    "search_task": "jaxps.learner",
    "run_active": "jaxps.active",
    "run_active_tasks": "jaxps.active",
    "DMP": "jaxps.dmp",
    "DMPConfig": "jaxps.dmp",
    "Trajectory": "jaxps.dmp",
    "make_dmp": "jaxps.dmp",
    "ELM": "jaxps.elm",
    "ELMState": "jaxps.elm",
    "make_elm": "jaxps.elm",
    "readout_norm": "jaxps.elm",
    "Suggestion": "jaxps.hyperparameters",
    "suggest_hyperparameters": "jaxps.hyperparameters",
    "load_history": "jaxps.io",
    "load_skill": "jaxps.io",
    "save_history": "jaxps.io",
    "save_skill": "jaxps.io",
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
    "Job": "jaxps.stages",
    "Stage": "jaxps.stages",
    "TaskContext": "jaxps.stages",
    "THESIS": "jaxps.stages",
    "RolloutInfo": "jaxps.tasks",
    "Task": "jaxps.tasks",
    "finite_or_worst": "jaxps.tasks",
    "make_task": "jaxps.tasks",
    "uniform_box_sampler": "jaxps.tasks",
    "make_planar_arm": "jaxps.tasks.planar_arm",
}
_MODULES = {"tasks": "jaxps.tasks", "plot": "jaxps.plot", "studies": "jaxps.studies",
            "search": "jaxps.search", "skills": "jaxps.skills", "stages": "jaxps.stages",
            "io": "jaxps.io", "distributed": "jaxps.distributed", "app": "jaxps.app"}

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
    "Stage", "Job", "TaskContext", "THESIS",
    "Task", "RolloutInfo", "make_task", "make_planar_arm", "finite_or_worst",
    "uniform_box_sampler",
    "Learner", "LearnerConfig", "LearnerParams", "LearnerState", "TaskRecord",
    "make_learner", "make_params", "build_learner", "evaluate", "sample_tasks", "scratch",
    "search_task",
    "Batch", "make_batch", "run_batch", "run_scratch",
    "save_skill", "load_skill", "save_history", "load_history",
    "tasks", "skills", "search", "stages", "plot", "studies", "io", "distributed", "app",
]
