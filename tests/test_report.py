"""The bootstrap interval of scratch/PS (``jaxps.app.report.ratio_interval``) and where a run
reports it (``summary.json``'s conditions)."""

from types import SimpleNamespace

import numpy as np
import pytest

from jaxps.app.report import _conditions, ratio_interval


def test_a_constant_ratio_has_no_spread():
    den = np.array([900.0, 4_000.0, 7_500.0, 12_000.0, 25_000.0])
    low, high = ratio_interval(5.0 * den, den)
    assert low == pytest.approx(5.0) and high == pytest.approx(5.0)


@pytest.mark.parametrize("level", [0.9, 0.5])
def test_the_interval_covers_the_true_ratio_at_its_level(level):
    """Lognormal per-seed totals whose medians are known: scratch 43,000, PS 8,600
    (ratio 5); the interval from 16 seeds covers 5 in about ``level`` of 1,000 reruns (a
    90 % interval mistaken for an 80 % or a 95 % one would fall outside the bounds)."""
    rng = np.random.default_rng(1)
    covered = []
    for rerun in range(1_000):
        scratch = 43_000.0 * np.exp(0.1 * rng.standard_normal(16))
        ps = 8_600.0 * np.exp(0.4 * rng.standard_normal(16))
        low, high = ratio_interval(scratch, ps, level, n_resamples=1_000, seed=rerun)
        covered.append(low <= 5.0 <= high)
    assert abs(np.mean(covered) - level) <= 0.04


def test_seeds_are_resampled_in_pairs():
    """Where a seed's two totals move together (a hard task sequence costs both), the
    paired interval is narrower than one that breaks the pairs."""
    rng = np.random.default_rng(2)
    hardness = np.exp(0.5 * rng.standard_normal(16))
    scratch, ps = 40_000.0 * hardness, 8_000.0 * hardness * np.exp(0.05 * rng.standard_normal(16))
    low, high = ratio_interval(scratch, ps)
    broken_low, broken_high = ratio_interval(scratch, rng.permutation(ps))
    assert high - low < 0.5 * (broken_high - broken_low)


def test_a_summary_pairs_each_condition_with_scratch_seed_by_seed():
    """Learner b = seed * C + condition (``make_batch``): with PS at a fifth of scratch on
    every seed for α = 0 and a half for α = 1e-3, the intervals are the points."""
    scratch = np.array([30_000.0, 41_000.0, 45_000.0, 60_000.0])  # (S,) seeds
    per_task = np.stack([scratch / 5, scratch / 2], axis=1).reshape(-1) / 10  # (S * C,)
    history = SimpleNamespace(rollouts=np.repeat(per_task[:, None], 10, axis=1),
                              eval_success_rate=np.ones((8, 10)), eval_error=np.zeros((8, 10)))
    out = _conditions(history, np.tile([0.0, 1e-3], 4), scratch)
    for name, ratio in (("0", 5.0), ("0.001", 2.0)):
        assert out[name]["scratch_over_ps"] == pytest.approx(ratio)
        assert out[name]["scratch_over_ps_ci90"] == pytest.approx([ratio, ratio])
    assert _conditions(history, np.zeros(8), scratch)["0"]["scratch_over_ps_ci90"] is None


@pytest.mark.parametrize("num, den, kwargs, needle", [
    (np.ones(4), np.ones(5), {}, "S >= 2"),
    (np.ones((2, 2)), np.ones((2, 2)), {}, "S >= 2"),
    (np.ones(1), np.ones(1), {}, "S >= 2"),
    (np.ones(4), np.array([1.0, 2.0, 0.0, 3.0]), {}, "> 0"),
    (np.array([1.0, np.nan, 2.0]), np.ones(3), {}, "finite"),
    (np.ones(4), np.ones(4), {"level": 1.0}, "level"),
    (np.ones(4), np.ones(4), {"n_resamples": 0}, "n_resamples"),
])
def test_bad_input_is_refused(num, den, kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ratio_interval(num, den, **kwargs)


def test_a_summary_without_reference_is_rounded_and_says_the_ratio_is_unknown():
    """``--no-reference``: the reference's fields and the ratios are None, the table says
    "unknown"; measured values carry 4 significant digits (no float32 noise)."""
    import json

    import jax.numpy as jnp
    from _tiny import LEARNER

    from jaxps import make_params
    from jaxps.app.report import format_summary, summarize
    from jaxps.runner import tile_params

    params = tile_params(make_params(LEARNER, alpha=jnp.array([0.0, 1e-3])), 2)  # 4 learners
    rate = np.float32(10) * np.float32(1 / 24)  # 0.41666668 in float32
    history = SimpleNamespace(rollouts=np.full((4, 6), 3), eval_error=np.full((4, 6), 1 / 3),
                              eval_success_rate=np.full((4, 6), rate, np.float32),
                              rollouts_by_stage=np.stack([np.ones((4, 6)), np.full((4, 6), 2)],
                                                         axis=-1))
    summary = summarize("tiny", LEARNER, params, history, None,
                        {"wall_s": 1.23456, "first_chunk_s": None, "compile_s": 0.5}, 2)
    assert summary["scratch_total_rollouts"] is None and summary["total_rollouts"] == 18
    assert all(c["scratch_over_ps"] is None for c in summary["conditions"].values())
    assert summary["final_eval_success_rate"] == 0.4167 and summary["wall_s"] == 1.235
    assert summary["eval_error"][0] == 0.3333
    text = json.dumps(summary) + format_summary(summary)
    assert "0.41666" not in text and "0.33333" not in text
    assert "unknown (no reference)" in format_summary(summary)
    assert summary["rollouts_by_stage"] == {"ps": 6, "search": 12}
    assert summary["rollout_blocks"] == [{"tasks": [1, 1], "with_ps": 3, "from_home": None},
                                         {"tasks": [1, 6], "with_ps": 18, "from_home": None}]
    assert format_summary(summary).splitlines()[-1] == (
        "verdict (α = 0.001): PS alone solves 42 % of held-out targets; no reference, the "
        "saving is unknown")


def _history(rollouts):
    rollouts = np.asarray(rollouts)
    ones = np.ones(rollouts.shape)
    return SimpleNamespace(rollouts=rollouts, eval_success_rate=ones, eval_error=0 * ones,
                           rollouts_by_stage=np.stack([ones, rollouts - 1], axis=-1))


def test_the_learning_curve_shows_the_first_tasks_cost_in_integer_counts():
    """The planar arm's curve as a user saw it (316, 91, 21, 11, ... then 1s): the first
    task, the first 10, the last 10 and all tasks, each once and each an integer count,
    with PS and from home; medians over an even number of learners (x.5) are rounded,
    never written as a fraction of a rollout."""
    import json

    import jax.numpy as jnp
    from _tiny import LEARNER

    from jaxps import make_params
    from jaxps.app.report import format_summary, summarize
    from jaxps.runner import tile_params

    first = [316, 91, 21, 11, 6, 6, 16, 26, 1, 16]
    one = np.array(first + [1] * 50)
    rollouts = np.stack([one, one + 1, one, one + 2])  # 4 learners: task 1's median 316.5
    scratch = SimpleNamespace(n_rollouts=np.full((2, 60), 500), solved=np.ones((2, 60), bool))
    params = tile_params(make_params(LEARNER, alpha=jnp.array([0.0, 1e-3])), 2)
    summary = summarize("tiny", LEARNER, params, _history(rollouts), scratch,
                        {"wall_s": 2.0, "first_chunk_s": 1.0, "compile_s": 0.5,
                         "scratch_wall_s": 3.0, "total_wall_s": 6.0}, 2)
    assert [b["tasks"] for b in summary["rollout_blocks"]] == [[1, 1], [1, 10], [51, 60],
                                                               [1, 60]]
    assert [b["with_ps"] for b in summary["rollout_blocks"]] == [316, 515, 15, 590]
    assert [b["from_home"] for b in summary["rollout_blocks"]] == [500, 5000, 5000, 30000]
    assert summary["rollouts_per_task"][:2] == [316, 92] and summary["total_rollouts"] == 590
    assert summary["conditions"]["0"]["total_rollouts"] == 560  # learners 0 and 2
    assert summary["conditions"]["0.001"]["total_rollouts"] == 650  # 1 and 3: 620, 680
    counts = [summary["total_rollouts"], summary["scratch_total_rollouts"],
              *summary["rollouts_per_task"], *summary["rollouts_by_stage"].values(),
              *(c["total_rollouts"] for c in summary["conditions"].values())]
    assert all(type(c) is int for c in counts)
    assert ".5" not in json.dumps({k: summary[k] for k in ("rollouts_per_task",
                                                           "total_rollouts")})
    table = format_summary(summary).splitlines()
    rows = [line[:42].strip() for line in table]
    assert len(rows) == len(set(rows))  # no row said twice
    assert table[0].split() == ["(medians", "over", "4", "learners)", "with", "PS",
                                "CMA-ES", "from", "home"]
    assert table[1].split() == ["rollouts", "of", "task", "1", "316", "500"]
    assert table[2].split() == ["rollouts", "of", "tasks", "1–10", "515", "5,000"]
    assert table[3].split() == ["rollouts", "of", "tasks", "51–60", "15", "5,000"]
    assert table[4].split() == ["rollouts", "of", "all", "60", "tasks", "590", "30,000"]
    assert "learners' wall time [s]" in table[8] and "commands" not in format_summary(summary)


def test_times_of_a_resumed_run_are_the_whole_runs():
    """After --resume the summary says the times of all the run's commands."""
    from _tiny import LEARNER, PARAMS

    from jaxps.app.report import format_summary, summarize
    from jaxps.runner import tile_params

    summary = summarize("tiny", LEARNER, tile_params(PARAMS, 2), _history(np.full((2, 6), 3)),
                        None, {"wall_s": 41.0, "first_chunk_s": None, "compile_s": 0.0,
                               "total_wall_s": 50.0, "commands": 3}, 2)
    assert summary["commands"] == 3 and summary["wall_s"] == 41.0
    text = format_summary(summary)
    assert "learners' wall time [s], 3 commands" in text and "41.0" in text
    assert "whole run [s], 3 commands" in text and "(medians over 2 learners)" in text
