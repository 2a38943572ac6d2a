"""Statistics and text of a run: the summary.json dictionary and the printed table."""

from __future__ import annotations

import datetime
import os

import jax
import numpy as np

from jaxps.learner import part_spec
from jaxps.stages import stage_spec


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


def rounded(x, digits: int = 4) -> float | None:
    """``x`` to ``digits`` significant digits (0.4167, not float32's 0.41666668), for a
    measured value in JSON; None stays None."""
    return None if x is None else float(f"{float(x):.{digits}g}")


def count(x) -> int:
    """A count of rollouts for JSON and the table: the median over learners (or seeds) of
    a per-learner count, rounded to an integer (of an even number of learners the median
    is the mean of the two middle counts, which may end in .5)."""
    return int(np.rint(np.median(x)))


def _median_curve(x: np.ndarray, digits: int | None = None) -> list:
    """Median over learners per task: a count (``count``), or ``rounded`` to ``digits``."""
    if digits is None:
        return [count(column) for column in np.asarray(x).T]
    return [rounded(v, digits) for v in np.median(x, axis=0)]


def task_blocks(n_tasks: int, n_edge: int = 10) -> list[tuple[int, int]]:
    """The learning curve's blocks of tasks, numbered from 1: the first task, the first
    ``n_edge``, the last ``n_edge`` and all, each range once (6 tasks: (1, 1), (1, 6))."""
    blocks = [(1, 1), (1, min(n_edge, n_tasks)), (max(1, n_tasks - n_edge + 1), n_tasks),
              (1, n_tasks)]
    return list(dict.fromkeys(blocks))


def rollout_blocks(rollouts, scratch=None, n_edge: int = 10) -> list[dict]:
    """Rollouts spent on each of ``task_blocks``: per learner (per seed for the
    reference) the sum over the block's tasks, then ``count`` over learners.

    Args:
        rollouts: (B, N) the learners' rollouts per task.
        scratch: (S, N) CMA-ES from home's on the same tasks, or None.

    Returns:
        [{"tasks": [first, last], "with_ps": int, "from_home": int or None}, ...].
    """
    rollouts = np.asarray(rollouts)
    out = []
    for first, last in task_blocks(rollouts.shape[1], n_edge):
        ours = count(rollouts[:, first - 1:last].sum(axis=1))
        ref = None if scratch is None else count(np.asarray(scratch)[:, first - 1:last].sum(1))
        out.append({"tasks": [first, last], "with_ps": ours, "from_home": ref})
    return out


MAX_DRAWS = 10_000_000  # seed draws per chunk of resamples (80 MB of int64 indices)


def ratio_interval(numerator, denominator, level: float = 0.9, n_resamples: int = 10_000,
                   seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of median(numerator) / median(denominator).

    numerator, denominator: (S,) per-seed totals of the same S ≥ 2 seeds (e.g. scratch and
    PS on each seed's tasks), finite and > 0; a resample draws S seeds with replacement
    and takes both totals of each drawn seed (paired). The interval is for the ratio of
    the medians over all seeds (the population of task sequences and keys), not for the
    ratio one more run of S seeds would give (that spreads wider: it has noise of its
    own). Returns the (1 − level)/2 and (1 + level)/2 quantiles of the resampled ratios.
    """
    num, den = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    if num.ndim != 1 or num.shape != den.shape or num.size < 2:
        raise ValueError(f"ratio_interval: two (S,) arrays of per-seed totals with S >= 2, "
                         f"got shapes {num.shape} and {den.shape}")
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den)) and np.all(den > 0)):
        raise ValueError("ratio_interval: per-seed totals must be finite and the "
                         "denominator's > 0")
    if not 0.0 < level < 1.0:
        raise ValueError(f"ratio_interval: level must be in (0, 1), got {level!r}")
    if int(n_resamples) < 1:
        raise ValueError(f"ratio_interval: n_resamples must be >= 1, got {n_resamples!r}")
    rng, total = np.random.default_rng(seed), int(n_resamples)
    chunk = max(1, MAX_DRAWS // num.size)  # resamples per draw (bounded memory)
    ratios = []
    for done in range(0, total, chunk):
        draws = rng.integers(0, num.size, (min(chunk, total - done), num.size))
        ratios.append(np.median(num[draws], axis=1) / np.median(den[draws], axis=1))
    low, high = np.quantile(np.concatenate(ratios), [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def ratio_with_interval(numerator, denominator) -> tuple[float, list[float] | None]:
    """median(numerator) / median(denominator) of per-seed totals (S,), and its 90 %
    ``ratio_interval`` as [low, high]: None for fewer than 2 seeds, totals not paired by
    seed (other shapes), or a zero denominator (a summary at the end of a run never fails
    on it)."""
    num, den = np.asarray(numerator), np.asarray(denominator)
    ratio = float(np.median(num) / np.median(den))
    if num.shape != den.shape or den.size < 2 or not np.all(den > 0):
        return ratio, None
    return ratio, list(ratio_interval(num, den))


def _conditions(history, alphas, scratch_totals) -> dict:
    """Per condition (α): totals, scratch/PS with its interval (None without a reference:
    ``scratch_totals`` None), held-out success and error."""
    rollouts = np.asarray(history.rollouts)
    out = {}
    for a in np.unique(alphas):
        sel = alphas == a  # learner b = seed * C + condition: the rows in seed order
        totals = rollouts[sel].sum(axis=1)
        ratio, ci = (None, None) if scratch_totals is None else ratio_with_interval(
            scratch_totals, totals)
        out[f"{f32(a):g}"] = {
            "alpha": f32(a),
            "n_learners": int(sel.sum()),
            "total_rollouts": count(totals),
            "scratch_over_ps": rounded(ratio),
            "scratch_over_ps_ci90": None if ci is None else [rounded(c) for c in ci],
            "final_eval_success_rate": rounded(np.median(history.eval_success_rate[sel, -1])),
            "final_eval_error": rounded(np.median(history.eval_error[sel, -1])),
        }
    return out


def _stage_totals(learner, history) -> dict:
    """Each stage's rollouts over all tasks (``count`` over learners), by stage name."""
    totals = np.asarray(history.rollouts_by_stage).sum(axis=1)  # (B, stages)
    return {name: count(totals[:, i]) for i, name in enumerate(learner.stage_names)}


def _scratch_fields(scratch) -> dict:
    """The reference's fields of a summary (None where the run has no reference:
    ``scratch`` None)."""
    if scratch is None:
        return {"scratch_rollouts_per_task": None, "scratch_success_rate": None,
                "scratch_total_rollouts": None}
    n_rollouts = np.asarray(scratch.n_rollouts)
    return {"scratch_rollouts_per_task": _median_curve(n_rollouts),
            "scratch_success_rate": rounded(np.mean(scratch.solved)),
            "scratch_total_rollouts": count(n_rollouts.sum(axis=1))}


TIMES = ("wall_s", "first_chunk_s", "compile_s", "scratch_wall_s", "scratch_compile_s",
         "scratch_waited_s", "total_wall_s")


def summarize(exp_name, learner, params, history, scratch, timing, n_seeds) -> dict:
    """The summary.json dictionary; ``scratch`` None: a run without the reference (its
    fields and the ratios None).

    Counts of rollouts are integers, per learner (per seed for the reference) and then
    ``count`` over learners: ``rollouts_per_task`` (N,), ``total_rollouts``,
    ``rollouts_by_stage``, ``rollout_blocks`` (the first task, the first 10, the last 10,
    all), the ``scratch_`` fields and each condition's (α) ``total_rollouts``. Measured
    values are ``rounded``: rates, errors and ratios to 4 significant digits, times to
    1 ms. The times (``timing``) are of the whole run, after ``--resume`` its earlier
    ``commands`` included (the time to the last chunk each kept), but for ``compile_s``,
    ``first_chunk_s``, ``scratch_compile_s`` (the reference's build and compile, beside
    the learners) and ``scratch_waited_s`` (the part of ``scratch_wall_s`` before its
    first chunk: the wait for them and the reference's setup): this command's (the two
    ``scratch_`` times None where the reference was not compiled beside the learners).
    """
    rollouts = np.asarray(history.rollouts)  # (B, N)
    alphas = np.asarray(params.alpha)
    seconds = {k: None if timing.get(k) is None else round(float(timing[k]), 3)
               for k in TIMES}
    scratch_rollouts = None if scratch is None else np.asarray(scratch.n_rollouts)
    return {
        "experiment": exp_name,
        "device": device_description(),
        "date": datetime.date.today().isoformat(),
        "jax_version": jax.__version__,
        **seconds,
        "commands": int(timing.get("commands", 1)),
        "n_learners": int(rollouts.shape[0]),
        "n_seeds": int(n_seeds),
        "n_train_tasks": int(rollouts.shape[1]),
        "n_eval_tasks": int(learner.config.n_eval_tasks),
        "reward_threshold": f32(np.asarray(params.reward_threshold)[0]),
        "alphas": sorted({f32(a) for a in alphas}),
        "task": {"name": learner.task.name, **learner.task.config},
        "skill": part_spec(learner.skill),
        "search": part_spec(learner.search),
        "plan": [stage_spec(stage) for stage in learner.plan],
        "stage_names": list(learner.stage_names),
        "rollouts_by_stage": _stage_totals(learner, history),
        "learner_config": learner.config._asdict(),
        "pop_size": int(learner.pop_size),
        "rollouts_per_task": _median_curve(rollouts),
        "eval_success_rate": _median_curve(history.eval_success_rate, 4),
        "eval_error": _median_curve(history.eval_error, 4),
        "final_eval_success_rate": rounded(np.median(history.eval_success_rate[:, -1])),
        "total_rollouts": count(rollouts.sum(axis=1)),
        "rollout_blocks": rollout_blocks(rollouts, scratch_rollouts),
        **_scratch_fields(scratch),
        "conditions": _conditions(history, alphas, None if scratch is None else
                                  scratch_rollouts.sum(axis=1)),
    }


def _ratio_rows(summary: dict) -> list[tuple[str, str, str]]:
    """CMA-ES from home's rollouts over PS's, per condition, with its 90 % bootstrap
    confidence interval over seeds."""
    rows = []
    for name, c in summary["conditions"].items():
        ci, ratio = c["scratch_over_ps_ci90"], c["scratch_over_ps"]
        label = f"from home / with PS, α = {name}" + ("" if ci is None else " (90 % CI)")
        rows.append((label, UNKNOWN if ratio is None else f"{ratio:.1f}" + (
            "" if ci is None else f" [{ci[0]:.1f}, {ci[1]:.1f}]"), ""))
    return rows


def verdict(summary: dict) -> str:
    """One line: what bootstrapping saved against CMA-ES from home on the same tasks, and
    what PS alone solves, for the experiment's last condition (its largest α)."""
    c = list(summary["conditions"].values())[-1]
    solved = f"PS alone solves {100 * c['final_eval_success_rate']:.0f} % of held-out targets"
    ratio, ci = c["scratch_over_ps"], c["scratch_over_ps_ci90"]
    if ratio is None:
        return f"verdict (α = {c['alpha']:g}): {solved}; no reference, the saving is unknown"
    interval = "" if ci is None else f", 90 % CI {ci[0]:.1f}–{ci[1]:.1f}"
    return (f"verdict (α = {c['alpha']:g}): bootstrapping used {1 / ratio:.2f}× the rollouts "
            f"of CMA-ES from home on the same tasks (from home / with PS = {ratio:.1f}"
            f"{interval}); {solved}")


UNKNOWN = "unknown (no reference)"


def _number(value, spec: str) -> str:
    """``value`` in ``spec``, or ``UNKNOWN`` where the run has no reference (None)."""
    return UNKNOWN if value is None else format(value, spec)


def _block_label(first: int, last: int, n_tasks: int) -> str:
    if first == last:
        return f"rollouts of task {first}"
    if (first, last) == (1, n_tasks):
        return f"rollouts of all {n_tasks} tasks"
    return f"rollouts of tasks {first}–{last}"


def format_summary(summary: dict) -> str:
    """A table: the rollouts of the first task, the first 10, the last 10 and all (with PS
    and CMA-ES from home), the ratios, what PS alone solves, the times; the verdict line."""
    n = summary.get("commands", 1)
    of_run = "" if n == 1 else f", {n} commands"
    rows = [(_block_label(*b["tasks"], summary["n_train_tasks"]), f"{b['with_ps']:,}",
             _number(b["from_home"], ",")) for b in summary["rollout_blocks"]]
    rows += [
        *_ratio_rows(summary),
        ("held-out success of PS alone", f"{summary['final_eval_success_rate']:.2f}", ""),
        (f"learners' wall time [s]{of_run}", f"{summary['wall_s']:.1f}", ""),
        (f"  of which compiling [s]{'' if n == 1 else ', this command'}",
         f"{summary['compile_s']:.1f}", ""),
        (f"reference's wall time [s]{of_run}", _number(summary["scratch_wall_s"], ".1f"), ""),
        (f"whole run [s]{of_run}", f"{summary['total_wall_s'] or 0:.1f}", ""),
    ]
    learners = summary["n_learners"]
    head = f"(medians over {learners} learner{'s' * (learners != 1)})"
    lines = [f"{head:42s}{'with PS':>18s}{'CMA-ES from home':>20s}"]
    lines += [f"{k:42s}{v:>18s}{w:>20s}".rstrip() for k, v, w in rows]
    return "\n".join(lines + [verdict(summary)])
