"""``python tests/_tiny_cli.py run tiny ...``: the CLI with a tiny experiment registered,
for tests of whole runs in a subprocess (seconds, not minutes). Its task is a 4-link arm
rolled out in NumPy through ``from_callback``; JAXPS_TEST_SLEEP seconds of sleep per
batch of rollouts make a chunk take long enough to be interrupted, and JAXPS_TEST_FSIZE
bytes limit every file the run writes (RLIMIT_FSIZE: EFBIG, as ENOSPC on a full disk)."""

import os
import resource
import sys
import time

import numpy as np

from jaxps import LearnerConfig, tasks
from jaxps.app.cli import main
from jaxps.app.presets import Experiment, register

LINKS = np.full(4, 0.25)
TOLERANCE = 0.03


def arm_rollouts(thetas, taus):
    time.sleep(float(os.environ.get("JAXPS_TEST_SLEEP", "0")))
    phi = np.cumsum(thetas, axis=1)
    hand = np.stack([np.cos(phi) @ LINKS, np.sin(phi) @ LINKS], axis=1)
    error = np.linalg.norm(hand - taus, axis=1)
    return -(error**2), error, error <= TOLERANCE


def slow_arm():
    return tasks.from_callback("slow-arm", arm_rollouts, task_low=[0.4, 0.1],
                               task_high=[0.6, 0.3], theta_home=np.full(4, 0.15),
                               reward_threshold=-(TOLERANCE**2), sigma0=0.1)


tasks.register("slow-arm", slow_arm)
TINY = Experiment(name="tiny", description="a 4-link arm, 6 tasks (tests)",
                  task={"name": "slow-arm"}, skill={"name": "elm", "n_hidden": 8},
                  search={"name": "cma_es", "pop_size": 6, "max_generations": 40},
                  config=LearnerConfig(n_train_tasks=6, n_eval_tasks=4), seeds=2,
                  quick={}, chunk_size=2, params={"ridge": 1e-4})

if __name__ == "__main__":
    register(TINY)  # (registered only here: the tests of the presets iterate over them)
    if os.environ.get("JAXPS_TEST_FSIZE"):
        limit = int(os.environ["JAXPS_TEST_FSIZE"])
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    sys.exit(main(sys.argv[1:]))
