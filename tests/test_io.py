"""Saved skills and checkpoints: bit-for-bit round trips, resuming, clear errors."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import io
from jaxps.bootstrap import LearnerConfig, make_learner, make_params
from jaxps.runner import make_batch, run_batch
from jaxps.tasks.planar_arm import make_planar_arm

TASK = make_planar_arm(n_links=4, tolerance=0.03, target_low=(0.4, 0.1), target_high=(0.6, 0.3))
CONFIG = LearnerConfig(n_train_tasks=6, n_eval_tasks=4, n_hidden=8, pop_size=6,
                       max_generations=40)
LEARNER = make_learner(TASK, CONFIG)
PARAMS = make_params(TASK, alpha=1e-3, ridge=1e-4, sigma0=0.1)


def test_skill_round_trip_and_resume_learning(tmp_path, key):
    taus, eval_taus = LEARNER.sample_tasks(jax.random.key(5))
    run = jax.jit(LEARNER.run_tasks)
    state0 = LEARNER.init(key, PARAMS)
    full_state, full = run(state0, taus, eval_taus, PARAMS)
    half_state, first = run(state0, taus[:3], eval_taus, PARAMS)
    io.save_skill(tmp_path / "s.npz", LEARNER, half_state, name="planar-arm")
    learner2, loaded, meta = io.load_skill(tmp_path / "s.npz", task=TASK)
    assert meta["experiment"] == "planar-arm" and learner2.config == CONFIG
    for tau in taus:
        np.testing.assert_array_equal(LEARNER.predict(half_state, tau),
                                      learner2.predict(loaded, tau))
    resumed_state, second = jax.jit(learner2.run_tasks)(loaded, taus[3:], eval_taus, PARAMS)
    for f in ("rollouts", "r_opt", "r_ps", "consolidated", "eval_error"):
        np.testing.assert_array_equal(np.concatenate([getattr(first, f), getattr(second, f)]),
                                      getattr(full, f), err_msg=f)
    np.testing.assert_array_equal(resumed_state.ps.w_out, full_state.ps.w_out)


def test_bad_skill_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="cannot read skill"):
        io.load_skill(bad, task=TASK)
    np.savez(tmp_path / "other.npz", meta=np.asarray('{"format": "something-else"}'))
    with pytest.raises(ValueError, match="not a jaxps-skill"):
        io.load_skill(tmp_path / "other.npz", task=TASK)
    state = LEARNER.init(jax.random.key(0), PARAMS)
    io.save_skill(tmp_path / "s.npz", LEARNER, state, name="planar-arm")
    with pytest.raises(ValueError, match="F=4"):
        io.load_skill(tmp_path / "s.npz", task=make_planar_arm())  # 10 links


KILLED_RUN = textwrap.dedent("""
    import os, signal, sys
    import jax
    sys.path.insert(0, {tests!r})
    from test_io import LEARNER, PARAMS
    from jaxps import io
    from jaxps.runner import make_batch, run_batch
    batch = make_batch(LEARNER, 0, 2, PARAMS)
    def on_chunk(done, state, history):
        io.save_checkpoint({ckpt!r}, done, state, history, {{"run": "test"}})
        if done == 4:
            os.kill(os.getpid(), signal.SIGKILL)  # interrupted mid-run
    run_batch(LEARNER, batch, 2, progress=None, on_chunk=on_chunk)
""")


def test_killed_run_resumes_to_the_same_history(tmp_path):
    ckpt = tmp_path / "checkpoint.npz"
    script = KILLED_RUN.format(tests=os.path.dirname(__file__), ckpt=str(ckpt))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == -9, proc.stderr[-2000:]
    batch = make_batch(LEARNER, 0, 2, PARAMS)
    template = jax.eval_shape(jax.vmap(LEARNER.init), batch.keys, batch.params)
    start = io.load_checkpoint(ckpt, template, {"run": "test"})
    assert start[0] == 4 and start[2].rollouts.shape == (2, 4)
    _, resumed, _ = run_batch(LEARNER, batch, 2, progress=None, start=start)
    _, uninterrupted, _ = run_batch(LEARNER, batch, 2, progress=None)
    for f in uninterrupted._fields:
        np.testing.assert_array_equal(getattr(resumed, f), getattr(uninterrupted, f), err_msg=f)
    with pytest.raises(ValueError, match="another run"):
        io.load_checkpoint(ckpt, template, {"run": "other"})
    wrong = jax.eval_shape(jax.vmap(LEARNER.init), *jax.tree.map(lambda x: x[:1],
                                                                  (batch.keys, batch.params)))
    with pytest.raises(ValueError, match="incompatible"):
        io.load_checkpoint(ckpt, wrong, {"run": "test"})
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt"):
        io.load_checkpoint(ckpt, template, {"run": "test"})
    with pytest.raises(ValueError, match="no checkpoint"):
        io.load_checkpoint(tmp_path / "missing.npz", template, {"run": "test"})


def test_cli_resume_without_checkpoint_is_an_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxps.cli", "run", "planar-arm", "--quick",
                           "--resume", "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2
    assert "no checkpoint to resume from" in proc.stderr and "Traceback" not in proc.stderr


def test_history_file(tmp_path, key):
    batch = make_batch(LEARNER, 0, 2, jax.tree.map(jnp.atleast_1d, PARAMS))
    _, hist, _ = run_batch(LEARNER, batch, progress=None)
    io.save_history(tmp_path / "h.npz", hist, batch.params)
    back = io.load_history(tmp_path / "h.npz")
    np.testing.assert_array_equal(back["rollouts"], hist.rollouts)
    np.testing.assert_array_equal(back["param_alpha"], batch.params.alpha)
