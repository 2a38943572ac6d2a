"""jaxps: incremental bootstrapping of parameterized motor skills in JAX.

A parameterized skill PS(τ) (an ELM readout, seed Eq. 3.2) maps a task τ to policy
parameters θ; every new task starts CMA-ES from PS(τ), and each success is consolidated
back into PS by a regularized OS-ELM update, so that rollouts per task fall towards zero.

Public API (benchmarks and notebooks use only this):
"""

import ctypes.util as _ctypes_util
import os as _os

# Headless with an EGL library: MuJoCo's offscreen renderer through EGL. Without one,
# leave MuJoCo's default (importing mujoco with MUJOCO_GL=egl and no libEGL fails).
if not _os.environ.get("DISPLAY") and "MUJOCO_GL" not in _os.environ:
    if _ctypes_util.find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"

from jaxps.bootstrap import (
    Learner,
    LearnerConfig,
    LearnerParams,
    LearnerState,
    TaskRecord,
    make_learner,
    make_params,
)
from jaxps.dmp import DMP, DMPConfig, Trajectory, make_dmp
from jaxps.elm import ELM, ELMState, make_elm, readout_norm
from jaxps.experiments import EXPERIMENTS, get_experiment, run_experiment
from jaxps.io import load_history, load_skill, save_history, save_skill
from jaxps.runner import Batch, make_batch, run_batch, run_scratch
from jaxps.search import CMASearch, SearchResult, default_pop_size, make_cma_search
from jaxps.tasks.base import RolloutInfo, Task
from jaxps.tasks.planar_arm import make_planar_arm

__version__ = "0.1.0"

__all__ = [
    "DMP", "DMPConfig", "Trajectory", "make_dmp",
    "ELM", "ELMState", "make_elm", "readout_norm",
    "CMASearch", "SearchResult", "default_pop_size", "make_cma_search",
    "Task", "RolloutInfo", "make_planar_arm",
    "Learner", "LearnerConfig", "LearnerParams", "LearnerState", "TaskRecord",
    "make_learner", "make_params",
    "Batch", "make_batch", "run_batch", "run_scratch",
    "EXPERIMENTS", "get_experiment", "run_experiment",
    "save_skill", "load_skill", "save_history", "load_history",
]
