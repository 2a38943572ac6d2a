"""Bootstrapping on the MJX reaching task, small enough for a CPU: one learner's curve.

    python benchmarks/reaching_cpu_check.py --out results/reaching_cpu.json \
        [--tasks 50] [--eval-tasks 20] [--max-generations 60] [--scratch] [--skill PATH]

The ``reaching`` preset (α = 1e-3, Nλ = 13, F = 28, T = 60) for ``--seeds`` learners
(default 1) with a lower generation cap, so that it runs on a 2-core CPU in minutes. Writes
per training task the rollouts, the held-out mean hand error and success rate of PS alone;
with ``--scratch`` also CMA-ES from the home posture on the same tasks (the slow part on a
CPU: every task runs to the cap) and the comparison over the last 20 tasks. ``--skill``
saves the first learner's skill (``jaxps.load_skill``; notebook 04 reads
``docs/reaching_skill.npz``). Next to the JSON it draws reaching_paths.png (PS-alone hand
paths on the held-out targets, Fig. 3.2 style) and, where OpenGL works, reaching_frame.png.
The full setting is ``jaxps run reaching`` on a GPU.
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

from jaxps import (  # noqa: E402
    get_experiment,
    io,
    make_batch,
    make_learner,
    make_params,
    run_batch,
    run_scratch,
)
from jaxps.experiments import reaching_outputs, tail_comparison  # noqa: E402


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/reaching_cpu.json")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--tasks", type=int, default=None, help="default 50 (quick: 6)")
    p.add_argument("--eval-tasks", type=int, default=None, help="default 20 (quick: 4)")
    p.add_argument("--max-generations", type=int, default=None, help="default 60 (quick: 25)")
    p.add_argument("--scratch", action="store_true", help="also CMA-ES from home (slow)")
    p.add_argument("--skill", default=None, help="save the first learner's skill here")
    args = p.parse_args(argv)
    for name, full, quick in (("tasks", 50, 6), ("eval_tasks", 20, 4),
                              ("max_generations", 60, 25)):
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else full)
    exp = get_experiment("reaching")
    config = exp.config._replace(n_train_tasks=args.tasks, n_eval_tasks=args.eval_tasks,
                                 max_generations=args.max_generations)
    task = exp.make_task()
    learner = make_learner(task, config)
    batch = make_batch(learner, args.seed, args.seeds,
                       make_params(task, alpha=jnp.asarray(exp.alphas), ridge=exp.ridge))
    chunk = 10 if args.tasks % 10 == 0 else None
    state, hist, timing = run_batch(learner, batch, chunk)
    rollouts = np.asarray(hist.rollouts)
    payload = {
        **_common.provenance(args),
        "n_learners": int(batch.keys.shape[0]),
        "learner_config": config._asdict(),
        "pop_size": int(learner.pop_size),
        "timing": timing,
        "rollouts": rollouts.tolist(),
        "consolidated": np.asarray(hist.consolidated).tolist(),
        "eval_error": np.asarray(hist.eval_error).tolist(),
        "eval_success_rate": np.asarray(hist.eval_success_rate).tolist(),
    }
    if args.skill:
        io.save_skill(args.skill, learner, jax.tree.map(lambda x: x[0], state),
                      name="reaching", extra={"command": payload["command"],
                                              "max_generations": args.max_generations})
    if args.scratch:
        t0 = time.perf_counter()
        scratch = run_scratch(learner, batch, len(exp.alphas), args.seed)
        ref = scratch.n_rollouts
        payload.update(scratch_wall_s=time.perf_counter() - t0, scratch_rollouts=ref.tolist(),
                       scratch_solved=scratch.solved.tolist(),
                       **tail_comparison(rollouts, ref))
    out = _common.write_json(args.out, payload)
    reaching_outputs(out.parent, learner, state, batch)
    rows = [[i + 1, int(np.median(rollouts[:, i])), float(np.median(hist.eval_error[:, i])),
             float(np.median(hist.eval_success_rate[:, i]))] for i in range(args.tasks)]
    print(_common.table(rows, ["task", "rollouts", "held-out error [m]", "held-out success"]))
    if args.scratch:
        ps, ref = payload["tail_median_rollouts"], payload["scratch_tail_median_rollouts"]
        print(f"last {payload['tail_tasks']} tasks: median rollouts {ps:g} with PS, "
              f"{ref:g} from scratch (ratio {payload['tail_ratio_ps_over_scratch']:.3f})")
    print(f"{timing['wall_s']:.0f} s (compile {timing['compile_s']:.0f} s); wrote {out}")


if __name__ == "__main__":
    main()
