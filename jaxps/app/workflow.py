"""``jaxps run NAME``: one experiment end to end, and the files it writes.

All seeds × conditions of the experiment run in one vmapped, jitted call (chunked for
progress and checkpoints), then the search from home runs on the same tasks as the
reference, and ``summary.json``, ``history.npz``, ``skill.npz`` and ``rollouts.png`` (plus
the experiment's own figures) are written.
"""

from __future__ import annotations

import fcntl
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import io, plot, validation
from jaxps.app import report
from jaxps.app.presets import Experiment, get_experiment
from jaxps.distributed import is_writer as distributed_is_writer
from jaxps.learner import make_params
from jaxps.runner import make_batch, run_batch, run_scratch, select_devices, tile_params


def _chunk(exp: Experiment, checkpoint_every: int | None) -> int:
    n_tasks = exp.config.n_train_tasks
    chunk = exp.chunk_size if checkpoint_every is None else validation.positive_int(
        "checkpoint_every", checkpoint_every)
    if chunk > n_tasks or n_tasks % chunk:
        raise ValueError(f"checkpoint_every must divide the {n_tasks} training tasks, "
                         f"got {chunk}")
    return chunk


def _check_arguments(exp, n_seeds, checkpoint_every, resume, out_dir, devices):
    """(seeds, chunk) after checking every argument, before anything is built or printed."""
    n_seeds = validation.positive_int("seeds", exp.seeds if n_seeds is None else n_seeds,
                                      maximum=validation.MAX_LEARNERS)
    if resume and out_dir is None:
        raise ValueError("resume needs out_dir (where the checkpoint is)")
    if devices is not None:
        select_devices(devices)
    return n_seeds, _chunk(exp, checkpoint_every)


def _parts(exp: Experiment) -> dict:
    """The learner's parts as JSON data: a checkpoint keeps them, so that a preset changed
    since it was written is not resumed silently."""
    parts = dict(task=exp.task, skill=exp.skill, search=exp.search, plan=list(exp.plan),
                 config=exp.config._asdict(), reference=exp.reference)
    return json.loads(json.dumps(parts))


def reference_params(reference, exp: Experiment, params):
    """``params`` (the learners', from ``make_batch``: fields (S·C,), C = the experiment's
    alphas) with the search params ``reference`` gets from the experiment (``_params``),
    tiled as ``make_batch`` tiles them: the reference searches with its own σ₀ (the
    reference search's, i.e. the task's), not with one the learners' search sets."""
    n_seeds = params.alpha.shape[0] // len(exp.alphas)
    return params._replace(search=tile_params(_params(reference, exp).search, n_seeds))


def _reference(exp: Experiment, batch, seed, timing):
    """The thesis's search from home (the reference search, its own σ₀) on the batch's
    tasks."""
    t0 = time.perf_counter()
    reference = exp.reference_learner()
    batch = batch._replace(params=reference_params(reference, exp, batch.params))
    scratch = run_scratch(reference, batch, len(exp.alphas), seed)
    timing["scratch_wall_s"] = time.perf_counter() - t0
    return scratch


def _params(learner, exp: Experiment):
    return make_params(learner, alpha=jnp.asarray(exp.alphas), **exp.params)


def _with_backend(exp: Experiment, backend: str | None) -> Experiment:
    if backend is None:
        return exp
    if exp.task["name"] != "reaching":
        raise ValueError(f"--backend: the task {exp.task['name']!r} has no simulator "
                         "backend (only reaching has)")
    return exp.with_task(backend=backend)


def _write_outputs(out: Path, exp: Experiment, quick, learner, state, batch, history, scratch,
                   summary, say) -> None:
    """Every file via a unique temporary name and a rename; summary.json last."""
    io.save_history(out / "history.npz", history, batch.params, scratch.n_rollouts)
    flags = " --quick" * quick
    made_by = (f"jaxps run {exp.name}{flags} (learner 0 of "
               f"{summary['n_learners']}, {summary['device']}, {summary['date']})")
    io.save_skill(out / "skill.npz", learner, jax.tree.map(lambda x: x[0], state),
                  extra={"experiment": exp.name, "quick": bool(quick), "made_by": made_by})
    io.write_atomically(out / "rollouts.png", lambda f: plot.save_summary_figure(
        f, history, scratch.n_rollouts, batch.params.alpha, title=exp.name))
    if exp.figures is not None:
        exp.figures(out, learner, state, batch)
    text = json.dumps(summary, indent=2).encode()
    io.write_atomically(out / "summary.json", lambda f: f.write(text))
    say(f"  wrote {out}/summary.json, history.npz, skill.npz, rollouts.png")


def run_experiment(
    name: str,
    quick: bool = False,
    n_seeds: int | None = None,
    out_dir: str | Path | None = None,
    seed: int = 0,
    progress: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    devices=None,
    backend: str | None = None,
    efficient: bool = False,
    distributed: bool = False,
) -> dict:
    """Run a named experiment and (if ``out_dir``) write its outputs.

    Args:
        name: a registered experiment (``jaxps list``).
        quick: the small setting.
        n_seeds: seeds (learners = seeds × α); default the experiment's.
        out_dir: where to write summary.json, history.npz, skill.npz, rollouts.png.
        seed: root random seed.
        progress: print a line per chunk of tasks.
        checkpoint_every: tasks per chunk (a checkpoint in ``out_dir`` after each).
        resume: continue from ``out_dir/checkpoint.npz`` (missing, corrupt or foreign: an
            error, never a silent restart).
        devices: None, "all" or N: shard the learners over devices (``run_batch``).
        backend: simulator of a MuJoCo task ("auto", "mjx", "c"); default the preset's.
        efficient: the experiment's efficient variant (``Experiment.efficient``).
        distributed: one of several processes (after ``jaxps.distributed.initialize``):
            learners sharded over all their devices; process 0 prints and writes.

    Returns:
        The summary dictionary (also written as ``out_dir/summary.json``).
    """
    t_start = time.perf_counter()
    exp = _with_backend(get_experiment(name, efficient).setting(quick), backend)
    name = exp.name
    writer = not distributed or distributed_is_writer()
    say = print if progress and writer else (lambda *_: None)
    devices = "all" if distributed and devices is None else devices
    n_seeds, chunk = _check_arguments(exp, n_seeds, checkpoint_every, resume, out_dir,
                                      devices)
    n_learners = n_seeds * len(exp.alphas)
    run_id = dict(experiment=name, quick=bool(quick), backend=backend, n_seeds=n_seeds,
                  seed=int(seed), chunk=chunk, n_learners=n_learners, parts=_parts(exp))
    out = None if out_dir is None else Path(out_dir)
    with OutputFolder(out, resume, writer) as folder:
        if resume:
            complete = folder.check_resume(run_id, exp.config.n_train_tasks)
            if complete is not None:
                say(f"  the run in {out} is complete ({exp.config.n_train_tasks} tasks); "
                    "nothing to resume")
                return complete
        learner = exp.build()
        batch = make_batch(learner, seed, n_seeds, _params(learner, exp))
        say(f"jaxps run {name}{' --quick' * quick}: {n_learners} learners ({n_seeds} seeds x "
            f"{len(exp.alphas)} alphas), {exp.config.n_train_tasks} tasks, plan "
            f"{' > '.join(learner.stage_names[1:])}, device {report.device_description()}")
        start = None
        if resume:
            start = io.load_checkpoint(folder.checkpoint, learner, batch, run_id)
            say(f"  resuming after task {start[0]} from {folder.checkpoint}")
        state, history, timing = run_batch(learner, batch, chunk,
                                           progress=say if progress else None,
                                           on_chunk=folder.saver(run_id), start=start,
                                           devices=devices)
        say("  the reference, CMA-ES from home on the same tasks ...")
        scratch = _reference(exp, batch, seed, timing)
        timing["total_wall_s"] = time.perf_counter() - t_start
        summary = report.summarize(name, learner, batch.params, history, scratch, timing,
                                   n_seeds)
        summary.update(quick=bool(quick))
        if out is not None and writer:
            _write_outputs(out, exp, quick, learner, state, batch, history, scratch, summary, say)
    say(report.format_summary(summary))
    return summary


class OutputFolder:
    """The output folder of one run, held with an exclusive lock while the run writes.

    Entering checks that the folder can be written (before anything compiles) and takes
    ``OUT/.jaxps.lock`` with ``flock``: a second run on the same folder fails at once with a
    ValueError (the lock dies with its process, so a killed run leaves none behind). Of
    several processes only the writer (process 0) locks and writes.
    """

    def __init__(self, out: Path | None, resume: bool, writer: bool = True):
        self.out, self.resume, self.writer, self._lock = out, resume, writer, None
        self.checkpoint = None if out is None else out / "checkpoint.npz"

    def __enter__(self) -> OutputFolder:
        error = None
        try:
            self._open()
        except ValueError as err:
            error = err
        if jax.process_count() > 1:  # every process fails together, none waits forever
            from jax.experimental import multihost_utils

            if multihost_utils.broadcast_one_to_all(np.int32(error is not None)) and not error:
                raise ValueError("process 0 could not open the output folder (see its message)")
        if error is not None:
            raise error
        return self

    def _open(self) -> None:
        if self.resume and not self.checkpoint.is_file():
            raise ValueError(f"no checkpoint to resume from at {self.checkpoint}")
        if self.out is None or not self.writer:
            return
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self._lock = open(self.out / ".jaxps.lock", "a+b")  # noqa: SIM115
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ValueError(f"another jaxps run is writing to {self.out}; wait for it or "
                             "choose another --out") from None
        except OSError as err:
            if self._lock is not None:
                self._lock.close()
                self._lock = None
            raise ValueError(f"--out {self.out} cannot be written or locked: "
                             f"{err.strerror or err}") from None
        for name in ("summary.json", "history.npz", "skill.npz", "rollouts.png",
                     "checkpoint.npz"):
            if (self.out / name).is_dir():
                raise ValueError(f"--out {self.out}: {name} is a directory")

    def saver(self, run_id: dict):
        """``on_chunk`` for ``run_batch``: a checkpoint after every chunk (None: no folder)."""
        if self.out is None:
            return None

        def save(done, state, history):  # every process gathers (run_batch); one writes
            if self.writer:
                io.save_checkpoint(self.checkpoint, done, state, history, run_id)

        return save

    def check_resume(self, run_id: dict, n_tasks: int) -> dict | None:
        """Check the checkpoint's identity before anything is built; the summary if complete."""
        header = io.read_checkpoint_header(self.checkpoint)
        if header["meta"] != run_id:
            diff = {k: (header["meta"].get(k), v) for k, v in run_id.items()
                    if header["meta"].get(k) != v}
            raise ValueError(f"{self.checkpoint} is of another run: " + ", ".join(
                f"{k} was {a!r}, now {b!r}" for k, (a, b) in diff.items())
                + "; use another --out for a new run")
        summary = self.out / "summary.json"
        if header.get("tasks_done") == n_tasks and summary.is_file():
            return json.loads(summary.read_text())
        return None

    def __exit__(self, *exc) -> None:
        if self._lock is not None:
            self._lock.close()  # releases the flock
