"""Held-out success of PS alone against wall-clock seconds and against rollouts, preset
by preset, on one machine.

    python benchmarks/wall_clock.py [--quick] [--presets reaching-gpu reaching]
        [--seeds 8] [--seed 1000] [--backend mjx|c] [--tasks N] --out X.json

Each preset's learners (seeds × α, ``make_batch`` from ``--seed``) run chunk by chunk
(``run_batch``, the preset's chunk size). After every chunk it records the seconds since
the start (the chunk's compile included; printed apart too), the median over learners of
PS's held-out success after the chunk's last task with its 90 % interval, the median
rollouts so far, and, where the task runs on MuJoCo's C engine, the sequential rollout
calls so far (counted on the host: on a GPU these, not rollouts, cost the time). The
reference (CMA-ES from home) is not run. The times are split into building the learner
and its tasks (``build_s``), the
chunk's compile and the run after it (``run_s``; learners/s = learners / run_s). Writes
the JSON and a PNG of both curves next to it.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402


class _Calls:
    """Counts the C engine's rollout calls (one per generation of every learner)."""

    def __init__(self):
        self.n = 0

    def __enter__(self):
        from jaxps.tasks import mujoco_sim

        self.pool, self.run = mujoco_sim._Pool, mujoco_sim._Pool.run
        outer = self

        def counted(pool, *args):
            outer.n += 1
            return outer.run(pool, *args)

        self.pool.run = counted
        return self

    def __exit__(self, *exc):
        self.pool.run = self.run


def measure(name: str, n_seeds: int, seed: int, backend: str | None, n_tasks: int | None,
            quick: bool, on_chunk_row=None) -> dict:
    """One preset's curve: a row per chunk (tasks, seconds, held-out, rollouts, calls);
    ``on_chunk_row(rows so far)`` after each chunk."""
    import numpy as np

    from jaxps import make_batch, run_batch
    from jaxps.app.presets import get_experiment
    from jaxps.app.workflow import _with_backend

    exp = _with_backend(get_experiment(name).setting(quick), backend)
    if n_tasks is not None:
        exp = dataclasses.replace(exp, config=exp.config._replace(n_train_tasks=n_tasks))
    chunk = math.gcd(exp.chunk_size, exp.config.n_train_tasks)
    t0 = time.perf_counter()
    learner = exp.build()
    batch = make_batch(learner, seed, n_seeds, exp.learner_params(learner))
    build_s = time.perf_counter() - t0
    rows, counting = [], exp.task["name"] == "reaching" and exp.task.get("backend") != "mjx"

    with _Calls() as calls:
        def on_chunk(done, state, hist):
            ev = np.asarray(hist.eval_success_rate)[:, -1]
            rows.append({"tasks": done, "seconds": time.perf_counter() - t0,
                         "heldout_median": float(np.median(ev)),
                         "heldout_interval": _common.median_interval(ev),
                         "rollouts_median": float(np.median(np.asarray(hist.rollouts).sum(1))),
                         "calls": calls.n if counting else None})
            if on_chunk_row is not None:
                on_chunk_row(rows)

        _, hist, timing = run_batch(learner, batch, chunk_size=chunk, progress=None,
                                    on_chunk=on_chunk)
    wall = time.perf_counter() - t0
    run_s = wall - build_s - timing["compile_s"]
    return {"learners": int(batch.keys.shape[0]), "n_train_tasks": exp.config.n_train_tasks,
            "tasks_at_once": exp.config.tasks_at_once, "chunk_size": chunk,
            "build_s": build_s, "compile_s": timing["compile_s"], "run_s": run_s,
            "learners_per_s": batch.keys.shape[0] / run_s, "wall_s": wall, "chunks": rows}


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/wall_clock.json")
    p.add_argument("--presets", nargs="+", default=["reaching-gpu", "reaching"])
    p.add_argument("--seeds", type=int, default=None, help="seeds (default: each preset's)")
    p.add_argument("--backend", default=None, help="reaching's simulator (mjx, c, auto)")
    p.add_argument("--tasks", type=int, default=None, help="training tasks per learner")
    args = p.parse_args(argv)
    from jaxps.app.presets import get_experiment

    results = {}
    payload = {**_common.provenance(args), "seed": args.seed, "backend": args.backend,
               "results": results}
    for name in args.presets:  # written after each preset, so a cut run keeps what it ran
        exp = get_experiment(name).setting(args.quick)
        seeds = args.seeds or exp.seeds
        def partial(rows, name=name):  # a run cut mid-preset keeps its chunks so far
            results[name] = {"chunks": rows, "complete": False}
            _common.write_json(args.out, payload)

        results[name] = measure(name, seeds, args.seed, args.backend, args.tasks, args.quick,
                                partial)
        last = results[name]["chunks"][-1]
        print(f"{name}: {last['tasks']} tasks in {results[name]['wall_s']:.1f} s (compile "
              f"{results[name]['compile_s']:.1f} s), held-out {last['heldout_median']:.2f}",
              flush=True)
        out = _common.write_json(args.out, payload)
        _figure(results, out.with_suffix(".png"))
    print(_common.table(
        [[name, r["learners"], r["tasks_at_once"], c["tasks"], c["seconds"], r["build_s"],
          r["compile_s"], c["heldout_median"], c["rollouts_median"],
          "-" if c["calls"] is None else c["calls"]]
         for name, r in results.items() for c in r["chunks"]],
        ["preset", "learners", "at once", "tasks", "seconds", "build s", "compile s",
         "held-out", "rollouts", "calls"]))
    for name, r in results.items():
        print(f"{name}: {r['learners_per_s']:.3g} learners/s ({r['learners']} learners, "
              f"{r['n_train_tasks']} tasks, {r['run_s']:.1f} s after building and compiling)")
    print(f"wrote {out}")
    return payload


def _figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for name, r in results.items():
        rows = r["chunks"]
        heldout = [c["heldout_median"] for c in rows]
        axes[0].plot([c["seconds"] for c in rows], heldout, "o-", label=name)
        axes[1].plot([c["rollouts_median"] for c in rows], heldout, "o-", label=name)
    axes[0].set_xlabel("wall-clock seconds (compile included)")
    axes[1].set_xlabel("rollouts per learner (median)")
    axes[0].set_ylabel("held-out success of PS alone (median)")
    for ax in axes:
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
