"""The command line, and the main job's promise on its quick setting."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from jaxps import EFFICIENT, LearnerConfig, get_experiment, make_batch, make_params
from jaxps.app import cli, workflow
from jaxps.app.workflow import _parts


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "jaxps", *args], capture_output=True,
                          text=True, timeout=600)


def test_list_names_experiments(capsys):
    assert cli.main(["list"]) == 0
    assert "planar-arm" in capsys.readouterr().out


def test_efficient_adds_the_common_options_and_the_presets_own():
    """--efficient = EFFICIENT's learner and search options on every preset, plus what a
    preset adds (planar arm: Nλ = 4; reaching: the tiled skill, the nearest start and
    polish); the seed's setting is untouched."""
    learner_opts, search_opts = EFFICIENT
    for name in ("planar-arm", "reaching"):
        exp = get_experiment(name)
        plain, efficient = exp.setting(True), exp.setting(True, efficient=True)
        assert efficient.config == plain.config._replace(**learner_opts,
                                                         **plain.efficient_config)
        assert efficient.search == {**plain.search, **search_opts, **plain.efficient_search}
        assert not plain.config.alpha_once_learned and "solved_first" not in plain.search
    reaching = get_experiment("reaching").setting(False, efficient=True)
    assert reaching.skill["name"] == "tiled" and reaching.search["polish_generations"] == 1
    assert reaching.config.start_from_nearest
    # σ₀ 0.07 for the learner's searches; the reference from home keeps the task's
    assert reaching.search["sigma0"] == 0.07
    assert "sigma0" not in get_experiment("reaching").setting(False).search
    planar = get_experiment("planar-arm").setting(False, True)
    assert "polish_generations" not in planar.search and planar.search["pop_size"] == 4
    assert "pop_size" not in reaching.search and "pop_size" not in plain.search


def test_the_reference_searches_with_its_own_sigma0(monkeypatch):
    """An --efficient preset may set its learners' σ₀ (reaching: 0.07); ``jaxps run``'s
    reference, the seed's search from home, keeps its own (here the planar arm's)."""
    planar = get_experiment("planar-arm")
    quick = dataclasses.replace(planar.quick, efficient_search={
        **planar.quick.efficient_search, "sigma0": 0.05})
    exp = dataclasses.replace(planar, quick=quick)  # 2 alphas: 3 seeds x 2 = 6 learners
    learner = exp.setting(True, efficient=True).build()
    batch = make_batch(learner, 0, 3, workflow._params(learner, exp))
    np.testing.assert_allclose(batch.params.search.sigma0, np.full(6, 0.05))
    seen = {}
    monkeypatch.setattr(workflow, "run_scratch",
                        lambda ref, b, n_conditions, seed: seen.update(params=b.params))
    workflow._reference(exp, True, None, batch, 0, {})
    own = float(make_params(exp.setting(True).build()).search.sigma0)
    assert own != pytest.approx(0.05)
    np.testing.assert_allclose(seen["params"].search.sigma0, np.full(6, own))
    np.testing.assert_array_equal(seen["params"].alpha, batch.params.alpha)  # the learners'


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
    assert np.median(r[-n3:]) <= 0.25 * np.median(r[:n3])
    assert np.median(r[-n3:]) <= 0.25 * np.median(scratch)
    assert summary["final_eval_success_rate"] >= 0.8
    for condition in summary["conditions"].values():  # scratch/PS and its interval
        low, high = condition["scratch_over_ps_ci90"]
        assert 1.0 < low <= high  # (the point lies inside here; percentile intervals may not)
        assert condition["scratch_over_ps"] == pytest.approx(  # 4 significant digits
            summary["scratch_total_rollouts"] / condition["total_rollouts"], rel=1e-3)
    assert "scratch/PS, α = 0.001 (90 % CI)" in proc.stdout
    for name in ("history.npz", "skill.npz", "rollouts.png"):
        assert (out / name).stat().st_size > 0


def test_a_run_identity_leaves_out_unset_options():
    """A checkpoint keeps the learner's parts (``workflow._parts``); an option whose
    default is None is not among them while unset, so adding one keeps older checkpoints
    resumable."""
    setting = get_experiment("planar-arm").setting(True)
    config = _parts(setting)["config"]
    assert set(config) == set(LearnerConfig._fields) - {"manifold_pop_size", "search_shape",
                                                   "hindsight", "subspace_generations",
                                                   "fallback_window",
                                                   "fallback_after_subspace",
                                                   "fallback_own_cap", "retry_from_home",
                                                   "retry_pop_size"}
    assert config["n_train_tasks"] == setting.config.n_train_tasks
    set_once = dataclasses.replace(setting, config=setting.config._replace(manifold_pop_size=4))
    assert _parts(set_once)["config"]["manifold_pop_size"] == 4
    off = dataclasses.replace(setting, config=setting.config._replace(hindsight=False))
    assert _parts(off) == _parts(setting)  # a switch left off is unset too
    numpy_ints = dataclasses.replace(setting, config=setting.config._replace(
        n_train_tasks=np.int64(setting.config.n_train_tasks)))
    assert _parts(numpy_ints) == _parts(setting)  # a NumPy int is its number
    reaching_parts = _parts(get_experiment("reaching").setting(True, efficient=True))
    assert reaching_parts["fallback_objective"] == "reward"  # session 12's searched R_α
    assert "fallback_objective" not in _parts(setting)
    reaching = reaching_parts["config"]
    assert reaching["subspace_generations"] == 60 and "hindsight" not in reaching
    assert reaching["fallback_window"] == 80 and "fallback_own_cap" not in reaching
    assert reaching["retry_from_home"] is True and reaching["retry_pop_size"] == 26
    efficient = get_experiment("planar-arm").setting(True, efficient=True)
    assert _parts(efficient)["config"]["hindsight"] is True  # older --efficient runs differ
