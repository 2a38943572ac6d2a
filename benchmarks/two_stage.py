"""Searches from home on reaching: CMA-ES over all of θ against the two-stage search.

    python benchmarks/two_stage.py [--quick] [--targets 96] [--generations 30 60 100] \
        [--max-generations 200] --out X.json

The search the ``reaching`` preset runs where PS knows nothing (the first task of each
opening of the grid), without a skill: on the same ``--targets`` targets (the task's own
sampler, all four openings), from home, α = 0, the task's σ₀ (0.1; the preset's searches
start with 0.07),

* ``full``: CMA-ES over all F = 28 parameters (Nλ = 13, at most ``--max-generations``
  generations, default 200), what scratch and the thesis's algorithm run from home;
* ``two_stage_G``: CMA-ES over the DMP's 7 goal offsets alone (``Task.subspace``, Nλ = 9)
  for up to G generations, then ``full`` from its best if that misses r_th
  (``jaxps.stages.subspace``; the full stage keeps its own cap).

``--quick``: 12 targets (``--targets`` sets another number).

Per variant and opening: median and mean rollouts, and the searches that end unsolved
(capped). Every variant's searches run in one jitted, vmapped call. Writes the JSON and
prints a table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import tasks  # noqa: E402
from jaxps.search import SearchParams, es_search  # noqa: E402
from jaxps.stages import regularized_objective  # noqa: E402
from jaxps.stages.base import Parts  # noqa: E402
from jaxps.stages.subspace import search_subspace  # noqa: E402
from jaxps.tasks.reaching import OPENING_CENTERS_Y, OPENING_CENTERS_Z  # noqa: E402

# the openings in the (y, z) plane, y to the right (as in the plots)
OPENINGS = ("bottom left", "bottom right", "top left", "top right")


def opening_of(targets: np.ndarray) -> np.ndarray:
    """(N,) index into OPENINGS of each target (y, z)."""
    ys, zs = np.asarray(OPENING_CENTERS_Y), np.asarray(OPENING_CENTERS_Z)
    return (np.abs(targets[:, :1] - ys).argmin(1)
            + 2 * np.abs(targets[:, 1:] - zs).argmin(1))


def searches_from_home(task, full, first_stage, keys, targets):
    """Rollouts (N,) and solved (N,) of the search from home for each target; with
    ``first_stage`` generations of the subspace search first (None: full space only)."""
    sigma, threshold = jnp.float32(task.sigma0), jnp.float32(task.reward_threshold)
    params = SearchParams(sigma)

    def one(key, tau):
        k_stage, k_full = jax.random.split(key)
        objective_fn = regularized_objective(task, tau, task.theta_home, 0.0)
        r0 = objective_fn(task.theta_home[None])[1][0]
        start, n_stage = (task.theta_home, r0, r0), jnp.int32(0)
        if first_stage is not None:
            start, n_stage = search_subspace(Parts(task, None, full, 1), first_stage, k_stage,
                                             objective_fn, start, sigma, threshold,
                                             jnp.bool_(False))
        result = full.run(k_full, objective_fn, start[0], params, threshold, start[1:],
                          start[2] >= threshold)
        return n_stage + result.n_rollouts, result.solved

    rollouts, solved = jax.jit(jax.vmap(one))(keys, targets)
    return np.asarray(rollouts), np.asarray(solved)


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/two_stage.json")
    p.add_argument("--targets", type=int, default=None, help="default 96 (quick: 12)")
    p.add_argument("--generations", type=int, nargs="*", default=[30, 60, 100],
                   help="first-stage caps G to compare")
    p.add_argument("--max-generations", type=int, default=200,
                   help="generation cap of the full-space search")
    args = p.parse_args(argv)
    n = args.targets or (12 if args.quick else 96)
    task = tasks.make("reaching", n_kernels=3, n_steps=60)
    full = es_search(task.num_params, max_generations=args.max_generations)
    targets = task.sample_train(jax.random.key(args.seed), n)
    which = opening_of(np.asarray(targets))
    keys = jax.random.split(jax.random.key(args.seed + 1), n)
    variants = {"full": None, **{f"two_stage_{g}": g for g in args.generations}}
    results, rows = {}, []
    for name, first_stage in variants.items():
        t0 = time.perf_counter()
        rollouts, solved = searches_from_home(task, full, first_stage, keys, targets)
        wall = time.perf_counter() - t0
        per = {}
        for i, opening in enumerate(OPENINGS):
            m = which == i
            per[opening] = {"n": int(m.sum()), "median": float(np.median(rollouts[m])),
                            "mean": float(np.mean(rollouts[m])), "capped": int(np.sum(~solved[m]))}
            rows.append([name, opening, per[opening]["n"], per[opening]["median"],
                         per[opening]["mean"], per[opening]["capped"]])
        results[name] = {"median": float(np.median(rollouts)), "mean": float(np.mean(rollouts)),
                         "capped": int(np.sum(~solved)), "per_opening": per, "wall_s": wall}
        rows.append([name, "all", n, results[name]["median"], results[name]["mean"],
                     results[name]["capped"]])
        print(f"  {name}: median {results[name]['median']:.0f}, mean {results[name]['mean']:.0f}"
              f", capped {results[name]['capped']} ({wall:.0f} s)", flush=True)
    payload = {**_common.provenance(args), "n_targets": n, "sigma0": task.sigma0,
               "max_generations": args.max_generations, "results": results}
    out = _common.write_json(args.out, payload)
    print(_common.table(rows, ["variant", "opening", "targets", "median rollouts",
                               "mean rollouts", "capped"], args.markdown))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
