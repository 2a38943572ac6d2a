"""Every script of benchmarks/ runs in a setting of seconds on a CPU and writes what it
promises. A script is found by its file name (all but the private ``_*.py``), run
in-process through its ``main(argv)`` with ``--quick --out X.json`` and the flags of
``SETTINGS``, and its JSON checked by ``CHECKS``; a script with neither runs with
``--quick`` alone and its JSON is checked for the fields every benchmark writes.
``COVERED`` names the scripts that another test file runs end to end; ``UNOPTIMIZED``
those that run faster with XLA's optimizations off."""

import json
import subprocess
from pathlib import Path

import jax
import numpy as np
import pytest
from _benchmarks import BENCHMARKS, load_benchmark
from _tiny_cli import TINY  # (registers the task "slow-arm"; TINY, the experiment "tiny")

from jaxps.app.presets import EXPERIMENTS, register

# the tiny experiment is registered only while a script that runs it does (the tests of
# the presets iterate over the registered experiments)
NEEDS_TINY = {"transfer_baseline"}

SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py") if not p.stem.startswith("_"))

# script -> its flags (with --quick) for a run of seconds; the planar arm's runs share
# sizes (2 learners or seeds, 4 tasks), so that XLA's cache holds some of their programs
SETTINGS = {
    "ablation": ["--task", "planar-arm", "--seeds", "2", "--tasks", "4", "--variants",
                 "thesis"],
    "call_sites": ["--presets", "planar-arm"],
    "contextual_synthetic": ["--seeds", "2", "--factor", "1", "--problems", "sphere"],
    "default_skill": ["--seeds", "2", "--tasks", "4", "--eval-tasks", "4", "--families",
                      "linear", "--skills", "elm"],
    "dmp_accuracy": ["--problems", "1", "--batch", "64"],
    "generalization": ["--experiment", "planar-arm", "--seeds", "2", "--tasks", "4",
                       "--eval-tasks", "4", "--conditions", "preset", "--scratch"],
    "hyperparameters": ["--experiment", "planar-arm", "--seeds", "2", "--tasks", "4"],
    "optimizers": ["--task", "planar-arm", "--seeds", "2", "--tasks", "4", "--searches",
                   "cma_es"],
    "planar_arm_regularization": ["--seeds", "1", "--generations", "10"],
    "rollout_counts": ["--task", "planar-arm", "--seeds", "1", "--tasks", "4"],
    "scaling": ["--tasks", "2", "--sizes", "2", "--learners", "2", "--device-counts", "1"],
    "transfer_baseline": ["--experiment", "tiny", "--seeds", "2"],
    "sine_tube": ["--seeds", "1"],
    "sine_tube_settings": ["--seeds", "1", "--tau-highs", "1", "--scales", "30"],
    "throughput": ["--batches", "8", "--repeats", "1"],
    "two_stage": ["--targets", "4", "--generations", "5", "--max-generations", "20"],
    "wall_clock": ["--presets", "planar-arm", "--seeds", "2", "--tasks", "4"],
}
# script -> the test file that runs it end to end (its main, a tiny setting, its JSON)
COVERED = {"contextual": "test_contextual_benchmark.py"}
# scripts whose tiny run is mostly XLA's compile: run with its optimizations off
UNOPTIMIZED = {"planar_arm_regularization", "two_stage"}
PROVENANCE = {"device", "date", "jax_version", "quick", "command"}


def check_ablation(r, out):
    assert set(r["results"]) == {"scratch", "thesis"} and r["n_train_tasks"] == 4
    thesis = r["results"]["thesis"]
    assert len(thesis["total_per_seed"]) == 2 and thesis["total"] >= 4  # a PS check a task
    assert sum(thesis["rollouts_by_stage"].values()) == pytest.approx(thesis["total"])
    assert thesis["scratch_over_total"] > 0 and r["variants"]["thesis"]["plan"] == ["search"]


def check_call_sites(r, out):
    (row,) = r["rows"]  # the plan's loop (one call site however many stages), the evaluation
    assert row["preset"] == "planar-arm" and row["plan"] == ["search"]
    assert row["call_sites"] == 2
    assert row["compile_s"] > 0 and row["hlo_lines"] > 100
    by_source = row["ops_by_source"]  # the plan's loop is among the program's sources
    assert by_source["jaxps/stages/loop.py"] > 0 and min(by_source.values()) > 0


def check_default_skill(r, out):
    (row,) = r["rows"]
    assert (row["family"], row["skill"]) == ("linear", "elm") and len(row["held_out_per_seed"]) == 2
    assert 0 <= row["held_out"] <= 1 and 0 <= row["last_third_no_search"] <= 1
    assert row["final_form_per_seed"] == [-1, -1]  # the ELM has one form


def check_transfer_baseline(r, out):
    assert r["experiment"] == "tiny" and r["n_seeds"] == 2 and r["n_train_tasks"] == 6
    per_seed = r["per_seed"]
    assert all(len(v) == 2 for v in per_seed.values())
    assert min(per_seed["nearest"]) >= 6  # a PS check a task, at least
    ratio, _ = r["reference_over_nearest"]
    assert ratio == float(np.median(per_seed["reference"]) / np.median(per_seed["nearest"]))


def check_contextual_synthetic(r, out):
    sphere = r["results"]["sphere"]
    assert r["n_seeds"] == 2 and sphere["n_generations"] == 200  # 1 × 10,000 episodes / 50
    for measure in ("policy", "samples"):
        assert len(sphere[measure]["median_curve"]) == 200
        assert len(sphere[measure]["episodes_to_reach"]) == 2
    policy = sphere["policy"]["median_curve"]
    assert policy[-1] > policy[0]  # the contextual sphere is climbed


def check_dmp_accuracy(r, out):
    assert [(x["canonical"], x["n_steps"]) for x in r["results"]] == [
        ("linear", 60), ("linear", 120), ("exponential", 60), ("exponential", 120)]
    for x in r["results"]:
        assert 0 <= x["exact"] < x["euler"] and x["exact_s"] > 0 and x["euler_s"] > 0


def check_generalization(r, out):
    preset = r["results"]["preset"]
    assert r["n_train_tasks"] == 4 and r["n_eval_tasks"] == 4
    assert set(preset["held_out_after"]) == {"4"}
    assert 0 <= preset["held_out_after"]["4"]["median"] <= 1
    assert preset["scratch_over_total"] > 0 and len(preset["total_per_seed"]) == 2
    assert [len(c) for c in preset["curves"]["held_out"]] == [4, 4]
    assert out.with_suffix(".png").is_file()


def check_hyperparameters(r, out):
    assert set(r["results"]) == {"preset", "rule_alpha", "rule"} and r["n_train_tasks"] == 4
    assert r["results"]["preset"]["preset_over_total"] == pytest.approx(1.0)
    for c in r["results"].values():
        assert len(c["total_per_seed"]) == 2 and c["sigma0"] > 0 and c["alpha"] > 0
        assert 0 <= c["held_out_lowest"] <= c["held_out"] <= 1


def check_optimizers(r, out):
    cma = r["results"]["cma_es"]
    assert len(cma["bootstrap"]["per_task_median"]) == 4 and cma["pop_size"] == r["pop_size"]
    assert cma["bootstrap"]["total_rollouts"] >= 4 and cma["scratch"]["total_rollouts"] >= 4
    assert out.with_suffix(".png").is_file()


def check_planar_arm_regularization(r, out):
    alphas = [f"{a:g}" for a in r["alphas"]]
    assert list(r["table"]) == alphas and r["n_seeds"] == 1
    assert r["config"]["generations"] == 10 and r["n_train"] == [3, 4, 5, 6, 7, 8]
    for a in alphas:
        assert len(r["generalization_error"][a]) == 6
        assert set(r["table"][a]) == {"solution_variance", "optimization_error",
                                      "generalization_error", "w_out_norm"}
    for figure in ("_fig36.png", "_fig37.png"):
        assert out.with_name(out.stem + figure).is_file()


def check_rollout_counts(r, out):
    assert set(r["rollouts"]) == {"scratch", "nearest", "ps_alpha0", "ps_alpha0.001"}
    assert all(len(curve) == 4 for curve in r["rollouts"].values())
    assert r["ratio_scratch_over_ps"] == pytest.approx(
        r["total"]["scratch"] / r["total"]["ps_alpha0.001"])
    assert out.with_suffix(".png").is_file()


def check_scaling(r, out):
    assert set(r["learners_per_s"]) == {"2"} and r["learners_per_s"]["2"] > 0
    one = r["devices"]["1"]
    assert one["speedup"] == 1.0 and one["rollouts_identical_to_1_device"]


def check_sine_tube(r, out):
    gammas, omegas = [f"{g:g}" for g in r["gammas"]], [f"{w:g}" for w in r["omegas"]]
    assert r["n_seeds"] == 1
    for what in ("w_out_norm", "mae"):
        assert set(r[what]) == {"random", "closest"}
        for cond in r[what].values():
            assert list(cond) == omegas and all(list(v) == gammas for v in cond.values())
    assert out.with_suffix(".png").is_file()


def check_sine_tube_settings(r, out):
    (result,) = r["results"]
    assert (result["tau_high"], result["scale"]) == (1.0, 30.0)
    for statement in ("mae_below_1e-3", "random_overfits", "closest_does_not", "w_out_lower",
                      "underfit_alike"):
        assert isinstance(result[statement], bool)


def check_throughput(r, out):
    assert r["batches"] == [8] and r["backends"] == ["c"]
    assert set(r["rollouts_per_s"]) == {"mujoco.rollout", "jaxps c", "generation c"}
    assert all(v["8"] > 0 for v in r["rollouts_per_s"].values())


def check_two_stage(r, out):
    assert set(r["results"]) == {"full", "two_stage_5"}
    assert r["n_targets"] == 4 and r["max_generations"] == 20
    for v in r["results"].values():
        assert sum(o["n"] for o in v["per_opening"].values()) == 4
        assert 0 <= v["capped"] <= 4 and v["mean"] >= 1


def check_wall_clock(r, out):
    arm = r["results"]["planar-arm"]
    chunks = arm["chunks"]
    assert [c["tasks"] for c in chunks] == [2, 4] and arm["learners"] == 4
    assert 0 < chunks[0]["seconds"] < chunks[1]["seconds"] <= arm["wall_s"]
    parts = arm["build_s"] + arm["compile_s"] + arm["run_s"]
    assert parts == pytest.approx(arm["wall_s"]) and arm["learners_per_s"] > 0
    assert chunks[0]["rollouts_median"] < chunks[1]["rollouts_median"]
    assert all(0 <= c["heldout_median"] <= 1 and c["calls"] is None for c in chunks)
    assert out.with_suffix(".png").stat().st_size > 0


CHECKS = {name[len("check_"):]: f for name, f in dict(globals()).items()
          if name.startswith("check_")}


def test_settings_name_scripts_and_covering_tests_run_theirs():
    assert set(CHECKS) <= set(SETTINGS) and not set(SETTINGS) & set(COVERED)
    for script, test_file in COVERED.items():
        text = (Path(__file__).parent / test_file).read_text()
        assert f'load_benchmark("{script}")' in text and ".main([" in text and "--out" in text


@pytest.fixture
def unoptimized(monkeypatch):
    """XLA's optimizations off, here and in child processes (a large program's compile
    takes about half the time). What compiled so is dropped afterwards (the persistent
    cache keys it apart), so that no other test runs it."""
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
    jax.clear_caches()


@pytest.fixture
def tiny_experiment():
    register(TINY, replace=True)
    yield TINY
    EXPERIMENTS.pop(TINY.name, None)


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s not in COVERED])
def test_script_runs_and_writes_its_json(script, tmp_path, request):
    if script in UNOPTIMIZED:
        request.getfixturevalue("unoptimized")
    if script in NEEDS_TINY:
        request.getfixturevalue("tiny_experiment")
    module = load_benchmark(script)
    out = tmp_path / f"{script}.json"
    module.main(["--quick", "--out", str(out), *SETTINGS.get(script, [])])
    payload = json.loads(out.read_text())
    assert PROVENANCE <= set(payload) and payload["quick"] is True
    CHECKS.get(script, lambda r, out: None)(payload, out)


@pytest.mark.parametrize("script", sorted(BENCHMARKS.glob("*.sh")), ids=lambda p: p.name)
def test_shell_script_parses(script):
    proc = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_ops_by_source_names_each_op_s_innermost_jaxps_file():
    """``call_sites.ops_by_source`` on a lowered program's text: an op is counted under the
    innermost jaxps file of its location (through aliases, names and call sites), else
    under the installed package of its innermost file, else as ``(no source)``."""
    module = load_benchmark("call_sites")
    pkg = module._PACKAGE
    text = "\n".join([
        "module @jit_f {",
        '  %0 = stablehlo.add %a, %b : tensor<f32> loc(#loc4)',
        '  %1 = stablehlo.multiply %a, %b : tensor<f32> loc(#loc1)',
        '  %2:2 = "stablehlo.sort"(%a, %b) ({ }) : (tensor<2xf32>) -> tensor<2xf32> loc(#loc5)',
        '  %3 = stablehlo.constant dense<0> : tensor<i32> loc(#loc)',
        "}",
        "#loc = loc(unknown)",
        '#loc1 = loc("/env/lib/python3.11/site-packages/evosax/a.py":3:1)',
        f'#loc2 = loc("{pkg}jaxps/stages/loop.py":10:2)',
        "#loc3 = loc(callsite(#loc1 at #loc2))",
        '#loc4 = loc("jit(f)/add"(#loc3))',
        f'#loc5 = loc(callsite(#loc6 at callsite("{pkg}jaxps/dmp.py":5:1 at #loc2)))',
        f'#loc6 = loc("{pkg}jaxps/search/base.py":7:3)',
    ])
    assert module.ops_by_source(text) == {
        "jaxps/stages/loop.py": 1, "evosax": 1, "jaxps/search/base.py": 1, "(no source)": 1}
