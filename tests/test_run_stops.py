"""A run that cannot go on stops with one line and loses nothing: SIGINT mid-run, an
output it cannot write (a file-size limit, as on a full disk), an environment JAX or
MuJoCo cannot start in, a used output folder. The runs are of a tiny experiment
(``_tiny_cli.py``) in subprocesses."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxps import io

TINY_CLI = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_tiny_cli.py")


def tiny(*args, env=None, **kwargs):
    """``jaxps run tiny ARGS`` (the tiny experiment's CLI) as a Popen."""
    return subprocess.Popen([sys.executable, TINY_CLI, "run", "tiny", *args], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, **(env or {})}, **kwargs)


def finish(proc, timeout=300):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def same_history(a, b):
    ha, hb = io.load_history(a / "history.npz"), io.load_history(b / "history.npz")
    assert set(ha) == set(hb)
    for name in ha:
        np.testing.assert_array_equal(ha[name], hb[name], err_msg=name)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "run"
    status, _, err = finish(tiny("--out", str(out), "--quiet"))
    assert status == 0, err[-3000:]
    return out


def test_sigint_then_a_full_disk_lose_nothing_and_resume_completes(tmp_path, uninterrupted):
    """SIGINT while a chunk runs: that chunk is written, one line, exit 130. Resumed under
    a 60 kB file-size limit (EFBIG, as ENOSPC on a full disk): the learners and the
    reference finish and are checkpointed, rollouts.png does not fit: one line naming it
    and what was kept, exit 2. Resumed again: the history of an uninterrupted run, the
    reference from its checkpoint. No temporary file and no lock file is left at any point;
    the summary's times are of all three commands."""
    out = tmp_path / "run"
    proc = tiny("--out", str(out), env={"JAXPS_TEST_SLEEP": "0.02"})  # ~1 s per chunk
    deadline = time.time() + 240
    while not (out / "checkpoint.npz").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # a later chunk is in flight
    status, _, err = finish(proc)
    assert status == 130, err[-3000:]
    assert err.count("\n") == 2 and "Traceback" not in err, err  # the stop's notice, its line
    assert err.startswith("jaxps: stopping after ") and "; Ctrl-C again stops now (" in err
    done = io.read_checkpoint_header(out / "checkpoint.npz")["tasks_done"]
    assert f"interrupted after task {done} of 6" in err and 2 <= done < 6, err
    assert f"continue with: jaxps run tiny --out {out} --resume" in err
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
    assert not (out / ".jaxps.lock").exists()
    first = json.loads((out / "elapsed.json").read_text())
    assert first["commands"] == 1 and first["learners_s"] >= 0.5  # >= 2 tasks of sleeps

    status, stdout, err = finish(tiny("--out", str(out), "--resume",
                                      env={"JAXPS_TEST_FSIZE": "60000"}))
    assert status == 2, err[-3000:]
    assert f"resuming after task {done}" in stdout
    assert "4 learners (2 seeds × 2 α), 6 tasks" in stdout.splitlines()[0]
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"cannot write {out / 'rollouts.png'}: File too large" in err
    assert "checkpoints of all 6 tasks kept; resume with: jaxps run tiny" in err
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
    assert not (out / "summary.json").exists() and not (out / ".jaxps.lock").exists()

    status, stdout, err = finish(tiny("--out", str(out), "--resume"))
    assert status == 0, err[-3000:]
    assert "the reference's first 6 tasks from" in stdout
    same_history(out, uninterrupted)
    ours, theirs = (json.loads((d / "summary.json").read_text()) for d in (out, uninterrupted))
    assert ours["scratch_rollouts_per_task"] == theirs["scratch_rollouts_per_task"]
    assert ours["conditions"] == theirs["conditions"]
    assert ours["commands"] == 3 and theirs["commands"] == 1
    assert ours["wall_s"] >= first["learners_s"] and ours["scratch_wall_s"] > 0
    assert ours["total_wall_s"] >= ours["wall_s"] + ours["scratch_wall_s"]
    assert "whole run [s], 3 commands" in stdout
    assert not (out / ".jaxps.lock").exists() and not (uninterrupted / ".jaxps.lock").exists()


def test_a_used_folder_is_refused_without_resume_or_overwrite(tmp_path, uninterrupted):
    status, _, err = finish(tiny("--out", str(uninterrupted), "--quiet"))
    assert status == 2 and err.count("\n") == 1, err
    assert "holds a finished run (summary.json)" in err and "--overwrite" in err


@pytest.mark.parametrize("env,needle", [
    ({"JAX_PLATFORMS": "bogus"}, "JAX_PLATFORMS='bogus': JAX cannot start a device"),
    ({"XLA_FLAGS": "--garbage"}, "XLA_FLAGS='--garbage': JAX cannot start a device "
                                 "(Unknown flag in XLA_FLAGS: --garbage)"),
    ({"MUJOCO_GL": "bogus"}, "MUJOCO_GL='bogus' is not a renderer MuJoCo knows"),
])
def test_an_environment_jax_or_mujoco_cannot_start_in_is_one_line(tmp_path, env, needle):
    name = "reaching" if "MUJOCO_GL" in env else "planar-arm"  # MuJoCo's task reads it
    proc = subprocess.run([sys.executable, "-m", "jaxps", "run", name, "--quick",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=300)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert needle in proc.stderr
    assert not (tmp_path / "run").exists()


def test_a_full_stdout_is_one_line(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "jaxps", "run", "planar-arm", "--quick",
                               "--out", str(tmp_path / "run")], stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "cannot write stdout: No space left on device; nothing kept" in proc.stderr
