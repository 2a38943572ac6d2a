"""benchmarks/contextual.py: its curve helpers, and one tiny C-CMA-ES run end to end."""

import json

import numpy as np
from _benchmarks import load_benchmark


def load():
    return load_benchmark("contextual")


def test_step_curves_on_a_grid_and_rollouts_to_target():
    cb = load()
    x = np.array([[10, 20, 40], [5, 30, 30]])
    y = np.array([[0.5, 0.8, 0.7], [0.1, 0.2, 0.9]])
    grid = np.array([1.0, 10, 25, 30, 100])
    got = cb.on_grid(x, y, np.array([0.0, 0.05]), grid)
    np.testing.assert_allclose(got, [[0.0, 0.5, 0.8, 0.8, 0.7], [0.05, 0.1, 0.1, 0.9, 0.9]])
    assert cb.first_reach(x, y) == [20, 30]
    assert cb.first_reach(x, y * 0.5) == [None, None]
    r = cb.summarize(x, y, np.zeros(2), np.geomspace(1, 1000, 7), wall=1.0)
    assert r["rollouts_to_target"] == [20, 30] and r["rollouts_to_target_median"] == 25
    assert r["final_success"] == [0.7, 0.9] and r["total_rollouts"] == [40, 30]
    assert r["median"][-1] is None  # past the longest seed
    assert cb.ccmaes_plan(1000, 39, 5) == (1, 6)  # 6 blocks of 5 x 39 >= 1000 episodes


def test_quick_ccmaes_run_writes_monotone_curves(tmp_path):
    cb = load()
    out = tmp_path / "c.json"
    cb.main(["--task", "planar-arm", "--quick", "--tasks", "4", "--eval-tasks", "4",
             "--budget", "400", "--methods", "ccmaes", "--out", str(out)])
    payload = json.loads(out.read_text())
    assert {"device", "task", "n_seeds", "grid_rollouts", "methods", "ccmaes"} <= set(payload)
    assert payload["n_seeds"] == 2 and payload["ccmaes"]["episodes"] >= 400
    r = payload["methods"]["ccmaes"]
    assert len(r["median"]) == len(payload["grid_rollouts"]) == len(r["q25"])
    assert len(r["rollouts_to_target"]) == 2
    for curve in r["curves"]:
        assert np.all(np.diff(curve["x"]) >= 0) and len(curve["x"]) == len(curve["y"])
        assert all(0.0 <= v <= 1.0 for v in curve["y"])
    assert out.with_suffix(".png").exists()
