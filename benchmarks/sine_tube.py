"""The thesis's Fig. 3.5: ‖W_out‖ and tube MAE of an OS-ELM fed random or closest solutions.

    python benchmarks/sine_tube.py [--quick] [--seeds N] --out results/sine_tube.json

Writes the JSON (medians over seeds: ``w_out_norm[condition][omega][gamma]``,
``mae[condition][omega][gamma]``), a PNG with the four heatmaps next to it, and prints
the tables. The whole grid is one jitted, vmapped call in float64.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import plot  # noqa: E402
from jaxps.studies import sine_tube  # noqa: E402


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/sine_tube.json")
    p.add_argument("--seeds", type=int, default=None, help="default 10 (quick: 3)")
    args = p.parse_args(argv)
    n_seeds = args.seeds or (3 if args.quick else 10)
    gammas, omegas = sine_tube.GAMMAS, sine_tube.OMEGAS
    t0 = time.perf_counter()
    res = sine_tube.run_grid(args.seed, n_seeds, gammas, omegas)
    wall = time.perf_counter() - t0
    med_w = np.median(res.w_out_norm, axis=-1)  # (2, |ω|, |γ|)
    med_e = np.median(res.mae, axis=-1)

    def nested(a):
        return {c: {f"{w:g}": {f"{g:g}": float(a[ci, oi, gi]) for gi, g in enumerate(gammas)}
                    for oi, w in enumerate(omegas)} for ci, c in enumerate(sine_tube.CONDITIONS)}

    payload = {
        **_common.provenance(args),
        "wall_s": wall,
        "n_seeds": n_seeds,
        "config": sine_tube.SineTubeConfig()._asdict(),
        "gammas": list(gammas),
        "omegas": list(omegas),
        "w_out_norm": nested(med_w),
        "mae": nested(med_e),
    }
    out = _common.write_json(args.out, payload)

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ci, cond in enumerate(sine_tube.CONDITIONS):
        plot.plot_heatmap(axes[0, ci], med_w[ci].T, [f"{g:g}" for g in gammas], omegas,
                          "ridge γ", "tube size ω", log=True)
        axes[0, ci].set_title(f"‖W_out‖, {cond} solution")
        plot.plot_heatmap(axes[1, ci], med_e[ci].T, [f"{g:g}" for g in gammas], omegas,
                          "ridge γ", "tube size ω", fmt="{:.1e}")
        axes[1, ci].set_title(f"MAE to the tube, {cond} solution")
    fig.suptitle(f"Sine tube (the thesis's Fig. 3.5), median of {n_seeds} seeds")
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)

    for name, arr in (("||W_out||", med_w), ("MAE", med_e)):
        for ci, cond in enumerate(sine_tube.CONDITIONS):
            rows = [[f"{g:g}", *[float(arr[ci, oi, gi]) for oi in range(len(omegas))]]
                    for gi, g in enumerate(gammas)]
            print(f"\n{name}, {cond} solution (rows γ, columns ω)")
            print(_common.table(rows, ["γ \\ ω", *[f"{w:g}" for w in omegas]]))
    print(f"\nwrote {out} and {out.with_suffix('.png')} ({wall:.1f} s)")


if __name__ == "__main__":
    main()
