"""Checks of the environment a run depends on, each a ValueError naming the variable:
MUJOCO_GL (MuJoCo's renderer, for a task of ``MUJOCO_TASKS``), XLA_FLAGS and
JAX_PLATFORMS (JAX's backend). XLA ends a process on a flag it does not know (a C++
fatal error, no Python exception), so the backend is first started in a forked child."""

from __future__ import annotations

import ctypes.util
import os
import re

# MuJoCo's accepted values of MUJOCO_GL on Linux, and the library each needs.
MUJOCO_GL = {"": None, "glfw": None, "glx": None, "egl": "EGL", "osmesa": "OSMesa",
             "enable": None, "enabled": None, "on": None, "true": None, "1": None,
             "disable": None, "disabled": None, "off": None, "false": None, "0": None}


# The registered tasks that run on MuJoCo: only their runs read MUJOCO_GL.
MUJOCO_TASKS = ("reaching",)


def check_mujoco_gl(environ=os.environ) -> None:
    """MUJOCO_GL names a renderer MuJoCo knows, whose library this machine has."""
    value = environ.get("MUJOCO_GL")
    if value is None:
        return
    key = value.lower().strip()
    if key not in MUJOCO_GL:
        raise ValueError(f"MUJOCO_GL={value!r} is not a renderer MuJoCo knows (egl, glfw, "
                         "osmesa, ...); unset it for MuJoCo's default")
    library = MUJOCO_GL[key]
    if library is not None and ctypes.util.find_library(library) is None:
        raise ValueError(f"MUJOCO_GL={value!r} needs lib{library}, which this machine "
                         f"lacks; install it, or unset MUJOCO_GL")


def start_jax() -> None:
    """Start JAX's backend where it is safe to: in a forked child first (XLA_FLAGS or
    JAX_PLATFORMS set), so that a bad value is one ValueError naming it, not a fatal
    error. Call before ``jax.distributed.initialize`` and before anything touches a
    device."""
    import jax

    names = [n for n in ("XLA_FLAGS", "JAX_PLATFORMS") if os.environ.get(n)]
    if not names or not hasattr(os, "fork"):
        return
    status, message = _in_child(jax.devices)
    if status:
        shown = ", ".join(f"{n}={os.environ[n]!r}" for n in names)
        raise ValueError(f"{shown}: JAX cannot start a device ({message or 'it exited'})")


def _in_child(call) -> tuple[int, str]:
    """(exit status, last line of stderr) of ``call()`` in a forked child."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report on the pipe, never return
        os.close(read)
        os.dup2(write, 1)
        os.dup2(write, 2)
        try:
            call()
        except BaseException as err:  # noqa: BLE001 - everything is the child's answer
            os.write(write, f"{type(err).__name__}: {err}".splitlines()[0].encode())
            os._exit(1)
        os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        text = pipe.read().decode(errors="replace")
    _, status = os.waitpid(pid, 0)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    fatal = [ln for ln in lines if re.match(r"F\d{4} ", ln)]  # XLA's fatal error, if any
    line = (fatal or lines or [""])[-1 if not fatal else 0]
    return os.waitstatus_to_exitcode(status), re.sub(r"^F\d{4} [\d:.]+\s+\d+ \S+\] ", "",
                                                     line).strip()
