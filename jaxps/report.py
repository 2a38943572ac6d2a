"""Statistics and text of a run: the summary.json dictionary and the printed table."""

from __future__ import annotations

import datetime
import os

import jax
import numpy as np

from jaxps.bootstrap import part_spec


def device_description() -> str:
    """E.g. 'cpu: cpu (2 cores) x1' or 'gpu: NVIDIA H100 80GB HBM3 x1'."""
    dev = jax.devices()[0]
    kind = getattr(dev, "device_kind", str(dev))
    if dev.platform == "cpu":
        kind = f"{kind} ({os.cpu_count()} cores)"
    return f"{dev.platform}: {kind} x{jax.device_count()}"


def f32(x) -> float:
    """A float32 value as the shortest decimal that reads back to it (0.001, not
    0.0010000000474974513), for JSON."""
    return float(str(np.float32(x)))


def _median_curve(x: np.ndarray) -> list[float]:
    return [f32(v) for v in np.median(x, axis=0)]


def tail_comparison(rollouts, scratch, n_tail=20) -> dict:
    """Median rollouts per task over the last ``n_tail`` tasks, with PS and from scratch.

    rollouts (B, N) of the learners, scratch (S, N) of the search from home on the same tasks.
    """
    n = min(n_tail, rollouts.shape[1])
    ps, ref = float(np.median(rollouts[:, -n:])), float(np.median(scratch[:, -n:]))
    return {"tail_tasks": n, "tail_median_rollouts": ps,
            "scratch_tail_median_rollouts": ref, "tail_ratio_ps_over_scratch": ps / ref}


def ratio_interval(numerator, denominator, level: float = 0.9, n_resamples: int = 10_000,
                   seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of median(numerator) / median(denominator).

    numerator, denominator: (S,) per-seed totals of the same S seeds (e.g. scratch and
    PS on each seed's tasks); a resample draws S seeds with replacement and takes both
    totals of each drawn seed (paired), so the interval is that of the ratio a rerun on
    other seeds would give. Returns the (1 − level)/2 and (1 + level)/2 quantiles.
    """
    num, den = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    if num.ndim != 1 or num.shape != den.shape or num.size == 0:
        raise ValueError(f"ratio_interval: two (S,) arrays of per-seed totals, got shapes "
                         f"{num.shape} and {den.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"ratio_interval: level must be in (0, 1), got {level!r}")
    draws = np.random.default_rng(seed).integers(0, num.size, (n_resamples, num.size))
    ratios = np.median(num[draws], axis=1) / np.median(den[draws], axis=1)
    low, high = np.quantile(ratios, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def _conditions(history, alphas, scratch_totals) -> dict:
    rollouts = np.asarray(history.rollouts)
    out = {}
    for a in np.unique(alphas):
        sel = alphas == a  # learner b = seed * C + condition: the rows in seed order
        totals = rollouts[sel].sum(axis=1)
        out[f"{f32(a):g}"] = {
            "alpha": f32(a),
            "n_learners": int(sel.sum()),
            "total_rollouts": float(np.median(totals)),
            "scratch_over_ps": float(np.median(scratch_totals) / np.median(totals)),
            "scratch_over_ps_90": (list(ratio_interval(scratch_totals, totals))
                                   if totals.shape == scratch_totals.shape else None),
            "final_eval_success_rate": f32(np.median(history.eval_success_rate[sel, -1])),
            "final_eval_error": f32(np.median(history.eval_error[sel, -1])),
        }
    return out


def summarize(exp_name, learner, params, history, scratch, timing, n_seeds) -> dict:
    """The summary.json dictionary (fields documented in the README)."""
    rollouts = np.asarray(history.rollouts)  # (B, N)
    alphas = np.asarray(params.alpha)
    return {
        "experiment": exp_name,
        "device": device_description(),
        "date": datetime.date.today().isoformat(),
        "jax_version": jax.__version__,
        "wall_s": timing["wall_s"],
        "first_chunk_s": timing["first_chunk_s"],
        "compile_s": timing["compile_s"],
        "scratch_wall_s": timing.get("scratch_wall_s"),
        "total_wall_s": timing.get("total_wall_s"),
        "n_learners": int(rollouts.shape[0]),
        "n_seeds": int(n_seeds),
        "n_train_tasks": int(rollouts.shape[1]),
        "n_eval_tasks": int(learner.config.n_eval_tasks),
        "reward_threshold": f32(np.asarray(params.reward_threshold)[0]),
        "alphas": sorted({f32(a) for a in alphas}),
        "task": {"name": learner.task.name, **learner.task.config},
        "skill": part_spec(learner.skill),
        "search": part_spec(learner.search),
        "learner_config": learner.config._asdict(),
        "pop_size": int(learner.pop_size),
        "rollouts_per_task": _median_curve(rollouts),
        "eval_success_rate": _median_curve(history.eval_success_rate),
        "eval_error": _median_curve(history.eval_error),
        "final_eval_success_rate": f32(np.median(history.eval_success_rate[:, -1])),
        "total_rollouts": float(np.median(rollouts.sum(axis=1))),
        "scratch_rollouts_per_task": _median_curve(np.asarray(scratch.n_rollouts)),
        "scratch_success_rate": float(np.mean(scratch.solved)),
        "scratch_total_rollouts": float(np.median(np.asarray(scratch.n_rollouts).sum(axis=1))),
        **tail_comparison(rollouts, np.asarray(scratch.n_rollouts)),
        "conditions": _conditions(history, alphas,
                                  np.asarray(scratch.n_rollouts).sum(axis=1)),
    }


def _ratio_rows(summary: dict) -> list[tuple[str, str]]:
    """scratch/PS of each condition, with its 90 % bootstrap interval over seeds."""
    rows = []
    for name, c in summary["conditions"].items():
        ci = c["scratch_over_ps_90"]
        interval = "" if ci is None else f" [{ci[0]:.1f}, {ci[1]:.1f}]"
        rows.append((f"scratch/PS, α = {name} (90 %)", f"{c['scratch_over_ps']:.1f}{interval}"))
    return rows


def format_summary(summary: dict) -> str:
    """A short table of the headline numbers."""
    r = np.asarray(summary["rollouts_per_task"])
    s = np.asarray(summary["scratch_rollouts_per_task"])
    n3 = max(1, len(r) // 3)
    tail = summary["tail_tasks"]
    rows = [
        ("rollouts/task, first third", f"{np.median(r[:n3]):.1f}"),
        ("rollouts/task, last third", f"{np.median(r[-n3:]):.1f}"),
        ("rollouts/task, scratch", f"{np.median(s):.1f}"),
        ("total rollouts (median)", f"{summary['total_rollouts']:.0f}"),
        ("total from home, no PS (median)", f"{summary['scratch_total_rollouts']:.0f}"),
        (f"last {tail} tasks: median rollouts", f"{summary['tail_median_rollouts']:g} with PS"),
        ("   against, from home, no PS", f"{summary['scratch_tail_median_rollouts']:g}"),
        *_ratio_rows(summary),
        ("final held-out success", f"{summary['final_eval_success_rate']:.2f}"),
        ("learners' wall time [s]", f"{summary['wall_s']:.1f}"),
        ("  of which compile [s]", f"{summary['compile_s']:.1f}"),
        ("reference (no PS) [s]", f"{summary['scratch_wall_s'] or 0:.1f}"),
        ("whole command [s]", f"{summary['total_wall_s'] or 0:.1f}"),
    ]
    return "\n".join([f"{'':32s}{'value':>18s}"] + [f"{k:32s}{v:>18s}" for k, v in rows])
