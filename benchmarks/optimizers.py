"""Which policy search? Bootstrapping and from-scratch rollouts for every search in jaxps.

    python benchmarks/optimizers.py --task {planar-arm,reaching} [--quick] --out X.json

For each search (the seven evosax strategies and the likelihood-ratio policy gradient
``pg``), on the experiment's preset with α = 1e-3, the same task sequences and seeds for
all: the bootstrapped learner (search started at PS(τ)) and the same search from the home
θ without a skill (``scratch``). All searches get the same population size Nλ
(4 + floor(3 ln F), rounded up to even for all so that the mirrored-sampling ones can
take it too), the task's σ₀ and the preset's generation cap. Each method's learners run
in one jitted, vmapped call. Writes the JSON (per search: total rollouts (median over
seeds), tasks solved, held-out success of PS alone at the end, rollouts per second of the
learners' call without its compile), one PNG (total rollouts per search, with PS and
from scratch) and prints the table.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import default_pop_size, make_batch, make_params, run_batch, run_scratch  # noqa: E402
from jaxps.app.presets import get_experiment  # noqa: E402

SEARCHES = ("cma_es", "sep_cma_es", "snes", "xnes", "cr_fm_nes", "open_es", "pgpe", "pg")
ALPHA = 1e-3


def measure(setting, name: str, pop: int, n_seeds: int, seed: int, params: dict) -> dict:
    """Bootstrapping and scratch with search ``name``; one call each."""
    spec = {**setting.search, "name": name, "pop_size": pop}
    learner = dataclasses.replace(setting, search=spec).build()
    batch = make_batch(learner, seed, n_seeds, make_params(learner, alpha=ALPHA, **params))
    t0 = time.perf_counter()
    _, hist, timing = run_batch(learner, batch, progress=None)
    wall = time.perf_counter() - t0
    rollouts = np.asarray(hist.rollouts)
    t0 = time.perf_counter()
    scratch = run_scratch(learner, batch, 1, seed)
    scratch_wall = time.perf_counter() - t0
    run_s = max(wall - timing["compile_s"], 1e-9)
    return {
        "bootstrap": {
            "total_rollouts": float(np.median(rollouts.sum(axis=1))),
            "solved": float(np.mean(hist.r_opt >= batch.params.reward_threshold[:, None])),
            "final_eval_success_rate": float(np.median(hist.eval_success_rate[:, -1])),
            "rollouts_per_s": float(rollouts.sum() / run_s),
            "wall_s": wall, "compile_s": timing["compile_s"],
            "per_task_median": [float(v) for v in np.median(rollouts, axis=0)],
        },
        "scratch": {
            "total_rollouts": float(np.median(np.asarray(scratch.n_rollouts).sum(axis=1))),
            "solved": float(np.mean(scratch.solved)),
            "wall_s": scratch_wall,
        },
        "pop_size": int(learner.pop_size),
    }


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/optimizers.json")
    p.add_argument("--task", choices=["planar-arm", "reaching"], default="planar-arm")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=None, help="training tasks (default: preset)")
    p.add_argument("--searches", nargs="*", default=list(SEARCHES), choices=SEARCHES)
    args = p.parse_args(argv)
    exp = get_experiment({"reaching": "reaching-thesis"}.get(args.task, args.task))
    setting = exp.setting(args.quick and args.task == "reaching")
    n_tasks = args.tasks or (30 if args.quick else setting.config.n_train_tasks)
    setting = dataclasses.replace(setting, config=setting.config._replace(n_train_tasks=n_tasks))
    pop = default_pop_size(setting.build().task.num_params)
    pop += pop % 2
    results = {}
    for name in args.searches:
        results[name] = measure(setting, name, pop, args.seeds, args.seed, exp.params)
        b, s = results[name]["bootstrap"], results[name]["scratch"]
        print(f"  {name}: PS {b['total_rollouts']:.0f} / scratch {s['total_rollouts']:.0f} "
              f"rollouts, held-out success {b['final_eval_success_rate']:.2f} "
              f"({b['wall_s']:.1f} + {s['wall_s']:.1f} s)", flush=True)
    cma = results.get("cma_es", next(iter(results.values())))["bootstrap"]["total_rollouts"]
    payload = {**_common.provenance(args), "task": args.task, "n_seeds": args.seeds,
               "n_train_tasks": n_tasks, "alpha": ALPHA, "pop_size": pop,
               "max_generations": int(setting.search.get("max_generations", 100)),
               "results": results}
    out = _common.write_json(args.out, payload)

    names = list(results)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.bar(x - 0.2, [results[n]["bootstrap"]["total_rollouts"] for n in names], 0.4,
           label="bootstrapped PS")
    ax.bar(x + 0.2, [results[n]["scratch"]["total_rollouts"] for n in names], 0.4,
           label="from scratch (home)", color="0.6")
    ax.set_xticks(x, names, rotation=30)
    ax.set_yscale("log")
    ax.set_ylabel(f"total rollouts, {n_tasks} tasks (median of {args.seeds} seeds)")
    ax.set_title(f"{args.task}: rollouts per search (Nλ = {pop}, α = {ALPHA:g})")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    plt.close(fig)

    rows = [[n, r["bootstrap"]["total_rollouts"], r["bootstrap"]["total_rollouts"] / cma,
             r["scratch"]["total_rollouts"], r["bootstrap"]["solved"],
             r["bootstrap"]["final_eval_success_rate"], r["bootstrap"]["rollouts_per_s"]]
            for n, r in results.items()]
    print(_common.table(rows, ["search", "PS total", "/ CMA-ES", "scratch total",
                               "tasks solved", "held-out success", "rollouts/s"]))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
