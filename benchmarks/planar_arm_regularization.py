"""Seed Fig. 3.6, 3.7 and Table 3.1: regularization of reward on the 10-DOF planar arm.

    python benchmarks/planar_arm_regularization.py [--quick] --out results/arm_reg.json

Writes the JSON (``table[alpha] = {solution_variance, optimization_error,
generalization_error, w_out_norm}`` for N_tr = 8, plus the full (α, N_tr) grids), a PNG
with the Fig. 3.7 heatmaps and a PNG with ten optimized postures per α (Fig. 3.6), and
prints Table 3.1. All α × seeds cells are one jitted, vmapped call.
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


def main(argv=None):
    args = _common.parser(__doc__.splitlines()[0], "results/arm_regularization.json").parse_args(
        argv)
    n_seeds = 3 if args.quick else 10
    config = study.ArmStudyConfig(generations=100 if args.quick else 200)
    alphas = study.ALPHAS
    t0 = time.perf_counter()
    res = study.run_grid(args.seed, n_seeds, alphas, config)
    wall = time.perf_counter() - t0
    n_tr = np.arange(1, config.n_train_max + 1)
    shown = n_tr >= 3  # the seed's Fig. 3.7 shows N_tr = 3..8
    gen = np.median(res.generalization_error, axis=1)  # (|α|, N_tr)
    wout = np.median(res.w_out_norm, axis=1)
    table = {
        f"{a:g}": {
            "solution_variance": float(np.median(res.solution_variance[i])),
            "optimization_error": float(np.median(res.optimization_error[i])),
            "generalization_error": float(gen[i, -1]),
            "w_out_norm": float(wout[i, -1]),
        }
        for i, a in enumerate(alphas)
    }
    payload = {
        **_common.provenance(args),
        "wall_s": wall,
        "n_seeds": n_seeds,
        "config": config._asdict(),
        "alphas": list(alphas),
        "n_train": n_tr[shown].tolist(),
        "generalization_error": {f"{a:g}": gen[i, shown].tolist() for i, a in enumerate(alphas)},
        "w_out_norm": {f"{a:g}": wout[i, shown].tolist() for i, a in enumerate(alphas)},
        "table": table,
    }
    out = _common.write_json(args.out, payload)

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
    fig.suptitle(f"Planar arm (seed Fig. 3.7), median of {n_seeds} seeds")
    fig.tight_layout()
    fig.savefig(out.with_name(out.stem + "_fig37.png"), dpi=110)
    plt.close(fig)

    lengths = jnp.full((10,), 0.1)
    fig, axes = plt.subplots(1, len(alphas), figsize=(3.2 * len(alphas), 3.6), sharey=True)
    for i, (ax, a) in enumerate(zip(axes, alphas, strict=True)):
        xy = np.stack([np.asarray(joint_positions(jnp.asarray(th), lengths))
                       for th in res.repeat_solutions[i, 0]])
        plot.plot_arm_postures(ax, xy, target=study.SPREAD_TARGET, alpha=0.5)
        ax.set_title(f"α = {a:g}")
    fig.suptitle("Ten optimized postures for one target (seed Fig. 3.6)")
    fig.tight_layout()
    fig.savefig(out.with_name(out.stem + "_fig36.png"), dpi=110)
    plt.close(fig)

    rows = [[a, v["solution_variance"], v["optimization_error"], v["generalization_error"],
             v["w_out_norm"]] for a, v in table.items()]
    print("Table 3.1 (N_tr = 8)")
    print(_common.table(rows, ["alpha", "solution var [rad^2]", "optimization err [m]",
                               "generalization err [m]", "||W_out||"]))
    print(f"\nwrote {out} (+ _fig36.png, _fig37.png) ({wall:.1f} s)")


if __name__ == "__main__":
    main()
