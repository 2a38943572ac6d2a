"""Several processes (hosts) through ``jax.distributed``, set up from the cluster's
environment: SLURM (and the other clusters JAX detects) or the variables
JAX_COORDINATOR_ADDRESS (host:port), JAX_NUM_PROCESSES and JAX_PROCESS_ID."""

from __future__ import annotations

import os
import sys
import threading

DEFAULT_TIMEOUT_S = 60
# JAX's own start-up timeout lies this far behind ours: it aborts the process (a C++
# fatal error and its stack trace), the watchdog exits with one line first.
_JAX_TIMEOUT_MARGIN_S = 60


def initialize(timeout: float = DEFAULT_TIMEOUT_S) -> tuple[int, int]:
    """Join the job; returns (this process's index, number of processes).

    Call before anything touches a JAX device. On CPUs the cross-process collectives go
    through gloo. A job that has not started after ``timeout`` seconds (a peer that never
    starts, no coordinator, an unroutable address) ends this process with one line on
    stderr naming the coordinator, exit status 2 (nothing has been written yet).

    Raises:
        ValueError: the environment names no cluster, or a malformed address or count.
    """
    import jax

    if os.environ.get("JAX_PLATFORMS", "").startswith("cpu") or not _has_accelerator():
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    env = os.environ
    jax_timeout = int(timeout) + _JAX_TIMEOUT_MARGIN_S
    if "JAX_COORDINATOR_ADDRESS" in env:
        address, n, i = _from_environment(env)
        with _Watchdog(timeout, f"the coordinator {address} (process {i} of {n})"):
            jax.distributed.initialize(address, n, i, initialization_timeout=jax_timeout)
    else:
        try:
            with _Watchdog(timeout, "the cluster's coordinator"):
                jax.distributed.initialize(initialization_timeout=jax_timeout)
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"--distributed: no cluster found in the environment ({err}); "
                             "set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and "
                             "JAX_PROCESS_ID, or run under SLURM") from None
    return jax.process_index(), jax.process_count()


def _from_environment(env) -> tuple[str, int, int]:
    """(host:port, processes, this process's index) from the JAX_* variables, checked."""
    address = env["JAX_COORDINATOR_ADDRESS"]
    host, _, port = address.rpartition(":")
    if not host or not port.isascii() or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--distributed: JAX_COORDINATOR_ADDRESS must be host:port, got "
                         f"{address!r}")
    try:
        n, i = int(env["JAX_NUM_PROCESSES"]), int(env["JAX_PROCESS_ID"])
    except (KeyError, ValueError):
        raise ValueError("--distributed: JAX_COORDINATOR_ADDRESS needs integer "
                         "JAX_NUM_PROCESSES and JAX_PROCESS_ID") from None
    if n < 1:
        raise ValueError(f"--distributed: JAX_NUM_PROCESSES must be a positive integer (the "
                         f"job's processes), got {n}")
    if not 0 <= i < n:
        raise ValueError(f"--distributed: JAX_PROCESS_ID must be in [0, JAX_NUM_PROCESSES), "
                         f"got {i} of {n}")
    return address, n, i


class _Watchdog:
    """Within ``with``: after ``timeout`` seconds, one line on stderr and ``os._exit(2)``
    (the start-up blocks in C++, where no Python exception reaches)."""

    def __init__(self, timeout: float, whom: str):
        self._timer = threading.Timer(timeout, self._fire, args=(timeout, whom))
        self._timer.daemon = True

    @staticmethod
    def _fire(timeout, whom) -> None:
        sys.stderr.write(f"jaxps: error: --distributed: the job did not start within "
                         f"{timeout:g} s at {whom}: check that every process was started "
                         "with the same address and that it is reachable "
                         "(--distributed-timeout SECONDS)\n")
        sys.stderr.flush()
        os._exit(2)

    def __enter__(self) -> _Watchdog:
        self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self._timer.cancel()


def _has_accelerator() -> bool:
    """Whether a GPU plugin is installed (without initializing a backend)."""
    import importlib.util

    return any(importlib.util.find_spec(m) is not None
               for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin"))


def is_writer() -> bool:
    """Whether this process writes outputs and checkpoints (process 0, or the only one)."""
    import jax

    return jax.process_index() == 0
