"""benchmarks/generalization.py: its conditions and its summary, on made-up histories."""

from types import SimpleNamespace

import numpy as np
import pytest
from _benchmarks import load_benchmark


def load():
    return load_benchmark("generalization")


def test_conditions_change_the_preset_as_named():
    gb = load()
    args = gb.parse(["--experiment", "planar-arm-efficient", "--candidates", "5"])
    exp = gb.base_experiment(args)
    same, k, score = gb.condition(exp, args, "preset")
    assert same == exp and k == 1
    changed, k, score = gb.condition(exp, args, "gcv+margin+active")
    assert (k, score) == (5, "uncertainty") and changed.skill == {"name": "gcv"}
    assert "ridge" not in changed.params
    names = [s["name"] for s in changed.plan]
    assert names[-2:] == ["margin", "hindsight"]  # the margin comes before the label
    assert gb.condition(exp, args, "reduction")[1:] == (5, "variance_reduction")
    reaching = gb.base_experiment(gb.parse(["--experiment", "reaching-elm"]))
    tiled = gb.with_base(reaching, "gcv")
    assert tiled.skill == {"name": "tiled", "cells": [2, 2], "n_hidden": 50, "base": "gcv"}
    assert tiled.plan == reaching.plan
    linear, local = gb.with_base(reaching, "linear"), gb.with_base(reaching, "local")
    assert linear.skill == {"name": "tiled", "cells": [2, 2], "base": "polynomial", "degree": 1}
    assert linear.params == {"ridge": 1e-5} and local.params == {}
    assert local.skill == {"name": "tiled", "cells": [2, 2], "base": "local"}
    for changed in (linear, local):
        assert [s for s in reaching.plan if s["name"] != "sigma0"] == list(changed.plan)
        changed.build()  # the parts exist with these options
    with pytest.raises(SystemExit):
        gb.parse(["--conditions", "preset", "margin+faster"])
    with pytest.raises(SystemExit):  # two skills in place of the ELMs
        gb.parse(["--conditions", "gcv+local"])
    with pytest.raises(SystemExit):  # two ways to choose the tasks
        gb.parse(["--conditions", "active+reduction"])
    with pytest.raises(SystemExit):  # two strategies for one search
        gb.parse(["--conditions", "snes+cr_fm_nes"])


def test_a_strategy_replaces_the_learners_search_not_the_reference():
    gb = load()
    args = gb.parse(["--experiment", "reaching-elm", "--conditions", "local+reduction+snes"])
    exp = gb.base_experiment(args)
    changed, k, score = gb.condition(exp, args, "local+reduction+snes")
    assert changed.search == {**exp.search, "name": "snes"}
    assert (k, score) == (8, "variance_reduction")
    assert changed.reference == exp.reference and changed.reference["name"] == "cma_es"
    assert changed.build().search.name == "snes"
    assert changed.reference_learner().search.name == "cma_es"
    shipped = gb.base_experiment(gb.parse(["--experiment", "reaching"]))
    assert gb.condition(shipped, args, "preset")[1:] == (4, "variance_reduction")  # its own


def test_summary_of_made_up_histories(capsys):
    gb = load()
    hist = SimpleNamespace(
        eval_success_rate=np.array([[0.1, 0.5, 0.9], [0.2, 0.4, 0.7]]),
        rollouts=np.array([[10, 20, 30], [5, 5, 10]]),
        r_ps=np.array([[-1.0, -1.0, 0.0], [-1.0, 0.0, -1.0]]))
    r = gb.summarize(hist, -0.5, 3, wall=1.0, scratch=np.array([[40, 40, 40], [10, 10, 20]]))
    assert r["total"] == pytest.approx(np.median([60, 20]))
    assert r["held_out_after"][3]["median"] == pytest.approx(0.8)
    lo, hi = r["held_out_after"][3]["ci90"]
    assert 0.7 <= lo <= hi <= 0.9
    assert r["last_third_solved_by_ps"] == pytest.approx(0.5)  # the last task: 1 of 2 seeds
    assert r["scratch_over_total"] == pytest.approx(80 / 40)  # medians 120, 40 over 60, 20
    assert r["held_out_per_1000_rollouts"] == pytest.approx(np.median([0.9 / 60, 0.7 / 20]) * 1000)
    assert gb.checkpoints(60) == [25, 50, 60] and gb.checkpoints(30) == [25, 30]
    gb.print_table({"x": r}, [3], scratch=True)
    with_reference = capsys.readouterr().out
    assert "from home / PS" in with_reference and "at 2.0× [" in with_reference
    gb.print_table({"x": r}, [3], scratch=False)
    assert "from home" not in capsys.readouterr().out



def test_the_reference_is_compared_after_each_checkpoint():
    gb = load()
    ones = np.ones((2, 30))
    hist = SimpleNamespace(eval_success_rate=0.5 * ones, r_ps=-ones,
                           rollouts=np.stack([np.full(30, 2), np.r_[np.full(25, 1), [50] * 5]]))
    scratch = np.stack([np.full(30, 10), np.r_[np.full(25, 4), np.full(5, 100)]])
    r = gb.summarize(hist, -0.5, 30, wall=1.0, scratch=scratch)
    after_25, after_30 = r["held_out_after"][25], r["held_out_after"][30]
    assert after_25["total"] == pytest.approx(np.median([50, 25]))
    assert after_25["scratch_total"] == pytest.approx(np.median([250, 100]))
    assert after_25["scratch_over_total"] == pytest.approx(175 / 37.5)
    assert after_30["scratch_over_total"] == pytest.approx(np.median([300, 600])
                                                           / np.median([60, 275]))
    assert r["scratch_over_total"] == after_30["scratch_over_total"]


def test_one_seed_has_no_intervals_and_its_table_prints(capsys):
    gb = load()
    hist = SimpleNamespace(eval_success_rate=np.array([[0.5, 0.75]]), rollouts=np.array([[3, 1]]),
                           r_ps=np.array([[-1.0, 0.0]]))
    r = gb.summarize(hist, -0.5, 2, wall=1.0, scratch=np.array([[30, 10]]))
    assert r["held_out_after"][2]["ci90"] is None and r["scratch_over_total"] == 10.0
    gb.print_table({"one": r}, [2], scratch=True)
    assert "0.75 at 10.0×" in capsys.readouterr().out
