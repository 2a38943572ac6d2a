"""The σ₀/α rule of thumb (``jaxps.suggest_hyperparameters``) against a preset's choice.

    python benchmarks/hyperparameters.py --experiment planar-arm [--quick] [--seeds 8] \
        [--seed 1000] [--tasks N] --out X.json

For the experiment's learner the rule gives σ₀ = 3 tol/‖J‖ and α = 0.2 tol ‖J‖ from the
task error's slope ‖J‖ at home (``jaxps/hyperparameters.py``). Three conditions run as
one vmapped batch on the same task sequences: ``preset`` (the preset's σ₀, α = 1e-3),
``rule_alpha`` (the preset's σ₀, the rule's α) and ``rule`` (the rule's σ₀ and α). Per
condition: total rollouts (median over seeds), the preset's total over the condition's
with its 90 % bootstrap interval over seeds, and held-out success of PS alone at the end
(median over seeds, with the lowest seed's).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import make_batch, make_params, run_batch, suggest_hyperparameters  # noqa: E402
from jaxps.app.presets import EXPERIMENTS, get_experiment  # noqa: E402
from jaxps.app.report import ratio_with_interval  # noqa: E402
from jaxps.search import search_params  # noqa: E402

PRESET_ALPHA = 1e-3


def conditions(learner) -> dict[str, tuple[float, float]]:
    """name -> (σ₀, α) of the three conditions."""
    rule = suggest_hyperparameters(learner.task, jax.random.key(0))
    sigma0 = float(search_params(learner.search, learner.task).sigma0)
    return {"preset": (sigma0, PRESET_ALPHA), "rule_alpha": (sigma0, rule.alpha),
            "rule": (rule.sigma0, rule.alpha)}


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/hyperparameters.json")
    p.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="planar-arm")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=None, help="training tasks (default: preset)")
    args = p.parse_args(argv)
    exp = get_experiment(args.experiment).setting(args.quick)
    if args.tasks:
        exp = dataclasses.replace(exp, config=exp.config._replace(n_train_tasks=args.tasks))
    learner = exp.build()
    chosen = conditions(learner)
    sigma0s, alphas = (jnp.array(v, jnp.float32) for v in zip(*chosen.values(), strict=True))
    params = make_params(learner, alpha=alphas, **{**exp.params, "sigma0": sigma0s})
    batch = make_batch(learner, args.seed, args.seeds, params)
    t0 = time.perf_counter()
    chunk = exp.chunk_size if exp.config.n_train_tasks % exp.chunk_size == 0 else None
    _, hist, _ = run_batch(learner, batch, chunk, progress=None)
    wall = time.perf_counter() - t0
    n = len(chosen)
    totals = np.asarray(hist.rollouts).sum(axis=1).reshape(args.seeds, n)
    held_out = np.asarray(hist.eval_success_rate[:, -1]).reshape(args.seeds, n)
    results = {}
    for i, (name, (sigma0, alpha)) in enumerate(chosen.items()):
        ratio, ci = ratio_with_interval(totals[:, 0], totals[:, i])
        results[name] = {"sigma0": sigma0, "alpha": alpha,
                         "total": float(np.median(totals[:, i])),
                         "total_per_seed": totals[:, i].astype(int).tolist(),
                         "preset_over_total": ratio, "preset_over_total_ci90": ci,
                         "held_out": float(np.median(held_out[:, i])),
                         "held_out_lowest": float(held_out[:, i].min())}
    payload = {**_common.provenance(args), "experiment": exp.name, "n_seeds": args.seeds,
               "n_train_tasks": exp.config.n_train_tasks, "wall_s": wall, "results": results}
    out = _common.write_json(args.out, payload)

    def ratio(r):
        ci = r["preset_over_total_ci90"]
        return f"{r['preset_over_total']:.2f}" + ("" if ci is None
                                                    else f" [{ci[0]:.2f}, {ci[1]:.2f}]")

    rows = [[k, r["sigma0"], r["alpha"], r["total"], ratio(r), r["held_out"],
             r["held_out_lowest"]] for k, r in results.items()]
    print(_common.table(rows, ["condition", "σ₀", "α", "total rollouts (median)",
                               "preset / total (90 % CI)", "held-out success (median)",
                               "held-out, lowest seed"], args.markdown))
    print(f"{exp.name}, {args.seeds} seeds from --seed {args.seed}, {wall:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
