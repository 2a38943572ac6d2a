"""Search the sine tube's open settings for one that meets all of the thesis's statements.

    python benchmarks/sine_tube_settings.py [--quick] [--seeds N] --out X.json

The thesis (Sec. 3.3, Fig. 3.5) gives N_H = 300, N_train = 100 and sin(40τ), but not the
range of τ nor the scale of the ELM's random projection (W_inp, b ~ U(−s, s) on τ scaled
to [−1, 1]). For every (τ range, s) of the grid this runs the whole study (2 conditions ×
4 ω × 4 γ × seeds, one jitted call, float64) and checks the thesis's statements on the
medians over seeds:

* S1 ``mae_below_1e-3``: MAE < 1e-3 for γ = 1e-5 … 1e-7, both conditions, every ω;
* S2 ``random_overfits``: γ = 1e-9, ω ≥ 0.1: random solutions MAE ≥ 1 ("1.99 and more");
* S3 ``closest_does_not``: there, closest solutions ≥ 10× lower MAE than random;
* S4 ``w_out_lower``: ‖W_out‖ lower for closest solutions at γ ≤ 1e-5, every ω;
* S5 ``underfit_alike``: at γ = 0.1 the two conditions' MAE within a factor 3.

An activation other than the sigmoid is not searched: tanh(x) = 2 σ(2x) − 1 is a sigmoid
at twice the scale plus a constant, which the scale axis and the readout already cover.
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps.studies import sine_tube  # noqa: E402

GAMMAS = (1e-1, 1e-5, 1e-7, 1e-9)
OMEGAS = sine_tube.OMEGAS


def checks(mae, w_out) -> dict:
    """The five statements on medians (2 conditions, |ω|, |γ|) of MAE and ‖W_out‖."""
    g = {v: i for i, v in enumerate(GAMMAS)}
    wide = [i for i, w in enumerate(OMEGAS) if w >= 0.1]
    mid = mae[:, :, [g[1e-5], g[1e-7]]]
    low_r, low_c = mae[0, wide, g[1e-9]], mae[1, wide, g[1e-9]]
    small_gamma = [g[1e-5], g[1e-7], g[1e-9]]
    hi_r, hi_c = mae[0, :, g[1e-1]], mae[1, :, g[1e-1]]
    return {
        "worst_mae_gamma_1e-5_1e-7": float(mid.max()),
        "mae_below_1e-3": bool(mid.max() < 1e-3),
        "random_overfits": bool(low_r.min() >= 1.0),
        "closest_does_not": bool(np.all(low_c * 10 <= low_r)),
        "w_out_lower": bool(np.all(w_out[1][:, small_gamma] < w_out[0][:, small_gamma])),
        "underfit_alike": bool(np.all(np.maximum(hi_r, hi_c) <= 3 * np.minimum(hi_r, hi_c))),
    }


STATEMENTS = ("mae_below_1e-3", "random_overfits", "closest_does_not", "w_out_lower",
              "underfit_alike")


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0], "results/sine_tube_settings.json")
    p.add_argument("--tau-highs", type=float, nargs="*", default=None,
                   help="τ ranges [0, x] (default 1 0.5 0.25; quick 1 0.5)")
    p.add_argument("--scales", type=float, nargs="*", default=None,
                   help="projection scales s (default 2 4 10 20 30 60 120; quick 30 60)")
    p.add_argument("--seeds", type=int, default=None, help="default 5 (quick: 3)")
    args = p.parse_args(argv)
    n_seeds = args.seeds or (3 if args.quick else 5)
    tau_highs = args.tau_highs or ((1.0, 0.5) if args.quick else (1.0, 0.5, 0.25))
    scales = args.scales or ((30.0, 60.0) if args.quick else (2.0, 4.0, 10.0, 20.0, 30.0, 60.0,
                                                                 120.0))
    records, rows = [], []
    t0 = time.perf_counter()
    for tau_high, scale in itertools.product(tau_highs, scales):
        cfg = sine_tube.SineTubeConfig(input_scale=scale, bias_scale=scale, tau_high=tau_high)
        res = sine_tube.run_grid(args.seed, n_seeds, GAMMAS, OMEGAS, cfg)
        mae, w_out = np.median(res.mae, axis=-1), np.median(res.w_out_norm, axis=-1)
        c = checks(mae, w_out)
        records.append({"tau_high": tau_high, "scale": scale, **c,
                        "mae_median": mae.tolist(), "w_out_median": w_out.tolist()})
        periods = 40 * tau_high / (2 * np.pi)
        rows.append([f"[0, {tau_high:g}] ({periods:.1f} periods)", f"{scale:g}",
                     f"{c['worst_mae_gamma_1e-5_1e-7']:.1e}",
                     *["yes" if c[s] else "no" for s in STATEMENTS],
                     sum(c[s] for s in STATEMENTS)])
    payload = {**_common.provenance(args), "n_seeds": n_seeds, "gammas": GAMMAS,
               "omegas": OMEGAS, "wall_s": time.perf_counter() - t0, "results": records}
    print(f"wrote {_common.write_json(args.out, payload)} ({payload['wall_s']:.0f} s)")
    print(_common.table(rows, ["τ range", "scale s", "worst MAE γ 1e-5…1e-7", "S1", "S2",
                               "S3", "S4", "S5", "met"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
