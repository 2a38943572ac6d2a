"""The strongest simple baseline: a search from the θ* of the nearest solved task.

    python benchmarks/transfer_baseline.py --run OUT --seed S --out X.json
    python benchmarks/transfer_baseline.py --experiment NAME [--quick] [--seeds N] \
        --seed S --out X.json

``OUT`` is the folder of a finished ``jaxps run NAME --seed S [--quick]`` (with its
reference); with ``--experiment`` that run is made first, into ``X.json.run/``. On the
training tasks its learners trained on (``history.npz``'s ``tau``: for a preset that
chooses its targets, the chosen ones) and its held-out tasks, the baseline is the
thesis's plan with the reference's search (CMA-ES, the task's σ₀) and the
nearest-neighbour skill (``nearest_skill``: θ_PS is the θ* of the nearest solved task,
home before the first), at the run's last α. Per seed: its total rollouts against the
run's reference (CMA-ES from home on the same tasks) and against PS's; the table gives
the medians, the ratios with their 90 % bootstrap intervals over seeds
(``ratio_interval``) and the held-out success of each skill alone.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import make_batch, make_params, run_batch  # noqa: E402
from jaxps.app.presets import THESIS, get_experiment  # noqa: E402
from jaxps.app.report import ratio_with_interval  # noqa: E402
from jaxps.app.workflow import run_experiment  # noqa: E402


def baseline_experiment(exp):
    """The experiment's nearest-θ* baseline: the thesis's plan, the reference's search,
    the nearest-neighbour skill over every training task, uniform targets."""
    return dataclasses.replace(
        exp, skill={"name": "nearest", "capacity": exp.config.n_train_tasks}, plan=THESIS,
        search=exp.reference or exp.search, params={},
        config=exp.config._replace(n_candidates=1))


def main(argv=None) -> dict:
    p = _common.parser(__doc__.splitlines()[0], "results/transfer_baseline.json")
    p.add_argument("--run", help="the output folder of a finished jaxps run")
    p.add_argument("--experiment", help="make that run first (jaxps run EXPERIMENT)")
    p.add_argument("--seeds", type=int, default=None, help="with --experiment")
    args = p.parse_args(argv)
    if (args.run is None) == (args.experiment is None):
        p.error("give --run OUT (a finished run) or --experiment NAME (run it first)")
    run = Path(args.run or f"{args.out}.run")
    if args.experiment is not None:
        run_experiment(args.experiment, quick=args.quick, n_seeds=args.seeds, out_dir=run,
                       seed=args.seed, progress=False, overwrite=True)
    summary = json.loads((run / "summary.json").read_text())
    history = np.load(run / "history.npz")
    if "scratch_rollouts" not in history:
        p.error(f"{run} holds no reference (run jaxps run without --no-reference)")
    exp = get_experiment(summary["experiment"]).setting(bool(summary["quick"]))
    n_seeds, n_alphas = summary["n_seeds"], len(summary["alphas"])
    baseline = baseline_experiment(exp)
    learner = baseline.build()
    batch = make_batch(learner, args.seed, n_seeds,
                       make_params(learner, alpha=summary["alphas"][-1]))
    taus = history["tau"][n_alphas - 1::n_alphas]  # the last α's learners, per seed
    batch = batch._replace(taus=jnp.asarray(taus))
    t0 = time.perf_counter()
    _, hist, _ = run_batch(learner, batch, exp.chunk_size, progress=None)
    wall = time.perf_counter() - t0
    nearest = hist.rollouts.sum(axis=1)
    reference = history["scratch_rollouts"].sum(axis=1)
    ps = history["rollouts"][n_alphas - 1::n_alphas].sum(axis=1)
    payload = {
        **_common.provenance(args), "run": str(run), "experiment": exp.name,
        "n_seeds": n_seeds, "seed": args.seed, "alpha": summary["alphas"][-1],
        "n_train_tasks": int(taus.shape[1]), "wall_s": wall,
        "total_nearest": float(np.median(nearest)), "total_ps": float(np.median(ps)),
        "total_reference": float(np.median(reference)),
        "reference_over_nearest": ratio_with_interval(reference, nearest),
        "nearest_over_ps": ratio_with_interval(nearest, ps),
        "held_out_nearest": float(np.median(hist.eval_success_rate[:, -1])),
        "held_out_ps": float(np.median(history["eval_success_rate"][n_alphas - 1::n_alphas,
                                                                     -1])),
        "per_seed": {"nearest": nearest.tolist(), "ps": ps.tolist(),
                     "reference": reference.tolist()}}
    _common.write_json(args.out, payload)
    print(_common.table(
        [[exp.name, payload["total_reference"], payload["total_nearest"], payload["total_ps"],
          _ratio(payload["reference_over_nearest"]), _ratio(payload["nearest_over_ps"]),
          payload["held_out_nearest"], payload["held_out_ps"]]],
        ["experiment", "CMA-ES from home", "from the nearest θ*", "with PS",
         "from home / from the nearest θ*", "from the nearest θ* / with PS",
         "held-out, nearest alone", "held-out, PS alone"]))
    return payload


def _ratio(r) -> str:
    ratio, ci = r
    return f"{ratio:.1f}" + ("" if ci is None else f" [{ci[0]:.1f}, {ci[1]:.1f}]")


if __name__ == "__main__":
    main()
