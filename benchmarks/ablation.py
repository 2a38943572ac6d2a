"""Does each part of an efficient preset pay? Its plan with one stage left out at a time.

    python benchmarks/ablation.py --task {planar-arm,reaching} [--quick] [--seeds N] \
        [--variants NAME ...] --out X.json

On the same task sequences and seeds (α = 1e-3), every variant runs as one jitted,
vmapped call of ``--seeds`` learners; ``scratch`` is the reference, CMA-ES from home on
the same tasks. The variants are derived from the efficient preset
(``planar-arm-efficient``, ``reaching``), so that they follow it:

* ``preset``: the preset itself;
* ``without_<stage>``: the preset's plan without that stage (every stage but the search);
* ``thesis_search``: the preset with the reference's search options (the task's σ₀, no
  ``solved_first``, no polish, the default Nλ);
* ``thesis_skill``: the preset with the thesis preset's skill, where it has another;
* ``thesis``: the thesis preset (``planar-arm``, ``reaching-thesis``).

Per variant: total rollouts (median and mean over seeds), mean rollouts per task over
the last third, the first 10 tasks' rollouts, searches that hit the cap without solving
(and of those, on tasks ``scratch`` solved), held-out success of PS alone at the end, and
scratch's median total over the variant's with its 90 % bootstrap confidence interval
over seeds.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import make_batch, make_params, run_batch, run_scratch  # noqa: E402
from jaxps.app.presets import get_experiment  # noqa: E402
from jaxps.app.report import ratio_with_interval  # noqa: E402

ALPHA = 1e-3
THESIS_PRESET = {"planar-arm": "planar-arm", "reaching": "reaching-thesis"}


def variants(task: str) -> dict:
    """The variants (name -> Experiment) of the task's efficient preset."""
    thesis = get_experiment(THESIS_PRESET[task])
    preset = get_experiment(thesis.name, efficient=True)
    out = {"preset": preset}
    for i, spec in enumerate(preset.plan):
        if spec["name"] != "search":
            out[f"without_{spec['name']}"] = dataclasses.replace(
                preset, plan=preset.plan[:i] + preset.plan[i + 1:])
    out["thesis_search"] = dataclasses.replace(preset, search=preset.reference)
    if thesis.skill != preset.skill:
        out["thesis_skill"] = dataclasses.replace(preset, skill=thesis.skill)
    out["thesis"] = thesis
    return out


def summary(rollouts, capped, success, scratch, scratch_solved) -> dict:
    """Totals over seeds of ``rollouts`` (seeds, tasks); ``capped`` (seeds, tasks) bool."""
    n3 = max(1, rollouts.shape[1] // 3)
    ratio, ci = ratio_with_interval(scratch.sum(axis=1), rollouts.sum(axis=1))
    return {"total": float(np.median(rollouts.sum(axis=1))),
            "mean_total": float(np.mean(rollouts.sum(axis=1))),
            "total_per_seed": rollouts.sum(axis=1).astype(int).tolist(),
            "mean_last_third": float(np.mean(rollouts[:, -n3:])),
            "first_10": float(np.median(rollouts[:, :10].sum(axis=1))),
            "capped": int(capped.sum()),
            "capped_where_scratch_solved": int(np.sum(capped & scratch_solved)),
            "final_eval_success_rate": success,
            "scratch_over_total": ratio, "scratch_over_total_ci90": ci}


def run_variant(exp, args, scratch, scratch_solved) -> dict:
    learner = exp.build()
    batch = make_batch(learner, args.seed, args.seeds,
                       make_params(learner, alpha=ALPHA, **exp.params))
    t0 = time.perf_counter()
    _, hist, _ = run_batch(learner, batch, progress=None)
    solved = np.asarray(hist.r_opt >= batch.params.reward_threshold[:, None])
    capped = (np.asarray(hist.generations) >= learner.search.max_generations) & ~solved
    result = summary(np.asarray(hist.rollouts), capped,
                     float(np.median(hist.eval_success_rate[:, -1])), scratch, scratch_solved)
    by_stage = np.median(np.asarray(hist.rollouts_by_stage).sum(axis=1), axis=0)
    return {**result, "wall_s": time.perf_counter() - t0,
            "rollouts_by_stage": dict(zip(learner.stage_names, by_stage.tolist(), strict=True))}


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/ablation.json")
    p.add_argument("--task", choices=sorted(THESIS_PRESET), default="planar-arm")
    p.add_argument("--links", type=int, default=None, help="planar arm: number of links")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=None, help="training tasks (default: preset)")
    p.add_argument("--variants", nargs="*", default=None, help="default: all")
    args = p.parse_args(argv)
    chosen = variants(args.task)
    unknown = set(args.variants or ()) - set(chosen)
    if unknown:
        p.error(f"unknown variants {sorted(unknown)}; known: {', '.join(chosen)}")
    chosen = {k: v for k, v in chosen.items() if args.variants is None or k in args.variants}
    for name, exp in chosen.items():
        exp = exp.setting(args.quick)
        exp = exp.with_task(n_links=args.links) if args.links else exp
        n_tasks = args.tasks or exp.config.n_train_tasks
        chosen[name] = dataclasses.replace(
            exp, config=exp.config._replace(n_train_tasks=n_tasks))
    reference = next(iter(chosen.values())).reference_learner()
    t0 = time.perf_counter()
    scratch = run_scratch(reference, make_batch(reference, args.seed, args.seeds, make_params(
        reference, alpha=ALPHA)), 1, args.seed)
    scratch_rollouts, solved = np.asarray(scratch.n_rollouts), np.asarray(scratch.solved)
    results = {"scratch": {**summary(scratch_rollouts, ~solved, 0.0, scratch_rollouts, solved),
                           "wall_s": time.perf_counter() - t0}}
    for name, exp in chosen.items():
        results[name] = r = run_variant(exp, args, scratch_rollouts, solved)
        print(f"  {name}: total {r['total']:,.0f}, held-out {r['final_eval_success_rate']:.2f}, "
              f"scratch/total {r['scratch_over_total']:.2f} ({r['wall_s']:.1f} s)", flush=True)
    first = next(iter(chosen.values()))
    payload = {**_common.provenance(args), "task": first.task, "n_seeds": args.seeds,
               "n_train_tasks": first.config.n_train_tasks, "alpha": ALPHA,
               "variants": {k: {"plan": [s["name"] for s in e.plan], "skill": e.skill,
                                "search": e.search} for k, e in chosen.items()},
               "results": results}
    out = _common.write_json(args.out, payload)

    def ratio(r):
        ci = r["scratch_over_total_ci90"]
        return f"{r['scratch_over_total']:.2f}" + ("" if ci is None else
                                                     f" [{ci[0]:.1f}, {ci[1]:.1f}]")

    rows = [[k, r["total"], r["mean_total"], r["mean_last_third"], r["first_10"],
             r["capped"], r["capped_where_scratch_solved"], r["final_eval_success_rate"],
             ratio(r)] for k, r in results.items()]
    print(_common.table(rows, ["variant", "total (median)", "total (mean)", "mean last third",
                               "first 10", "capped", "capped, scratch solved",
                               "held-out success", "scratch / total (90 % CI)"],
                        args.markdown))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
