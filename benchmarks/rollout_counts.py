"""How many rollouts does bootstrapping save? Rollouts per task for four ways to start CMA-ES.

    python benchmarks/rollout_counts.py --task {planar-arm,reaching} [--quick] --out X.json

On the same task sequence per seed, for every training-task index, the rollouts needed to
reach the task's reward threshold (median and IQR over seeds) when CMA-ES starts from

* ``scratch``: the home posture, no PS (what one does without jaxps);
* ``nearest``: the optimized θ of the nearest task solved before (a simple warm start);
* ``ps_alpha0``: the bootstrapped PS with α = 0;
* ``ps_alphaX``: the bootstrapped PS with the regularization study's best α (1e-3);
* ``ps_efficient`` (with ``--efficient``): the preset's efficient variant (its plan,
  skill and search; ``planar-arm-efficient``, ``reaching``; see benchmarks/ablation.py);
* ``scratch_efficient_population`` (with ``--efficient``, where it changes the search's
  Nλ: the planar arm): the search from home with that Nλ, the fair reference for it.

Every method's learners run in one jitted, vmapped call (PS with both α values in one
batch; ``wall_s`` is that call's time for both). Writes the JSON
(``rollouts[method][task_index] = {median, q25, q75}``, ``total[method]``,
``success_rate[method]``), a PNG of the curves (log y) next to it, and prints the totals
with the ratios total(scratch)/total(ps) and total(nearest)/total(ps), and per method the
searches that hit the generation cap (all, and those on a task scratch solved) and the
90 % bootstrap confidence interval over seeds of total(scratch)/total
(``ratio_scratch_over_ci90``, ``jaxps.app.report.ratio_interval``: for the ratio over all task
sequences and keys; 2 seeds or more).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import make_batch, make_params, run_batch, run_scratch  # noqa: E402
from jaxps.app.presets import get_experiment  # noqa: E402
from jaxps.app.report import ratio_with_interval  # noqa: E402

BEST_ALPHA = 1e-3  # benchmarks/README.md, planar-arm regularization study
THESIS_PRESET = {"planar-arm": "planar-arm", "reaching": "reaching-thesis"}


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/rollout_counts.json")
    p.add_argument("--task", choices=["planar-arm", "reaching"], default="planar-arm")
    p.add_argument("--seeds", type=int, default=None, help="default 8 (quick: 2)")
    p.add_argument("--tasks", type=int, default=None, help="training tasks (default: preset)")
    p.add_argument("--links", type=int, default=None, help="planar arm: number of links")
    p.add_argument("--efficient", action="store_true",
                   help="add ps_efficient: PS (α = 1e-3) with what --efficient turns on")
    args = p.parse_args(argv)
    exp = get_experiment(THESIS_PRESET[args.task])
    setting, efficient = (get_experiment(exp.name, eff).setting(args.quick)
                          for eff in (False, True))
    if args.tasks:
        setting, efficient = (dataclasses.replace(
            e, config=e.config._replace(n_train_tasks=args.tasks)) for e in (setting, efficient))
    if args.links:
        setting, efficient = (e.with_task(n_links=args.links) for e in (setting, efficient))
    config = setting.config
    n_seeds = args.seeds or (2 if args.quick else 8)
    # Learners that share a setting share one call: PS with both α values is one batch.
    runs = {
        "nearest": (dataclasses.replace(setting, skill={"name": "nearest",
                                                         "capacity": config.n_train_tasks}),
                    (BEST_ALPHA,)),
        "ps": (setting, (0.0, BEST_ALPHA)),
        **({"ps_efficient": (efficient, (BEST_ALPHA,))} if args.efficient else {}),
    }
    cap = setting.search.get("max_generations", 100)
    chunk = 10 if config.n_train_tasks % 10 == 0 else None
    per_task, totals, success, walls, capped, pops = {}, {}, {}, {}, {}, {}
    for run_name, (run_setting, alphas) in runs.items():
        learner = run_setting.build()
        pops[run_name] = int(learner.pop_size)
        extra = {} if run_name == "nearest" else exp.params  # the ELM's ridge
        batch = make_batch(learner, args.seed, n_seeds,
                           make_params(learner, alpha=jnp.asarray(alphas), **extra))
        t0 = time.perf_counter()
        _, hist, _ = run_batch(learner, batch, chunk,
                               progress=lambda m, n=run_name: print(f"  {n}: {m}", flush=True))
        wall = time.perf_counter() - t0
        solved = np.asarray(hist.r_opt >= batch.params.reward_threshold[:, None])
        for c, alpha in enumerate(alphas):  # learner b = seed * C + condition
            name = run_name if run_name != "ps" else f"ps_alpha{alpha:g}"
            per_task[name] = np.asarray(hist.rollouts)[c :: len(alphas)]
            # hit the cap without solving (polish may end a solved search at the cap)
            capped[name] = ((np.asarray(hist.generations) >= cap) & ~solved)[c :: len(alphas)]
            success[name] = float(np.mean(solved[c :: len(alphas)]))
            walls[name] = wall
        print(f"  {run_name}: {wall:.1f} s for {batch.keys.shape[0]} learners", flush=True)
    # the thesis's search from home on the same tasks (and with --efficient's Nλ, if other)
    references = {"scratch": setting}
    pop = efficient.search.get("pop_size")
    if args.efficient and pop != setting.search.get("pop_size"):
        references["scratch_efficient_population"] = dataclasses.replace(
            setting, search={**setting.search, "pop_size": pop})
    for name, ref_setting in reversed(references.items()):
        t0 = time.perf_counter()
        learner = ref_setting.build()
        pops[name] = int(learner.pop_size)
        scratch = run_scratch(learner, make_batch(learner, args.seed, n_seeds, make_params(
            learner, alpha=BEST_ALPHA, **exp.params)), 1, args.seed)
        walls[name] = time.perf_counter() - t0
        per_task = {name: np.asarray(scratch.n_rollouts), **per_task}
        success[name] = float(np.mean(scratch.solved))
        capped = {name: ~np.asarray(scratch.solved), **capped}
    scratch_solved = ~capped["scratch"]
    # searches that hit the cap on a task that scratch (the same task, same seed) solved
    capped_solvable = {m: int(np.sum(c & scratch_solved)) for m, c in capped.items()}
    totals = {m: float(np.median(r.sum(axis=1))) for m, r in per_task.items()}
    n3 = max(1, config.n_train_tasks // 3)
    mean_last = {m: float(np.mean(r[:, -n3:])) for m, r in per_task.items()}
    first10 = {m: float(np.median(r[:, :10].sum(axis=1))) for m, r in per_task.items()}
    best = f"ps_alpha{BEST_ALPHA:g}"
    intervals = {m: ratio_with_interval(per_task["scratch"].sum(axis=1), r.sum(axis=1))[1]
                 for m, r in per_task.items() if m != "scratch"}

    def curve(r):
        q25, med, q75 = np.percentile(r, [25, 50, 75], axis=0)
        return [{"median": float(a), "q25": float(b), "q75": float(c)}
                for a, b, c in zip(med, q25, q75, strict=True)]

    payload = {
        **_common.provenance(args),
        "task": args.task,
        "n_seeds": n_seeds,
        "n_train_tasks": int(config.n_train_tasks),
        "pop_size": pops["scratch"],  # the thesis's Nλ; per run (ps: both α) below
        "pop_size_by_run": pops,
        "max_generations": int(learner.search.max_generations),
        "wall_s": walls,
        "rollouts": {m: curve(r) for m, r in per_task.items()},
        "total": totals,
        "mean_last_third": mean_last,
        "first_10": first10,
        "success_rate": success,
        "capped": {m: int(np.sum(c)) for m, c in capped.items()},
        "capped_where_scratch_solved": capped_solvable,
        "ratio_scratch_over_ps": totals["scratch"] / totals[best],
        **({"ratio_scratch_over_ps_efficient": totals["scratch"] / totals["ps_efficient"]}
           if args.efficient else {}),
        **({"ratio_scratch_efficient_population_over_ps_efficient":
            totals["scratch_efficient_population"] / totals["ps_efficient"]}
           if "scratch_efficient_population" in totals else {}),
        "ratio_nearest_over_ps": totals["nearest"] / totals[best],
        # 90 % bootstrap confidence interval over seeds of scratch / each method (paired)
        "ratio_scratch_over_ci90": intervals,
    }
    out = _common.write_json(args.out, payload)

    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(1, config.n_train_tasks + 1)
    for m, r in per_task.items():
        q25, med, q75 = np.percentile(r, [25, 50, 75], axis=0)
        (line,) = ax.plot(x, med, label=m)
        ax.fill_between(x, q25, q75, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("training task")
    ax.set_ylabel("rollouts to reach r_th")
    ax.set_title(f"{args.task}: median and IQR over {n_seeds} seeds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    plt.close(fig)

    rows = [[m, totals[m], mean_last[m], first10[m], success[m], int(np.sum(capped[m])),
             capped_solvable[m], totals["scratch"] / totals[m],
             "[{:.1f}, {:.1f}]".format(*intervals[m]) if intervals.get(m) else "–"]
            for m in per_task]
    print(_common.table(rows, ["method", "total rollouts (median)", "mean, last third",
                               "first 10", "success rate", "capped", "capped, scratch solved",
                               "scratch / total", "90 % CI"], args.markdown))
    print(f"scratch/ps = {payload['ratio_scratch_over_ps']:.1f}, "
          f"nearest/ps = {payload['ratio_nearest_over_ps']:.1f}; wrote {out}")


if __name__ == "__main__":
    main()
