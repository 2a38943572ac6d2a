"""The command line, and the main job's promise on its quick setting."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from jaxps import make_batch, make_params
from jaxps.app import cli, workflow
from jaxps.app.presets import EFFICIENT, EXPERIMENTS, get_experiment
from jaxps.app.reference import reference_parts
from jaxps.app.workflow import _parts


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "jaxps", *args], capture_output=True,
                          text=True, timeout=600)


def test_list_names_experiments(capsys):
    assert cli.main(["list"]) == 0
    assert "planar-arm" in capsys.readouterr().out


def test_presets_are_data_and_quick_is_derived_from_full():
    """Every preset builds; its quick setting changes only sizes; the efficient presets
    begin with ``EFFICIENT``'s stages and name their variant; the reference searches from
    home with the task's σ₀ (the learners' search may set its own)."""
    for name, exp in EXPERIMENTS.items():
        quick = exp.small()
        assert dataclasses.replace(quick, config=exp.config, seeds=exp.seeds) == exp
        assert quick.config.n_train_tasks < exp.config.n_train_tasks and quick.seeds < exp.seeds
        assert [st.name for st in exp.reference_learner().plan] == ["search"]
        assert "sigma0" not in (exp.reference or exp.search)
        if name.endswith("thesis") or name == "planar-arm":
            assert exp.plan == ({"name": "search"},)
        else:  # EFFICIENT's stages in order (a local fit's σ₀ has no uncertainty stage;
            # the GPU preset drops the manifold search's sequential generations too)
            drop = {"sigma0"} if exp.skill.get("base") == "local" else set()
            drop |= {"manifold"} if exp.config.tasks_at_once > 1 else set()
            want = tuple(s for s in EFFICIENT if s["name"] not in drop)
            assert tuple(s for s in exp.plan if s in EFFICIENT) == want
    assert get_experiment("planar-arm", efficient=True).name == "planar-arm-efficient"
    assert get_experiment("reaching-thesis", efficient=True).name == "reaching"
    reaching = get_experiment("reaching")
    assert reaching.skill == {"name": "tiled", "cells": [2, 2], "base": "local"}
    assert reaching.search["name"] == "snes" and reaching.search["sigma0"] == 0.07
    assert (reaching.config.n_candidates, reaching.config.score) == (4, "variance_reduction")
    assert reaching.small().config.n_candidates == 4  # --quick chooses its targets too
    assert [s["name"] for s in reaching.plan][-4:] == ["subspace", "search", "fallback", "retry"]
    assert reaching.build().plan[-1].name == "retry"
    elm = get_experiment("reaching-elm")  # the ELM cells, uniform targets, CMA-ES
    assert elm.skill["name"] == "tiled" and elm.search["name"] == "cma_es"
    assert elm.config.n_candidates == 1 and elm.plan[:2] == reaching.plan[:2]


def test_the_reference_searches_with_its_own_sigma0():
    """A preset may set its learners' σ₀ (reaching: 0.07); ``jaxps run``'s reference, the
    thesis's search from home, keeps its own (the task's)."""
    planar = get_experiment("planar-arm-efficient").small()
    exp = dataclasses.replace(planar, search={**planar.search, "sigma0": 0.05})
    learner = exp.build()  # 2 alphas: 3 seeds x 2 = 6 learners
    batch = make_batch(learner, 0, 3, exp.learner_params(learner))
    np.testing.assert_allclose(batch.params.search.sigma0, np.full(6, 0.05))
    reference, ref_batch = reference_parts(exp, batch)
    own = float(make_params(exp.reference_learner()).search.sigma0)
    assert own == pytest.approx(learner.task.sigma0) != pytest.approx(0.05)
    assert [st.name for st in reference.plan] == ["search"] and reference.search.pop_size == 10
    np.testing.assert_allclose(ref_batch.params.search.sigma0, np.full(6, own))
    np.testing.assert_array_equal(ref_batch.params.alpha, batch.params.alpha)  # the learners'
    np.testing.assert_array_equal(ref_batch.taus, batch.taus)


@pytest.mark.parametrize("args,needle", [
    (["run", "no-such-experiment"], "unknown experiment 'no-such-experiment'"),
    (["run", "planar-arm", "--seeds", "0"], "--seeds"),
    (["run", "planar-arm", "--bogus"], "unrecognized arguments: --bogus"),
    (["fly"], "invalid choice: 'fly'"),
])
def test_bad_command_lines_give_one_line_errors(args, needle):
    proc = run_cli(*args)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 3  # usage line + message at most


def test_quick_main_job_bootstraps(tmp_path):
    out = tmp_path / "pa"
    proc = run_cli("run", "planar-arm", "--quick", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "tasks   60/60" in proc.stdout  # progress lines
    summary = json.loads((out / "summary.json").read_text())
    for field in ("experiment", "device", "wall_s", "n_learners", "n_train_tasks",
                  "n_eval_tasks", "reward_threshold", "rollouts_per_task", "eval_success_rate",
                  "final_eval_success_rate", "total_rollouts", "scratch_rollouts_per_task"):
        assert field in summary, field
    r = np.asarray(summary["rollouts_per_task"])
    scratch = np.asarray(summary["scratch_rollouts_per_task"])
    n3 = len(r) // 3
    assert len(r) == summary["n_train_tasks"] == 60
    # bootstrapping, whatever the CPU's float paths: the first task (a search from home)
    # costs many times the last third's mean, and so does the reference's mean task
    assert np.mean(r[-n3:]) <= 0.25 * r[0]
    assert np.mean(r[-n3:]) <= 0.25 * np.mean(scratch)
    assert np.sum(r) < np.sum(scratch)
    assert summary["final_eval_success_rate"] >= 0.8
    for condition in summary["conditions"].values():  # scratch/PS and its interval
        low, high = condition["scratch_over_ps_ci90"]
        assert 1.0 < low <= high  # (the point lies inside here; percentile intervals may not)
        assert condition["scratch_over_ps"] == pytest.approx(  # 4 significant digits
            summary["scratch_total_rollouts"] / condition["total_rollouts"], rel=1e-3)
    assert "from home / with PS, α = 0.001 (90 % CI)" in proc.stdout
    # the verdict line, last: the saving of the last condition and what PS alone solves
    last = list(summary["conditions"].values())[-1]
    verdict = proc.stdout.strip().splitlines()[-1]
    assert verdict.startswith("verdict (α = 0.001): bootstrapping used ")
    assert f"(from home / with PS = {last['scratch_over_ps']:.1f}, 90 % CI " in verdict
    assert f"PS alone solves {100 * last['final_eval_success_rate']:.0f} % of held-out" in verdict
    for name in ("history.npz", "skill.npz", "rollouts.png"):
        assert (out / name).stat().st_size > 0


def test_a_run_identity_names_every_part():
    """A checkpoint keeps the learner's parts (``workflow._parts``): a preset changed since
    it was written is foreign."""
    exp = get_experiment("reaching").small()
    parts = _parts(exp)
    assert set(parts) == {"task", "skill", "search", "plan", "config", "reference", "alphas",
                          "params"}
    assert parts["plan"] == [dict(s) for s in exp.plan]
    assert parts["config"]["n_train_tasks"] == exp.config.n_train_tasks
    assert _parts(dataclasses.replace(exp, plan=exp.plan[:-1])) != parts
    assert _parts(exp.with_task(n_steps=20)) != parts
    assert _parts(dataclasses.replace(exp, alphas=(0.0, 0.5))) != parts
    assert _parts(dataclasses.replace(exp, params={**exp.params, "ridge": 1e-2})) != parts
    options = [dict(s) for s in exp.plan]
    options[-2] = {**options[-2], "subspace_generations": 30}  # one stage option
    assert _parts(dataclasses.replace(exp, plan=tuple(options))) != parts


def test_the_run_header_counts_in_words():
    """"1 seed", "3 seeds", "× 1 α": singular and plural right, the multiplication sign."""
    def header(n_seeds, n_alphas):
        rid = dict(experiment="planar-arm", quick=True, n_seeds=n_seeds,
                   n_learners=n_seeds * n_alphas)
        return workflow.run_header(rid, n_alphas, 60, ("search",), "cpu")

    assert header(3, 1) == ("jaxps run planar-arm --quick: 3 learners (3 seeds × 1 α), "
                            "60 tasks, plan search, device cpu")
    assert "1 learner (1 seed × 1 α)" in header(1, 1)
    assert "8 learners (4 seeds × 2 α)" in header(4, 2)


def test_the_lock_file_goes_with_a_clean_exit_and_only_if_it_is_ours(tmp_path):
    """``OUT/.jaxps.lock``: held while the folder is open, removed on leaving (while still
    locked); a stale one (a killed run's) is taken; one that replaced ours meanwhile is
    another's and stays; a refused folder keeps no lock."""
    import fcntl

    lock = tmp_path / ".jaxps.lock"
    with workflow.OutputFolder(tmp_path, resume=False):
        assert lock.is_file()
        with open(lock, "a+b") as other, pytest.raises(BlockingIOError):
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ValueError, match="another jaxps run is writing"):
            workflow.OutputFolder(tmp_path, resume=False).__enter__()
    assert not lock.exists()
    lock.write_bytes(b"")  # a killed run's file: no lock on it
    with workflow.OutputFolder(tmp_path, resume=False):
        pass
    assert not lock.exists()
    with workflow.OutputFolder(tmp_path, resume=False):
        lock.unlink()
        lock.write_bytes(b"another run's")
    assert lock.read_bytes() == b"another run's"
    lock.unlink()
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(ValueError, match="holds a finished run"):
        workflow.OutputFolder(tmp_path, resume=False).__enter__()
    assert not lock.exists()


def test_a_lock_taken_on_a_file_removed_meanwhile_is_taken_again(tmp_path, monkeypatch):
    """A run that opened the lock file just before a finishing run removed it locks a
    file no longer at its name: it gives that up and locks the file now there."""
    folder = workflow.OutputFolder(tmp_path, resume=False)
    calls = []

    def same_file(handle, path):
        calls.append(path)
        return len(calls) > 1 and workflow_same_file(handle, path)

    workflow_same_file = workflow._same_file
    monkeypatch.setattr(workflow, "_same_file", same_file)
    with folder:
        assert len(calls) == 2
    assert not (tmp_path / ".jaxps.lock").exists()
