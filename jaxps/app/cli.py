"""Command line: ``jaxps list`` and ``jaxps run NAME [--quick] [--seeds N] [--out DIR] ...``.

Parsing and checking the flags imports nothing heavy (``--help`` is instant); JAX, MuJoCo
and the experiments are imported only to run one. Every error is one line on stderr and
exit status 2 (``JAXPS_DEBUG=1`` shows the traceback).
"""

from __future__ import annotations

import argparse
import os
import re
import sys

VERSION = "0.2.0"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no traceback
        self.exit(2, f"jaxps: error: {message}\n")


def _positive(flag: str, limit: int):
    def parse(text: str) -> int:
        if not text.isascii() or not text.isdigit() or int(text) < 1:
            raise argparse.ArgumentTypeError(f"{flag} must be a positive integer, got {text!r}")
        if int(text) > limit:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {limit:,}, got {text}")
        return int(text)

    return parse


def _seed(text: str) -> int:
    if not re.fullmatch(r"-?[0-9]+", text) or not 0 <= int(text) < 2**31:
        raise argparse.ArgumentTypeError(f"--seed must be an integer in [0, 2^31), got {text!r}")
    return int(text)


def _devices(text: str):
    if text == "all":
        return text
    return _positive("--devices", 4096)(text)


def _out(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("--out must name a folder, got an empty string")
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxps", description="Bootstrapping parameterized skills in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxps {VERSION}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.add_parser("list", help="name the experiments")
    run = sub.add_parser("run", help="run an experiment")
    run.add_argument("name", help="experiment name (see `jaxps list`)")
    run.add_argument("--quick", action="store_true", help="small setting (CPU, minutes)")
    run.add_argument("--seeds", type=_positive("--seeds", 100_000), default=None,
                     help="number of seeds (learners = seeds x conditions)")
    run.add_argument("--seed", type=_seed, default=0, help="root random seed")
    run.add_argument("--out", type=_out, default=None,
                     help="output folder (default results/NAME, results/NAME-quick with "
                          "--quick)")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument("--checkpoint-every", type=_positive("--checkpoint-every", 10**6),
                     default=None, metavar="N",
                     help="tasks per chunk, checkpointed to OUT/checkpoint.npz after each")
    again = run.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue from OUT/checkpoint.npz (error if it is missing)")
    again.add_argument("--overwrite", action="store_true",
                       help="replace the run OUT holds (without it a used OUT is refused)")
    run.add_argument("--no-reference", action="store_true",
                     help="skip the reference (the search from home on the same tasks); "
                          "scratch/PS is then unknown")
    run.add_argument("--devices", type=_devices, default=None, metavar="all|N",
                     help="shard the learners over all (or the first N) devices")
    run.add_argument("--backend", default=None, choices=["auto", "mjx", "c"],
                     help="simulator of MuJoCo tasks: MJX (GPU), MuJoCo's C engine (CPU), "
                          "auto = C on a CPU, MJX on a GPU (default)")
    run.add_argument("--efficient", action="store_true",
                     help="run the experiment's efficient variant (planar-arm: "
                          "planar-arm-efficient; reaching is the efficient plan already)")
    run.add_argument("--distributed", action="store_true",
                     help="one of several processes (hosts): jax.distributed from SLURM or "
                          "JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID; "
                          "process 0 writes")
    run.add_argument("--distributed-timeout", type=_positive("--distributed-timeout", 86_400),
                     default=60, metavar="SECONDS",
                     help="with --distributed: exit (status 2) when the job has not started "
                          "within SECONDS (default 60)")
    _show_parser(sub)
    _export_parser(sub)
    return parser


# Messages of the library that speak in Python names, in the CLI's flags: an argument's
# name as a whole word (not inside another name such as n_seeds), or a phrase.
FLAG_NAMES = {r"\bcheckpoint_every\b": "--checkpoint-every", r"\bseeds\b": "--seeds",
              r"\bdevices=": "--devices ", r"\bresume needs out_dir\b": "--resume needs --out"}


def _flags(message: str) -> str:
    for name, flag in FLAG_NAMES.items():
        message = re.sub(rf"(?<![-\w.]){name}", flag, message)
    return message


def _run(args) -> int:
    from jaxps.app import environment

    environment.start_jax()
    if args.distributed:
        from jaxps import distributed

        index, count = distributed.initialize(args.distributed_timeout)
        if index:
            print(f"jaxps: process {index} of {count} joined; process 0 reports", flush=True)
    from jaxps.app import presets as experiments
    from jaxps.app import workflow

    if args.name not in experiments.EXPERIMENTS:
        known = ", ".join(sorted(experiments.EXPERIMENTS))
        raise ValueError(f"unknown experiment {args.name!r}; known: {known}")
    if experiments.EXPERIMENTS[args.name].task["name"] in environment.MUJOCO_TASKS:
        environment.check_mujoco_gl()
    out = args.out or f"results/{args.name}{'-quick' if args.quick else ''}"
    workflow.run_experiment(args.name, quick=args.quick, n_seeds=args.seeds, out_dir=out,
                            seed=args.seed, progress=not args.quiet,
                            checkpoint_every=args.checkpoint_every, resume=args.resume,
                            devices=args.devices, backend=args.backend,
                            efficient=args.efficient, distributed=args.distributed,
                            reference=not args.no_reference, overwrite=args.overwrite)
    return 0


# `jaxps show` and `jaxps export` (jaxps.app.show, jaxps.app.export) -------------------


def _real(flag: str, low: float = -1e9, high: float = 1e9, open_low: bool = False):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (low < value if open_low else low <= value) or not value <= high:
            raise argparse.ArgumentTypeError(
                f"{flag} must be a number in {'(' if open_low else '['}{low:g}, {high:g}], "
                f"got {text!r}")
        return value

    return parse


def _show_parser(sub) -> None:
    show = sub.add_parser("show", help="animate and plot what a learned skill does")
    show.add_argument("out", help="folder of a run: reads OUT/skill.npz, writes into OUT")
    show.add_argument("--tau", type=_real("--tau"), nargs="+", action="extend", default=None,
                      metavar="X", help="targets, E numbers each (E = 2: --tau X Y [X Y ...])")
    show.add_argument("--n", type=_positive("--n", 16), default=4,
                      help="targets spread over the task's held-out targets without --tau")
    show.add_argument("--format", choices=["gif", "mp4"], default="gif",
                      help="animation file (mp4 needs ffmpeg)")


def _export_parser(sub) -> None:
    export = sub.add_parser("export", help="write the joint trajectory of PS(tau)")
    export.add_argument("skill", help="a skill file (skill.npz)")
    export.add_argument("--tau", type=_real("--tau"), nargs="+", required=True, metavar="X",
                        help="the task, E numbers (E = 2: --tau X Y)")
    export.add_argument("--rate", type=_real("--rate", 0.0, 1e5, open_low=True),
                        default=None, metavar="HZ",
                        help="samples per second of a DMP trajectory (reaching); a static "
                             "posture (planar arm) needs none")
    export.add_argument("--out", type=_out, default=None, metavar="FILE",
                        help="FILE.csv or FILE.json (default: CSV on stdout)")


def _show(args) -> int:
    from jaxps.app import show

    return show.main(args)


def _export(args) -> int:
    from jaxps.app import export

    return export.main(args)


def _resume_command(argv) -> str:
    """The command line that continues this run: its flags, ``--resume`` for
    ``--overwrite``."""
    import shlex

    kept = [a for a in argv if a not in ("--resume", "--overwrite")]
    return "jaxps " + shlex.join([*kept, "--resume"])


def _stopped(err, argv, prefix: str, verb: str) -> None:
    """One line on stderr: why the run stopped, what was kept, how to go on."""
    hint = f"; {verb} with: {_resume_command(argv)}" if err.resumable else ""
    print(f"jaxps: {prefix}{err}{hint}", file=sys.stderr)


def _release_stdout() -> None:
    """A stdout that cannot take what is left in its buffer (a closed pipe, a full disk)
    goes to /dev/null, so that the interpreter's last flush does not fail again."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    if args.command == "list":
        from jaxps.app import presets as experiments

        for name, exp in sorted(experiments.EXPERIMENTS.items()):
            print(f"{name:16s} {exp.description}")
        return 0
    try:
        return _guarded(args, sys.argv[1:] if argv is None else list(argv))
    finally:
        _release_stdout()


def _guarded(args, argv) -> int:
    """``_run``, every way it can fail turned into one line on stderr and its status."""
    from jaxps.app.errors import Interrupted, OutputError

    try:
        if args.command == "show":
            return _show(args)
        if args.command == "export":
            return _export(args)
        return _run(args)
    except Interrupted as err:
        _stopped(err, argv, "", "continue")
        return 130
    except KeyboardInterrupt:  # before the run took the signals over: nothing written
        print("jaxps: interrupted before the first chunk; nothing written", file=sys.stderr)
        return 130
    except OutputError as err:
        _stopped(err, argv, "error: ", "resume")
    except OSError as err:  # stdout or stderr outside a run (e.g. `jaxps list > /dev/full`)
        print(f"jaxps: error: cannot write {err.filename or 'stdout'}: "
              f"{err.strerror or err}", file=sys.stderr)
    except (ValueError, TypeError) as err:
        if os.environ.get("JAXPS_DEBUG"):
            raise
        print(f"jaxps: error: {_flags(str(err))}", file=sys.stderr)
    except Exception as err:  # noqa: BLE001 - an allocation the device refused, say so
        if os.environ.get("JAXPS_DEBUG") or "RESOURCE_EXHAUSTED" not in str(err):
            raise
        print(f"jaxps: error: out of device memory for this run ({type(err).__name__}); "
              "use fewer --seeds", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
