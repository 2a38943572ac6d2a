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


def _conditions(history, alphas) -> dict:
    rollouts = np.asarray(history.rollouts)
    out = {}
    for a in np.unique(alphas):
        sel = alphas == a
        out[f"{f32(a):g}"] = {
            "alpha": f32(a),
            "n_learners": int(sel.sum()),
            "total_rollouts": float(np.median(rollouts[sel].sum(axis=1))),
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
        "conditions": _conditions(history, alphas),
    }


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
        ("final held-out success", f"{summary['final_eval_success_rate']:.2f}"),
        ("learners' wall time [s]", f"{summary['wall_s']:.1f}"),
        ("  of which compile [s]", f"{summary['compile_s']:.1f}"),
        ("reference (no PS) [s]", f"{summary['scratch_wall_s'] or 0:.1f}"),
        ("whole command [s]", f"{summary['total_wall_s'] or 0:.1f}"),
    ]
    return "\n".join([f"{'':32s}{'value':>12s}"] + [f"{k:32s}{v:>12s}" for k, v in rows])
