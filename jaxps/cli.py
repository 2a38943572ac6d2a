"""Command line: ``jaxps list`` and ``jaxps run NAME [--quick] [--seeds N] [--out DIR]``."""

from __future__ import annotations

import argparse
import os
import sys


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no traceback
        self.exit(2, f"jaxps: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxps", description="Bootstrapping parameterized skills in JAX.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="name the experiments")
    run = sub.add_parser("run", help="run an experiment")
    run.add_argument("name", help="experiment name (see `jaxps list`)")
    run.add_argument("--quick", action="store_true", help="small setting (CPU, minutes)")
    run.add_argument("--seeds", type=int, default=None, help="number of seeds")
    run.add_argument("--seed", type=int, default=0, help="root random seed")
    run.add_argument("--out", default=None, help="output folder (default results/NAME)")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                     help="tasks per chunk, checkpointed to OUT/checkpoint.npz after each")
    run.add_argument("--resume", action="store_true",
                     help="continue from OUT/checkpoint.npz (error if it is missing)")
    run.add_argument("--devices", default=None, metavar="all|N",
                     help="shard the learners over all (or the first N) devices")
    run.add_argument("--backend", default=None, choices=["auto", "mjx", "c"],
                     help="simulator of MuJoCo tasks: MJX (GPU), MuJoCo's C engine (CPU), "
                          "auto = C on a CPU, MJX on a GPU (default)")
    run.add_argument("--efficient", action="store_true",
                     help="turn on the warm-start options that pay (adaptive sigma0, start "
                          "from home, restarts; see benchmarks/README.md)")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from jaxps import experiments, workflow

    if args.command == "list":
        for name, exp in sorted(experiments.EXPERIMENTS.items()):
            print(f"{name:16s} {exp.description}")
        return 0
    if args.name not in experiments.EXPERIMENTS:
        known = ", ".join(sorted(experiments.EXPERIMENTS))
        print(f"jaxps: error: unknown experiment {args.name!r}; known: {known}", file=sys.stderr)
        return 2
    if args.seeds is not None and args.seeds <= 0:
        print(f"jaxps: error: --seeds must be positive, got {args.seeds}", file=sys.stderr)
        return 2
    devices = args.devices
    if devices is not None and devices != "all":
        if not devices.isdigit() or int(devices) <= 0:
            print(f"jaxps: error: --devices must be 'all' or a positive integer, got {devices!r}",
                  file=sys.stderr)
            return 2
        devices = int(devices)
    out = args.out or f"results/{args.name}{'-quick' if args.quick else ''}"
    try:
        workflow.run_experiment(args.name, quick=args.quick, n_seeds=args.seeds,
                                   out_dir=out, seed=args.seed, progress=not args.quiet,
                                   checkpoint_every=args.checkpoint_every, resume=args.resume,
                                   devices=devices, backend=args.backend,
                                   efficient=args.efficient)
    except (ValueError, TypeError) as err:
        if os.environ.get("JAXPS_DEBUG"):
            raise
        print(f"jaxps: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
