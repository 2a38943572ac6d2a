"""Saved skills and checkpoints: bit-for-bit round trips, resuming, clear errors."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, TASK

from jaxps import io, make_learner, make_params, nearest_skill, sample_tasks, stages, tiled_skill
from jaxps.runner import make_batch, run_batch
from jaxps.tasks.planar_arm import make_planar_arm

NEAREST = make_learner(TASK, nearest_skill(TASK, capacity=6), SEARCH, config=CONFIG)
# a tiled skill with an efficient plan (stages with state): all go through the file and
# on learning
TILED_HYBRID = make_learner(TASK, tiled_skill(TASK, cells=(2, 1), n_hidden=8), SEARCH,
                            config=CONFIG,
                            plan=(stages.nearest_start(), stages.manifold_search(2),
                                  stages.uncertainty_sigma0(), stages.policy_search()))
# memory-based cells of local regression: a stacked skill state with no params
TILED_LOCAL = make_learner(TASK, tiled_skill(TASK, cells=(2, 1), base="local", capacity=8),
                           SEARCH, config=CONFIG)


@pytest.mark.parametrize("learner", [LEARNER, NEAREST, TILED_HYBRID, TILED_LOCAL],
                         ids=["elm", "nearest", "tiled-hybrid", "tiled-local"])
def test_skill_round_trip_and_resume_learning(tmp_path, key, learner):
    params = make_params(learner, alpha=1e-3, sigma0=0.1)
    taus, eval_taus = sample_tasks(learner, jax.random.key(5))
    run = jax.jit(learner.run_tasks)
    state0 = learner.init(key, params)
    full_state, full = run(state0, taus, eval_taus, params)
    half_state, first = run(state0, taus[:3], eval_taus, params)
    io.save_skill(tmp_path / "s.npz", learner, half_state, extra={"experiment": "tiny"})
    # the task is rebuilt from the file (a registered family), the skill and search too
    learner2, loaded, meta = io.load_skill(tmp_path / "s.npz")
    assert meta["extra"]["experiment"] == "tiny" and learner2.config == learner.config
    assert learner2.stage_names == learner.stage_names
    assert [stages.stage_spec(s) for s in learner2.plan] == meta["plan"]
    assert learner2.skill.name == learner.skill.name and learner2.search.config == SEARCH.config
    for tau in taus:
        np.testing.assert_array_equal(learner.predict(half_state, tau),
                                      learner2.predict(loaded, tau))
    resumed_state, second = jax.jit(learner2.run_tasks)(loaded, taus[3:], eval_taus, params)
    for f in ("rollouts", "r_opt", "r_ps", "consolidated", "eval_error"):
        np.testing.assert_array_equal(np.concatenate([getattr(first, f), getattr(second, f)]),
                                      getattr(full, f), err_msg=f)
    for a, b in zip(jax.tree.leaves(resumed_state._replace(key=None)),
                    jax.tree.leaves(full_state._replace(key=None)), strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_skill_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="cannot read skill"):
        io.load_skill(bad, task=TASK)
    np.savez(tmp_path / "other.npz", meta=np.asarray('{"format": "something-else"}'))
    with pytest.raises(ValueError, match="not a jaxps-skill"):
        io.load_skill(tmp_path / "other.npz", task=TASK)
    state = LEARNER.init(jax.random.key(0), PARAMS)
    io.save_skill(tmp_path / "s.npz", LEARNER, state)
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
        io.save_checkpoint({ckpt!r}, LEARNER, done, state, history, {{"run": "test"}})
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
    start = io.load_checkpoint(ckpt, LEARNER, batch, {"run": "test"})
    assert start[0] == 4 and start[2].rollouts.shape == (2, 4)
    retrying = make_learner(TASK, LEARNER.skill, LEARNER.search, config=CONFIG,
                            plan=(stages.nearest_start(), stages.policy_search()))
    with pytest.raises(ValueError, match="another learner: plan"):  # another plan
        io.load_checkpoint(ckpt, retrying, make_batch(retrying, 0, 2, PARAMS), {"run": "test"})
    _, resumed, _ = run_batch(LEARNER, batch, 2, progress=None, start=start)
    _, uninterrupted, _ = run_batch(LEARNER, batch, 2, progress=None)
    for f in uninterrupted._fields:
        np.testing.assert_array_equal(getattr(resumed, f), getattr(uninterrupted, f), err_msg=f)
    with pytest.raises(ValueError, match="another run"):
        io.load_checkpoint(ckpt, LEARNER, batch, {"run": "other"})
    one_learner = jax.tree.map(lambda x: x[:1], batch)
    with pytest.raises(ValueError, match="incompatible"):
        io.load_checkpoint(ckpt, LEARNER, one_learner, {"run": "test"})
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        io.load_checkpoint(ckpt, LEARNER, batch, {"run": "test"})
    with pytest.raises(ValueError, match="no checkpoint"):
        io.load_checkpoint(tmp_path / "missing.npz", LEARNER, batch, {"run": "test"})


def test_cli_resume_without_checkpoint_is_an_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxps", "run", "planar-arm", "--quick",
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


def test_the_shipped_reaching_skill_is_this_learners():
    """docs/reaching_skill.npz (notebook 04, README) loads into the preset's learner and PS
    predicts finite θ (a change of the learner's state makes this fail until it is rebuilt)."""
    from pathlib import Path

    from jaxps.app.presets import EXPERIMENTS

    path = Path(__file__).resolve().parents[1] / "docs" / "reaching_skill.npz"
    learner, state, meta = io.load_skill(path)
    assert meta["extra"]["experiment"] == "reaching"
    assert learner.stage_names[1:] == tuple(spec["name"] for spec in EXPERIMENTS["reaching"].plan)
    theta = learner.skill.predict(state.ps, jnp.zeros((learner.task.task_dim,)))
    assert theta.shape == (learner.task.num_params,) and bool(jnp.all(jnp.isfinite(theta)))
