"""Several processes (hosts) through ``jax.distributed``, set up from the cluster's
environment: SLURM (and the other clusters JAX detects) or the variables
JAX_COORDINATOR_ADDRESS (host:port), JAX_NUM_PROCESSES and JAX_PROCESS_ID."""

from __future__ import annotations

import os


def initialize() -> tuple[int, int]:
    """Join the job; returns (this process's index, number of processes).

    Call before anything touches a JAX device. On CPUs the cross-process collectives go
    through gloo.
    """
    import jax

    if os.environ.get("JAX_PLATFORMS", "").startswith("cpu") or not _has_accelerator():
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    env = os.environ
    if "JAX_COORDINATOR_ADDRESS" in env:
        try:
            n, i = int(env["JAX_NUM_PROCESSES"]), int(env["JAX_PROCESS_ID"])
        except (KeyError, ValueError):
            raise ValueError("--distributed: JAX_COORDINATOR_ADDRESS needs integer "
                             "JAX_NUM_PROCESSES and JAX_PROCESS_ID") from None
        jax.distributed.initialize(env["JAX_COORDINATOR_ADDRESS"], n, i)
    else:
        try:
            jax.distributed.initialize()  # SLURM, Open MPI, ...: JAX's cluster detection
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"--distributed: no cluster found in the environment ({err}); "
                             "set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and "
                             "JAX_PROCESS_ID, or run under SLURM") from None
    return jax.process_index(), jax.process_count()


def _has_accelerator() -> bool:
    """Whether a GPU plugin is installed (without initializing a backend)."""
    import importlib.util

    return any(importlib.util.find_spec(m) is not None
               for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin"))


def is_writer() -> bool:
    """Whether this process writes outputs and checkpoints (process 0, or the only one)."""
    import jax

    return jax.process_index() == 0
