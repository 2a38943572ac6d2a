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

from jaxps import tasks  # noqa: E402
from jaxps.bootstrap import (  # noqa: E402
    Learner,
    LearnerConfig,
    LearnerParams,
    LearnerState,
    TaskRecord,
    build_learner,
    evaluate,
    make_learner,
    make_params,
    regularized_objective,
    sample_tasks,
    scratch,
    search_task,
)
from jaxps.dmp import DMP, DMPConfig, Trajectory, make_dmp  # noqa: E402
from jaxps.elm import ELM, ELMState, make_elm, readout_norm  # noqa: E402
from jaxps.experiments import (  # noqa: E402
    EFFICIENT,
    EXPERIMENTS,
    Experiment,
    Setting,
    get_experiment,
)
from jaxps.io import load_history, load_skill, save_history, save_skill  # noqa: E402
from jaxps.report import device_description, summarize, tail_comparison  # noqa: E402
from jaxps.runner import Batch, make_batch, run_batch, run_scratch  # noqa: E402
from jaxps.search import (  # noqa: E402
    Search,
    SearchParams,
    SearchResult,
    default_pop_size,
    es_search,
    pg_search,
)
from jaxps.skills import ELMParams, Skill, elm_skill, nearest_skill  # noqa: E402
from jaxps.tasks import (  # noqa: E402
    RolloutInfo,
    Task,
    finite_or_worst,
    make_task,
    uniform_box_sampler,
)
from jaxps.tasks.planar_arm import make_planar_arm  # noqa: E402
from jaxps.workflow import run_experiment  # noqa: E402

__version__ = "0.2.0"

# Imported on first use (matplotlib and the studies are heavy and optional).
_LAZY = {"plot": "jaxps.plot", "studies": "jaxps.studies", "search": "jaxps.search",
         "skills": "jaxps.skills"}


def __getattr__(name):
    if name in _LAZY:
        return _importlib.import_module(_LAZY[name])
    raise AttributeError(f"module 'jaxps' has no attribute {name!r}")


__all__ = [
    "DMP", "DMPConfig", "Trajectory", "make_dmp",
    "ELM", "ELMState", "make_elm", "readout_norm",
    "Skill", "ELMParams", "elm_skill", "nearest_skill",
    "Search", "SearchParams", "SearchResult", "default_pop_size", "es_search", "pg_search",
    "Task", "RolloutInfo", "make_task", "make_planar_arm", "finite_or_worst",
    "uniform_box_sampler", "tasks",
    "Learner", "LearnerConfig", "LearnerParams", "LearnerState", "TaskRecord",
    "make_learner", "make_params", "build_learner", "evaluate", "sample_tasks", "scratch",
    "search_task", "regularized_objective",
    "Batch", "make_batch", "run_batch", "run_scratch",
    "EFFICIENT", "EXPERIMENTS", "Experiment", "Setting", "get_experiment", "run_experiment",
    "device_description", "summarize", "tail_comparison",
    "save_skill", "load_skill", "save_history", "load_history",
    "plot", "studies",
]
