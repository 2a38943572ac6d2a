"""Two processes on localhost through jax.distributed, 2 simulated CPU devices each: the
learners sharded over the 4 global devices give the same rollouts as one process, and a
two-process run killed after a checkpoint resumes to the same history."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
from _tiny import LEARNER, PARAMS

from jaxps import make_batch, run_batch

TESTS = os.path.dirname(os.path.abspath(__file__))
CHILD = textwrap.dedent("""
    import json, os, signal, sys
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2,
                               process_id=int(sys.argv[2]))
    sys.path.insert(0, {tests!r})
    from _tiny import LEARNER, PARAMS
    from jaxps import io, make_batch, run_batch
    assert jax.device_count() == 4 and jax.local_device_count() == 2
    ckpt, kill_after, resume = sys.argv[3], int(sys.argv[4]), sys.argv[5] == "resume"
    batch = make_batch(LEARNER, 0, 5, PARAMS)  # 5 learners on 4 devices: padded to 8
    start = io.load_checkpoint(ckpt, LEARNER, batch, {{"run": "mp"}}) if resume else None

    def on_chunk(done, state, history):
        if jax.process_index() == 0:
            io.save_checkpoint(ckpt, LEARNER, done, state, history, {{"run": "mp"}})
        if done == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    _, hist, _ = run_batch(LEARNER, batch, 3, progress=None, on_chunk=on_chunk, start=start,
                           devices="all")
    print("RESULT " + json.dumps({{"rollouts": hist.rollouts.tolist(),
                                  "consolidated": hist.consolidated.tolist(),
                                  "r_opt": hist.r_opt.tolist()}}), flush=True)
""").format(tests=TESTS)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(ckpt, kill_after=0, resume=False):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    address = f"127.0.0.1:{free_port()}"
    return [subprocess.Popen([sys.executable, "-c", CHILD, address, str(i), str(ckpt),
                              str(kill_after), "resume" if resume else "new"], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for i in range(2)]


def results(procs, timeout=240):
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=timeout)
        line = next((ln for ln in stdout.splitlines() if ln.startswith("RESULT ")), None)
        assert p.returncode == 0 and line, stderr[-3000:]
        out.append(json.loads(line[len("RESULT "):]))
    return out


def test_two_processes_equal_one_and_resume_after_a_kill(tmp_path):
    batch = make_batch(LEARNER, 0, 5, PARAMS)
    _, reference, _ = run_batch(LEARNER, batch, 3, progress=None)
    # an uninterrupted two-process run: both processes see the whole history
    for res in results(launch(tmp_path / "a.npz")):
        np.testing.assert_array_equal(res["rollouts"], reference.rollouts)
        np.testing.assert_array_equal(res["consolidated"], reference.consolidated)
        np.testing.assert_allclose(res["r_opt"], reference.r_opt, rtol=1e-4, atol=1e-6)
    # killed after the first chunk's checkpoint (both processes), then resumed
    ckpt = tmp_path / "b.npz"
    killed = launch(ckpt, kill_after=3)
    deadline = time.time() + 240
    while any(p.poll() is None for p in killed) and time.time() < deadline:
        time.sleep(0.2)
    for p in killed:  # a process whose peer died may hang in a collective: end it
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.communicate()
    assert ckpt.exists()
    for res in results(launch(ckpt, resume=True)):
        np.testing.assert_array_equal(res["rollouts"], reference.rollouts)
        np.testing.assert_array_equal(res["consolidated"], reference.consolidated)


def test_cli_distributed_two_processes_one_writer(tmp_path):
    port = free_port()
    procs = []
    for i in range(2):
        env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
               "JAX_PLATFORMS": "cpu", "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
               "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(i)}
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "jaxps", "run", "planar-arm", "--quick", "--seeds", "1",
             "--distributed", "--out", str(tmp_path / "run")], env=env, text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    assert "device cpu: cpu" in outs[0][0] and "x4" in outs[0][0]  # 4 global devices
    assert "process 1 of 2 joined" in outs[1][0] and "tasks" not in outs[1][0]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["n_learners"] == 2 and summary["n_train_tasks"] == 60


def test_a_job_that_cannot_start_exits_2_with_one_line(tmp_path):
    """Process 0 of 2 whose peer never starts, and a malformed coordinator address: each
    process exits 2 with one line naming the coordinator, within the timeout, and writes
    nothing."""
    port = free_port()
    cases = [(f"127.0.0.1:{port}", f"the coordinator 127.0.0.1:{port}"),
             ("bogus", "JAX_COORDINATOR_ADDRESS must be host:port, got 'bogus'")]
    procs = []
    for address, _ in cases:
        env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COORDINATOR_ADDRESS": address,
               "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"}
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "jaxps", "run", "planar-arm", "--quick", "--distributed",
             "--distributed-timeout", "3", "--out", str(tmp_path / "run")], env=env,
            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    errs = []
    try:
        for p, (_, needle) in zip(procs, cases, strict=True):
            _, err = p.communicate(timeout=120)
            assert p.returncode == 2, err[-3000:]
            assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err
            errs.append(err)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert "did not start within 3 s" in errs[0]
    assert not (tmp_path / "run").exists()
