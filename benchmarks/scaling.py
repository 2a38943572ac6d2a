"""Learners per second: against the number of learners on one device (where does it
saturate?) and against the number of devices (``jax.sharding`` over the learner axis).

    python benchmarks/scaling.py [--quick] [--task planar-arm|reaching] --out X.json

``learners`` sweep: batches of B learners on all visible devices, each learner running the
experiment's first ``--tasks`` training tasks; learners/s = B / wall time (compile
excluded: one warm-up call per shape). ``devices`` sweep: the same B learners on 1, 2, 4
(8) devices; on a CPU machine the devices are simulated with
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` in a subprocess per count. Results
of every device count are compared with the 1-device run (max |Δ| of r_opt, and whether
the rollout counts are identical).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402


def measure(task_name: str, n_learners: int, n_tasks: int, devices, quick: bool, seed: int):
    """(learners/s, rollouts (B, N), r_opt (B, N)) of n_learners learners on ``devices``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxps import make_batch, make_params, run_batch
    from jaxps.app.presets import get_experiment

    exp = get_experiment(task_name)
    setting = exp.setting(quick)
    learner = dataclasses.replace(
        setting, config=setting.config._replace(n_train_tasks=n_tasks)).build()
    n_alpha = len(exp.alphas)
    n_seeds = -(-n_learners // n_alpha)
    batch = make_batch(learner, seed, n_seeds, make_params(learner, alpha=jnp.asarray(exp.alphas),
                                                           **exp.params))
    batch = jax.tree.map(lambda x: x[:n_learners], batch)
    run_batch(learner, batch, progress=None, devices=devices)  # compile
    t0 = time.perf_counter()
    _, hist, _ = run_batch(learner, batch, progress=None, devices=devices)
    wall = time.perf_counter() - t0
    return n_learners / wall, np.asarray(hist.rollouts), np.asarray(hist.r_opt)


def child(args):
    """Run one device-count measurement and print it as JSON (used by the devices sweep)."""
    import jax
    import numpy as np

    lps, rollouts, r_opt = measure(args.task, args.learners, args.tasks, "all", args.quick,
                                   args.seed)
    print("RESULT " + json.dumps({"devices": jax.device_count(), "learners_per_s": lps,
                                  "rollouts": rollouts.tolist(),
                                  "r_opt": np.asarray(r_opt, float).tolist()}))


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/scaling.json")
    p.add_argument("--task", default="planar-arm", choices=["planar-arm", "reaching"])
    p.add_argument("--tasks", type=int, default=None, help="training tasks per learner")
    p.add_argument("--learners", type=int, default=None, help="learners of the devices sweep")
    p.add_argument("--sizes", type=int, nargs="*", default=None, help="learner batch sizes")
    p.add_argument("--device-counts", type=int, nargs="*", default=None)
    p.add_argument("--child", action="store_true", help=argparse_hidden())
    args = p.parse_args(argv)
    args.tasks = args.tasks or (10 if args.quick else 30)
    args.learners = args.learners or (6 if args.quick else 64)
    if args.child:
        return child(args)
    import jax
    import numpy as np

    sizes = args.sizes or ([4, 16] if args.quick else [8, 32, 128, 512, 2048, 8192])
    on_cpu = jax.devices()[0].platform == "cpu"
    counts = args.device_counts or ([1, 2, 4] if (args.quick or on_cpu) else
                                    sorted({1, 2, 4, 8, jax.device_count()} &
                                           set(range(1, jax.device_count() + 1))))
    learners, devices = {}, {}

    def write():  # after every measurement, so a cut run keeps what it measured
        return _common.write_json(args.out, {
            **_common.provenance(args), "task": args.task, "tasks_per_learner": args.tasks,
            "simulated_devices": on_cpu, "learners_per_s": learners,
            "devices_sweep_learners": args.learners, "devices": devices})

    for b in sizes:
        learners[b] = measure(args.task, b, args.tasks, "all", args.quick, args.seed)[0]
        print(f"  {b} learners: {learners[b]:.1f} learners/s", flush=True)
        write()

    base = None
    for n in counts:
        env = dict(os.environ)
        if on_cpu:
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                                f" --xla_force_host_platform_device_count={n}").strip()
        else:
            env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(n))
        cmd = [sys.executable, __file__, "--child", "--task", args.task, "--tasks",
               str(args.tasks), "--learners", str(args.learners), "--seed", str(args.seed)]
        if args.quick:
            cmd.append("--quick")
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"device count {n}: the child run failed")
        res = json.loads(line[len("RESULT "):])
        if base is None:
            base = res
        devices[n] = {
            "learners_per_s": res["learners_per_s"],
            "speedup": res["learners_per_s"] / base["learners_per_s"],
            "parallel_efficiency": res["learners_per_s"] / base["learners_per_s"] / n,
            "rollouts_identical_to_1_device": res["rollouts"] == base["rollouts"],
            "max_abs_diff_r_opt": float(np.max(np.abs(np.asarray(res["r_opt"]) -
                                                      np.asarray(base["r_opt"])))),
        }
        print(f"  {n} devices: {res['learners_per_s']:.1f} learners/s", flush=True)

    out = write()
    print(_common.table([[b, v] for b, v in learners.items()], ["learners", "learners/s"]))
    print(_common.table([[n, d["learners_per_s"], d["parallel_efficiency"],
                          d["rollouts_identical_to_1_device"], d["max_abs_diff_r_opt"]]
                         for n, d in devices.items()],
                        ["devices", "learners/s", "efficiency", "same rollouts", "max |Δr_opt|"]))
    print(f"wrote {out}")


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


if __name__ == "__main__":
    main()
