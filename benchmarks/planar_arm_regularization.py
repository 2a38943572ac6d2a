"""The thesis's Fig. 3.6, 3.7 and Table 3.1: regularization of reward on the 10-DOF planar arm.

    python benchmarks/planar_arm_regularization.py [--quick] --out results/arm_reg.json \
        [--reward-scaling NAME | --all-scalings] [--seeds N] [--generations G]

Writes the JSON (``table[alpha] = {solution_variance, optimization_error,
generalization_error, w_out_norm}`` for N_tr = 8, plus the full (α, N_tr) grids), a PNG
with the Fig. 3.7 heatmaps and a PNG with ten optimized postures per α (Fig. 3.6), and
prints Table 3.1. All α × seeds cells are one jitted, vmapped call.

``--reward-scaling`` picks how the two terms of Eq. 3.3 meet
(``arm_regularization.REWARD_SCALINGS``; default "squared", −‖p − v‖² − α‖θ − θ_PS‖).
``--all-scalings`` runs every scaling: the top-level keys and the PNGs are those of
``--reward-scaling``; ``scalings[name]`` holds every scaling's tables and statements, and
a ranking table (the α with the lowest generalization error at N_tr = 8, and which of the
thesis's statements hold) is printed and stored under ``ranking``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import plot  # noqa: E402
from jaxps.studies import arm_regularization as study  # noqa: E402
from jaxps.tasks.planar_arm import joint_positions  # noqa: E402

TOLERANCE = 0.01  # the arm's success radius (m)
STATEMENTS = {
    "spread_falls": "the spread of the solutions falls as α grows",
    "moderate_helps": "a moderate α improves generalization and lowers ‖W_out‖",
    "strong_biases": "a too strong α biases the optimization (α = 1 misses by > 1 cm)",
    "best_at_0.1": "best compromise at α = 1e-1",
    "alpha0_flat": "with α = 0 the error does not fall with more samples",
}


def summarize(res, alphas, n_tr, shown) -> dict:
    """Medians over seeds: Table 3.1 (N_tr = 8), the (α, N_tr) grids, the statements."""
    gen = np.median(res.generalization_error, axis=1)  # (|α|, N_tr)
    wout = np.median(res.w_out_norm, axis=1)
    var = np.median(res.solution_variance, axis=1)
    opt = np.median(res.optimization_error, axis=1)
    table = {
        f"{a:g}": {"solution_variance": float(var[i]), "optimization_error": float(opt[i]),
                   "generalization_error": float(gen[i, -1]), "w_out_norm": float(wout[i, -1])}
        for i, a in enumerate(alphas)
    }
    best = int(np.argmin(gen[:, -1]))
    i3 = int(np.flatnonzero(n_tr == 3)[0]) if np.any(n_tr == 3) else 0
    statements = {  # the thesis's statements, each on the medians; alphas[0] is α = 0
        "spread_falls": bool(np.all(np.diff(var) < 0)),
        "moderate_helps": bool(gen[best, -1] < gen[0, -1] and wout[best, -1] < wout[0, -1]),
        "strong_biases": bool(opt[-1] > TOLERANCE),
        "best_at_0.1": bool(np.isclose(alphas[best], 0.1)),
        "alpha0_flat": bool(gen[0, -1] >= gen[0, i3]),
    }
    return {
        "generalization_error": {f"{a:g}": gen[i, shown].tolist() for i, a in enumerate(alphas)},
        "w_out_norm": {f"{a:g}": wout[i, shown].tolist() for i, a in enumerate(alphas)},
        "table": table,
        "best_alpha": float(alphas[best]),
        "statements": statements,
        "_grids": (gen, wout),
    }


def save_figures(out: Path, res, summary, alphas, n_tr, shown, n_seeds, scaling):
    gen, wout = summary["_grids"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    labels = [f"{a:g}" for a in alphas]
    plot.plot_heatmap(axes[0], gen[:, shown].T, n_tr[shown], labels, "# training samples",
                      "reward regularization α", fmt="{:.3f}")
    axes[0].set_title("mean end-effector error of PS on unseen targets [m]")
    plot.plot_heatmap(axes[1], wout[:, shown].T, n_tr[shown], labels, "# training samples",
                      "reward regularization α", fmt="{:.2g}", log=True)
    axes[1].set_title("‖W_out‖")
    for ax in axes:
        ax.invert_yaxis()
    suffix = "" if scaling == "squared" else f", reward scaling {scaling}"
    fig.suptitle(f"Planar arm (the thesis's Fig. 3.7), median of {n_seeds} seeds{suffix}")
    fig.tight_layout()
    fig.savefig(out.with_name(out.stem + "_fig37.png"), dpi=110)
    plt.close(fig)

    lengths = jnp.full((10,), 0.1)
    fig, axes = plt.subplots(1, len(alphas), figsize=(3.2 * len(alphas), 3.6), sharey=True)
    for i, (ax, a) in enumerate(zip(axes, alphas, strict=True)):
        xy = np.stack([np.asarray(joint_positions(jnp.asarray(th), lengths))
                       for th in res.repeat_solutions[i, 0]])
        plot.plot_arm_postures(ax, xy, target=study.SPREAD_TARGET, alpha=0.5, legend=i == 0)
        ax.set_title(f"α = {a:g}")
    fig.suptitle(f"Ten optimized postures for one target (the thesis's Fig. 3.6){suffix}")
    fig.tight_layout()
    fig.savefig(out.with_name(out.stem + "_fig36.png"), dpi=110)
    plt.close(fig)


def print_table(table: dict, scaling: str):
    rows = [[a, v["solution_variance"], v["optimization_error"], v["generalization_error"],
             v["w_out_norm"]] for a, v in table.items()]
    suffix = "" if scaling == "squared" else f", reward scaling {scaling}"
    print(f"Table 3.1 (N_tr = 8{suffix})")
    print(_common.table(rows, ["alpha", "solution var [rad^2]", "optimization err [m]",
                               "generalization err [m]", "||W_out||"]))


def ranking(summaries: dict) -> list[dict]:
    """Per scaling: the α with the lowest generalization error at N_tr = 8, the statements."""
    rows = []
    for name, s in summaries.items():
        t = s["table"]
        rows.append({"reward_scaling": name, "best_alpha": s["best_alpha"],
                     "best_generalization_error": t[f"{s['best_alpha']:g}"][
                         "generalization_error"],
                     "generalization_error_0.1": t["0.1"]["generalization_error"],
                     "optimization_error_0.1": t["0.1"]["optimization_error"],
                     **s["statements"]})
    return rows


def print_ranking(rows: list[dict]):
    keys = list(STATEMENTS)
    print("Ranking (N_tr = 8; statements: " +
          "; ".join(f"{i + 1} = {STATEMENTS[k]}" for i, k in enumerate(keys)) + ")")
    print(_common.table(
        [[r["reward_scaling"], f"{r['best_alpha']:g}", r["best_generalization_error"],
          r["generalization_error_0.1"], r["optimization_error_0.1"],
          *("yes" if r[k] else "no" for k in keys)] for r in rows],
        ["scaling", "best alpha", "gen err at best [m]", "gen err a=0.1 [m]",
         "opt err a=0.1 [m]", *(str(i + 1) for i in range(len(keys)))]))


def run_scaling(args, name: str, n_seeds: int):
    """One scaling's grid: (config, result, summary, wall s); prints its Table 3.1."""
    generations = args.generations or (100 if args.quick else 200)
    config = study.ArmStudyConfig(generations=generations, reward_scaling=name)
    t0 = time.perf_counter()
    res = study.run_grid(args.seed, n_seeds, study.ALPHAS, config)
    wall = time.perf_counter() - t0
    n_tr = np.arange(1, config.n_train_max + 1)
    summary = summarize(res, study.ALPHAS, n_tr, n_tr >= 3)  # the thesis's Fig. 3.7: N_tr = 3..8
    print_table(summary["table"], name)
    print(f"({wall:.1f} s)\n")
    return config, res, summary, wall


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/arm_regularization.json")
    p.add_argument("--reward-scaling", default="squared", choices=sorted(study.REWARD_SCALINGS),
                   help="how the two terms of Eq. 3.3 meet (top-level JSON keys and PNGs)")
    p.add_argument("--all-scalings", action="store_true",
                   help="run every reward scaling; print a Table 3.1 each and a ranking")
    p.add_argument("--seeds", type=int, default=None, help="default 10 (quick: 3)")
    p.add_argument("--generations", type=int, default=None,
                   help="CMA-ES generations per optimization (default 200; quick: 100)")
    args = p.parse_args(argv)
    n_seeds = args.seeds or (3 if args.quick else 10)
    alphas = study.ALPHAS
    config, res, summary, wall = run_scaling(args, args.reward_scaling, n_seeds)
    n_tr = np.arange(1, config.n_train_max + 1)
    shown = n_tr >= 3
    payload = {
        **_common.provenance(args),
        "wall_s": wall,
        "n_seeds": n_seeds,
        "config": config._asdict(),
        "alphas": list(alphas),
        "n_train": n_tr[shown].tolist(),
        "generalization_error": summary["generalization_error"],
        "w_out_norm": summary["w_out_norm"],
        "table": summary["table"],
        "reward_scaling": args.reward_scaling,
    }
    total = wall
    if args.all_scalings:
        summaries = {args.reward_scaling: summary}
        walls = {args.reward_scaling: wall}
        for name in study.REWARD_SCALINGS:
            if name not in summaries:
                _, _, summaries[name], walls[name] = run_scaling(args, name, n_seeds)
        public = lambda s: {k: v for k, v in s.items() if not k.startswith("_")}
        payload["scalings"] = {n: {"wall_s": walls[n], **public(s)} for n, s in summaries.items()}
        payload["ranking"] = ranking(summaries)
        print_ranking(payload["ranking"])
        total = sum(walls.values())
    out = _common.write_json(args.out, payload)
    save_figures(out, res, summary, alphas, n_tr, shown, n_seeds, args.reward_scaling)
    print(f"\nwrote {out} (+ _fig36.png, _fig37.png) ({total:.1f} s)")


if __name__ == "__main__":
    main()
