"""``jaxps run NAME``: one experiment end to end, and the files it writes.

All seeds × conditions of the experiment run in one vmapped, jitted call (chunked for
progress and checkpoints), then the search from home runs on the same tasks as the
reference, and ``summary.json``, ``history.npz``, ``skill.npz`` and ``rollouts.png`` (plus
the experiment's own figures) are written.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import fcntl
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxps import io, plot, validation
from jaxps.app import report
from jaxps.app.errors import Interrupted, OutputError
from jaxps.app.presets import Experiment, get_experiment
from jaxps.app.progress import Progress
from jaxps.app.reference import InBackground, Reference, make_reference, trained_on
from jaxps.distributed import is_writer as distributed_is_writer
from jaxps.runner import (
    concat_tasks,
    make_batch,
    run_batch,
    select_devices,
)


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
    """The learner's parts, conditions and hyperparameters as JSON data: a checkpoint
    keeps them, so that a preset changed since it was written (a stage option, an α, the
    ridge) is not resumed silently."""
    parts = dict(task=exp.task, skill=exp.skill, search=exp.search, plan=list(exp.plan),
                 config=exp.config._asdict(), reference=exp.reference,
                 alphas=[float(a) for a in exp.alphas], params=dict(exp.params))
    return json.loads(json.dumps(parts))


def _with_backend(exp: Experiment, backend: str | None) -> Experiment:
    if backend is None:
        return exp
    if exp.task["name"] != "reaching":
        raise ValueError(f"--backend: the task {exp.task['name']!r} has no simulator "
                         "backend (only reaching has)")
    return exp.with_task(backend=backend)


def run_experiment(name: str, quick: bool = False, n_seeds: int | None = None,
                   out_dir: str | Path | None = None, seed: int = 0,
                   progress: bool | Progress = True, checkpoint_every: int | None = None,
                   resume: bool = False, devices=None, backend: str | None = None,
                   efficient: bool = False, distributed: bool = False,
                   reference: bool = True, overwrite: bool = False) -> dict:
    """Run a named experiment and (if ``out_dir``) write its outputs.

    Args:
        name: a registered experiment (``jaxps list``).
        quick: the small setting.
        n_seeds: seeds (learners = seeds × α); default the experiment's.
        out_dir: where to write summary.json, history.npz, skill.npz, rollouts.png and the
            checkpoints (``checkpoint.npz``, the reference's ``reference.npz``).
        seed: root random seed.
        progress: True: a progress bar on a terminal, a line per chunk of tasks otherwise;
            False: silent; or a ``Progress``.
        checkpoint_every: tasks per chunk (a checkpoint in ``out_dir`` after each).
        resume: continue from ``out_dir/checkpoint.npz`` (missing, corrupt, foreign: error).
        devices: None, "all" or N: shard the learners over devices (``run_batch``).
        backend: simulator of a MuJoCo task ("auto", "mjx", "c"); default the preset's.
        efficient: the experiment's efficient variant (``Experiment.efficient``).
        distributed: one of several processes (after ``jaxps.distributed.initialize``):
            learners sharded over all their devices; process 0 prints and writes.
        reference: run the reference (CMA-ES from home on the same tasks; False: the
            summary's ratios are None).
        overwrite: replace a run ``out_dir`` holds (else refused, but with ``resume``).

    Returns: the summary dictionary (also written as ``out_dir/summary.json``).

    Raises:
        Interrupted: SIGINT or SIGTERM; the last finished chunk is on disk.
        OutputError: an output could not be written; the last checkpoint is intact.
    """
    t_start = time.perf_counter()
    exp = _with_backend(get_experiment(name, efficient).setting(quick), backend)
    writer = not distributed or distributed_is_writer()
    devices = "all" if distributed and devices is None else devices
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    run_id = _run_id(exp, quick, backend, seed, *_check_arguments(
        exp, n_seeds, checkpoint_every, resume, out_dir, devices))
    out = None if out_dir is None else Path(out_dir)
    run = _Run(exp, run_id, devices, _progress_of(progress, writer),
               _Kept(out, exp.config.n_train_tasks, reference), _StopSignals(), writer)
    with OutputFolder(out, resume, writer, overwrite) as folder, run.stops:
        try:
            return run.execute(folder, resume, reference, t_start)
        except KeyboardInterrupt:
            raise run.kept.interrupted() from None


def _run_id(exp: Experiment, quick, backend, seed, n_seeds: int, chunk: int) -> dict:
    """What identifies a run: a checkpoint of another run is foreign."""
    return dict(experiment=exp.name, quick=bool(quick), backend=backend, n_seeds=n_seeds,
                seed=int(seed), chunk=chunk, n_learners=n_seeds * len(exp.alphas),
                parts=_parts(exp))


def _progress_of(progress, writer: bool) -> Progress:
    if not writer:
        return Progress("quiet")
    return progress if isinstance(progress, Progress) else Progress.for_stream(not progress)


def _chunk_postfix(history, chunk: int) -> str:
    return (f"rollouts/task {np.median(history.rollouts[:, -chunk:]):.1f}, held-out "
            f"success {np.median(history.eval_success_rate[:, -1]):.2f}")


@dataclasses.dataclass
class _Run:
    """One ``jaxps run``: its experiment (the setting that runs) and identity, where it
    reports, what it has kept on disk, its stop signals; ``writer``: this process writes."""

    exp: Experiment
    run_id: dict
    devices: Any
    progress: Progress
    kept: _Kept
    stops: _StopSignals
    writer: bool
    clock: _Clock | None = None  # set by ``execute``

    def say(self, text: str) -> None:
        with _writing("stdout", self.kept):
            self.progress.say(text)

    def execute(self, folder: OutputFolder, resume: bool, with_reference: bool,
                t_start: float) -> dict:
        """The learners (from the checkpoint with ``resume``), the reference, the outputs."""
        rid, n_tasks = self.run_id, self.exp.config.n_train_tasks
        if resume:
            complete = folder.check_resume(rid, n_tasks)
            if complete is not None:
                self.say(f"  the run in {folder.out} is complete ({n_tasks} tasks); "
                         "nothing to resume")
                return complete
        learner = self.exp.build()
        batch = make_batch(learner, rid["seed"], rid["n_seeds"], self.exp.learner_params(learner))
        self.say(run_header(rid, len(self.exp.alphas), n_tasks, learner.stage_names[1:],
                            report.device_description()))
        self.clock = _Clock(t_start, folder.elapsed if resume else None)
        start = None
        if resume:
            start = io.load_checkpoint(folder.checkpoint, learner, batch, rid)
            self.say(f"  resuming after task {start[0]} from {folder.checkpoint}")
        early = self.reference_in_background(folder, batch) if with_reference else None
        try:
            state, history, timing = self.learners(folder, learner, batch, start)
            scratch = None
            if with_reference:
                self.say("  the reference, CMA-ES from home on the same tasks ...")
                scratch = self.reference(folder, trained_on(batch, history), timing, early)
        finally:
            if early is not None:
                early.join()  # no compile in flight at exit (after a stop, an error)
        timing.update(self.clock.totals(timing))
        summary = report.summarize(rid["experiment"], learner, batch.params, history, scratch,
                                   timing, rid["n_seeds"])
        summary.update(quick=rid["quick"])
        if folder.out is not None and self.writer:
            _write_outputs(folder.out, self.exp, rid["quick"], learner, state, batch, history,
                           scratch, summary, self.kept)
            self.say(f"  wrote {folder.out}/summary.json, history.npz, skill.npz, "
                     "rollouts.png")
        self.say(report.format_summary(summary))
        return summary

    def learners(self, folder: OutputFolder, learner, batch, start):
        """``run_batch`` with a checkpoint, the progress and a stop check after each chunk."""
        save, chunk = folder.saver(self.run_id, learner), self.run_id["chunk"]
        self.kept.learners = 0 if start is None else start[0]
        t0 = time.perf_counter()

        def on_chunk(done, state, history):
            if save is not None:
                with _writing(folder.checkpoint, self.kept):
                    save(done, state, history)
                self.kept.learners = done
                self.clock.learners_s = time.perf_counter() - t0
                self.keep_elapsed(folder)
            with _writing("stdout", self.kept):
                update(done, _chunk_postfix(history, chunk))
            self.stops.check(self.kept)

        lines = self.say if self.progress.mode == "lines" else None
        with self.progress.bar("learners", batch.taus.shape[1], self.kept.learners) as update:
            return run_batch(learner, batch, chunk, progress=lines, on_chunk=on_chunk,
                             start=start, devices=self.devices)

    def _make_reference(self, batch, learner=None) -> Reference:
        chunk = min(self.exp.reference_chunk or self.exp.chunk_size, batch.taus.shape[1])
        return make_reference(self.exp, batch, self.run_id["seed"], chunk, learner)

    def reference_in_background(self, folder: OutputFolder, batch) -> InBackground | None:
        """The reference's learner built and its chunk's program compiled in a thread
        (``InBackground`` of the learner), while the learners compile and run, where
        ``OUT/reference.npz`` holds none of it to continue from; else None. The program
        needs the tasks' shapes, not their values: where the learners choose among
        candidates, the first candidates stand in for the tasks they will choose."""
        if folder.out is not None and (folder.out / "reference.npz").is_file():
            return None
        stand_in = batch if batch.taus.ndim == 3 else batch._replace(taus=batch.taus[:, :, 0])

        def build_and_compile():
            learner = self.exp.reference_learner()
            self._make_reference(stand_in, learner).compile()
            return learner

        return InBackground(build_and_compile, "jaxps-reference")

    def reference(self, folder: OutputFolder, batch, timing: dict,
                  early: InBackground | None = None):
        """The reference in chunks of the preset's ``reference_chunk`` (else
        ``chunk_size``) tasks (not the learners' ``--checkpoint-every``: the reference's
        floats, and so its counts, depend on the chunk), continued from
        ``OUT/reference.npz`` where it holds this reference's (``Reference.identity``),
        checkpointed there after each chunk; with the learner ``early`` built
        (``reference_in_background``): ``timing`` gets ``scratch_compile_s`` (its build
        and compile in the background) and ``scratch_waited_s`` (the wait for them after
        the learners, with the reference's setup)."""
        t0, n_tasks = time.perf_counter(), batch.taus.shape[1]
        ref = self._make_reference(batch, None if early is None else early.wait())
        if early is not None:  # the background's build and compile, and the wait for them
            timing.update(scratch_compile_s=early.seconds,
                          scratch_waited_s=time.perf_counter() - t0)
        chunk = ref.identity["chunk"]
        path = None if folder.out is None else folder.out / "reference.npz"
        done, parts = self._cached_reference(path, ref, n_tasks)
        self.kept.ref_done = done
        with self.progress.bar("reference", n_tasks, done) as update:
            while done < n_tasks:
                t_chunk = time.perf_counter()
                parts.append(ref.run(done, done + chunk))
                done += chunk
                if path is not None and self.writer:
                    with _writing(path, self.kept):
                        io.save_reference(path, done, concat_tasks(parts), ref.identity)
                    self.kept.ref_done = done
                    self.clock.reference_s = time.perf_counter() - t0
                    self.keep_elapsed(folder)
                median = np.median(parts[-1].n_rollouts)
                with _writing("stdout", self.kept):
                    update(done, f"rollouts/task {median:.1f}")
                    self.progress.chunk_line(
                        f"  reference {done:4d}/{n_tasks} | median rollouts/task {median:7.1f}"
                        f" | chunk {time.perf_counter() - t_chunk:6.1f} s | total "
                        f"{time.perf_counter() - t0:6.1f} s")
                self.stops.check(self.kept, collective=False)  # (each process's own)
        timing["scratch_wall_s"] = time.perf_counter() - t0
        return concat_tasks(parts)

    def keep_elapsed(self, folder: OutputFolder) -> None:
        """``OUT/elapsed.json``: the time this run has spent so far, for a later
        ``--resume`` (after the checkpoint it belongs to)."""
        if folder.out is not None and self.writer:
            path = folder.out / OutputFolder.ELAPSED
            text = json.dumps(self.clock.kept()).encode()
            with _writing(path, self.kept):
                io.write_atomically(path, lambda f: f.write(text))

    def _cached_reference(self, path, ref: Reference, n_tasks: int) -> tuple[int, list]:
        """(tasks done, [their results]) from ``path`` if it holds this reference's."""
        try:
            cached = None if path is None else io.load_reference(path, ref.identity, n_tasks)
        except ValueError as err:
            self.say(f"  {err}; the reference runs afresh")
            return 0, []
        if cached is None or set(cached[1]) != set(ref.result_type._fields):
            return 0, []
        self.say(f"  the reference's first {cached[0]} tasks from {path}")
        return cached[0], [ref.result_type(**cached[1])]


def _counted(n: int, noun: str) -> str:
    """E.g. "1 seed", "3 seeds"."""
    return f"{n} {noun}{'s' * (n != 1)}"


def run_header(run_id: dict, n_alphas: int, n_tasks: int, stages, device: str) -> str:
    """The first line of ``jaxps run``, e.g. "jaxps run planar-arm --quick: 8 learners
    (4 seeds × 2 α), 60 tasks, plan search, device cpu: cpu (2 cores) x1"."""
    return (f"jaxps run {run_id['experiment']}{' --quick' * run_id['quick']}: "
            f"{_counted(run_id['n_learners'], 'learner')} "
            f"({_counted(run_id['n_seeds'], 'seed')} × {n_alphas} α), {n_tasks} tasks, "
            f"plan {' > '.join(stages)}, device {device}")


class _Clock:
    """The time a run spends, over all its commands: this command's, and (after
    ``--resume``) what ``OUT/elapsed.json`` kept of the earlier ones, each up to the last
    chunk it kept (a chunk cut off by a stop runs again and counts once)."""

    FIELDS = ("learners_s", "reference_s", "command_s", "commands")

    def __init__(self, t_start: float, before: dict | None):
        self.t_start = t_start
        self.before = {k: 0 for k in self.FIELDS} | _elapsed_fields(before)
        self.learners_s = self.reference_s = 0.0  # this command's, to its last kept chunk

    def kept(self) -> dict:
        """The run's times to now, as ``OUT/elapsed.json`` keeps them."""
        b = self.before
        return {"learners_s": b["learners_s"] + self.learners_s,
                "reference_s": b["reference_s"] + self.reference_s,
                "command_s": b["command_s"] + time.perf_counter() - self.t_start,
                "commands": b["commands"] + 1}

    def totals(self, timing: dict) -> dict:
        """``timing`` (this command's ``wall_s``, ``scratch_wall_s``) as the whole run's,
        with ``total_wall_s`` and ``commands``."""
        b = self.before
        totals = {"wall_s": b["learners_s"] + timing["wall_s"],
                  "total_wall_s": b["command_s"] + time.perf_counter() - self.t_start,
                  "commands": b["commands"] + 1}
        if timing.get("scratch_wall_s") is not None:
            totals["scratch_wall_s"] = b["reference_s"] + timing["scratch_wall_s"]
        return totals


def _elapsed_fields(data) -> dict:
    """Of ``OUT/elapsed.json``'s data, the fields that are finite numbers >= 0 (a damaged
    or missing file counts no earlier time; it never stops a resume)."""
    if not isinstance(data, dict):
        return {}
    return {k: v for k, v in data.items() if k in _Clock.FIELDS and not isinstance(v, bool)
            and isinstance(v, int | float) and math.isfinite(v) and v >= 0}


def _write_outputs(out: Path, exp: Experiment, quick, learner, state, batch, history, scratch,
                   summary, kept: _Kept) -> None:
    """Every file via a unique temporary name and a rename; summary.json last."""
    scratch_rollouts = None if scratch is None else scratch.n_rollouts
    flags = " --quick" * quick
    made_by = (f"jaxps run {exp.name}{flags} (learner 0 of "
               f"{summary['n_learners']}, {summary['device']}, {summary['date']})")
    text = json.dumps(summary, indent=2).encode()
    writes = [
        (out / "history.npz", lambda: io.save_history(out / "history.npz", history,
                                                      batch.params, scratch_rollouts)),
        (out / "skill.npz", lambda: io.save_skill(
            out / "skill.npz", learner, jax.tree.map(lambda x: x[0], state),
            extra={"experiment": exp.name, "quick": bool(quick), "made_by": made_by})),
        (out / "rollouts.png", lambda: io.write_atomically(
            out / "rollouts.png", lambda f: plot.save_summary_figure(
                f, history, scratch_rollouts, batch.params.alpha, title=exp.name))),
        (out, lambda: exp.figures is not None and exp.figures(out, learner, state, batch)),
        (out / "summary.json", lambda: io.write_atomically(out / "summary.json",
                                                           lambda f: f.write(text))),
    ]
    for path, write in writes:
        with _writing(path, kept):
            write()


class _Kept:
    """What a run has on disk: the tasks its learners' checkpoint and its reference's
    hold (0: none)."""

    def __init__(self, out: Path | None, n_tasks: int, reference: bool):
        self.out, self.n_tasks, self.reference = out, n_tasks, reference
        self.learners = self.ref_done = 0

    def describe(self) -> tuple[str, bool]:
        """(what was kept, whether --resume continues from it)."""
        n = self.n_tasks
        if self.out is None or not self.learners:
            why = "no output folder" if self.out is None else "no chunk had finished"
            return f"nothing kept ({why})", False
        if not (self.out / "checkpoint.npz").is_file():  # the folder was removed meanwhile
            return (f"nothing kept (the checkpoint of task {self.learners} of {n} is no longer "
                    f"in {self.out})"), False
        if self.learners < n:
            return f"checkpoint of task {self.learners} of {n} kept", True
        ref_done = self.ref_done if (self.out / "reference.npz").is_file() else 0
        if not self.reference or ref_done == n:
            return f"checkpoints of all {n} tasks kept", True
        return (f"the learners' checkpoint of all {n} tasks and the reference's of task "
                f"{ref_done} kept"), True

    def interrupted(self) -> Interrupted:
        n = self.n_tasks
        where = (f"after task {self.learners} of {n}" if self.learners < n else
                 f"in the reference after task {self.ref_done} of {n}")
        what, resumable = self.describe()
        return Interrupted(f"interrupted {where} ({what})", resumable)


@contextlib.contextmanager
def _writing(path, kept: _Kept):
    """Within ``with``: an OSError (writing ``path``) becomes an OutputError naming it and
    what was kept."""
    try:
        yield
    except OSError as err:
        what, resumable = kept.describe()
        raise OutputError(f"cannot write {path}: {err.strerror or err}; {what}",
                          resumable) from None


class _StopSignals:
    """Within ``with`` (main thread): SIGINT and SIGTERM ask the run to stop after the
    chunk in flight, its checkpoint written. The first one says so at once on stderr, with
    the time that chunk has left as the last chunk took (chunks are timed between
    ``check`` calls; the first one's time holds the compile). A second one raises
    KeyboardInterrupt; where the main thread cannot take it within ``GRACE_S`` (it waits
    on a chunk or runs a host callback of one), the process ends there, with status 130
    and the last checkpoint kept.
    A process so stopped ends at exit without waiting for an XLA compile in flight.

    Args:
        clock: seconds, for the chunks' times (default ``time.perf_counter``).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    GRACE_S = 3.0

    def __init__(self, clock: Callable[[], float] = time.perf_counter):
        self.requested, self._previous, self._clock = False, {}, clock
        self._inside, self._wakeup, self._kept, self._signals = False, None, None, 0
        self._chunks, self._last, self._chunk_s = 0, clock(), None

    def _handle(self, signum, frame) -> None:
        if self.requested and not self._in_callback(frame):
            raise KeyboardInterrupt  # (in a host callback it would fail the chunk instead)
        self.requested = True

    @staticmethod
    def _in_callback(frame) -> bool:
        """Whether ``frame`` runs in a host callback of a compiled chunk."""
        files = {sys.modules[f.__module__].__file__ for f in (jax.pure_callback,
                                                              jax.debug.callback)}
        while frame is not None and frame.f_code.co_filename not in files:
            frame = frame.f_back
        return frame is not None

    def check(self, kept: _Kept, collective: bool = True) -> None:
        """After a chunk: raise ``kept.interrupted()`` if a stop was asked for. Several
        processes, with ``collective`` (every process calls it after the same chunks): as
        process 0 says, so that all stop after the same chunk."""
        now = self._clock()
        self._chunks, self._last, self._chunk_s = self._chunks + 1, now, now - self._last
        self._kept = kept
        requested = self.requested
        if collective and jax.process_count() > 1:
            from jax.experimental import multihost_utils

            requested = bool(multihost_utils.broadcast_one_to_all(np.int32(requested)))
        if requested:
            raise kept.interrupted()

    def notice(self, signum: int) -> str:
        """The line a first stop signal prints: when the run stops, how to stop it now."""
        again = "Ctrl-C again" if signum == signal.SIGINT else "a second SIGTERM"
        if not self._chunks:
            when = "after the first chunk (compiling or running it: its time is not known yet)"
        else:
            left = max(1, round(self._chunk_s - (self._clock() - self._last)))
            when = f"after this chunk (about {left} s{' or less' * (self._chunks == 1)})"
        kept = "no chunk has finished yet" if self._kept is None else self._kept.describe()[0]
        return f"jaxps: stopping {when}; {again} stops now ({kept})"

    def _watch(self, fd: int) -> None:
        """Read the signals off ``fd`` (the wakeup fd: written at once, whatever the main
        thread does): the first one's notice; after a second one, ``_stop_now`` in
        ``GRACE_S``."""
        try:
            while data := os.read(fd, 64):
                for signum in (s for s in data if s in self.SIGNALS):
                    self._signals += 1
                    if self._signals == 1:
                        self._say(self.notice(signum))
                    elif self._signals == 2:
                        timer = threading.Timer(self.GRACE_S, self._stop_now)
                        timer.daemon = True
                        timer.start()
        finally:
            os.close(fd)

    def _stop_now(self) -> None:
        """End the process if the run is still inside ``with`` (status 130)."""
        if not self._inside:
            return
        if self._kept is None:
            line = "jaxps: interrupted at once, before a chunk finished; nothing new kept"
        else:
            err = self._kept.interrupted()
            line = f"jaxps: {err}, at once" + "; continue with --resume" * err.resumable
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        self._say(line)
        os._exit(130)

    @staticmethod
    def _exit_now() -> None:
        """At exit, after a second signal: end (status 130), not waiting for XLA."""
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(130)

    @staticmethod
    def _say(line: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            print(line, file=sys.stderr, flush=True)

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
            read, write = os.pipe()
            os.set_blocking(write, False)
            self._wakeup = write, signal.set_wakeup_fd(write, warn_on_full_buffer=False)
            threading.Thread(target=self._watch, args=(read,), daemon=True,
                             name="jaxps-stop-signals").start()
        self._inside, self._last = True, self._clock()
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self._inside = False
        if exc_type is not None and self._signals >= 2:
            atexit.register(self._exit_now)
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self._wakeup is not None:
            write, previous = self._wakeup
            signal.set_wakeup_fd(previous)
            os.close(write)  # the watcher reads the end and closes its side
            self._wakeup = None


class OutputFolder:
    """The output folder of one run, held with an exclusive lock while the run writes.

    Entering checks that the folder can be written (before anything compiles) and takes
    ``OUT/.jaxps.lock`` with ``flock``: a second run on the same folder fails at once with a
    ValueError. Leaving removes the lock file while still holding its lock, where the file
    is still the one locked; a killed run's lock dies with its process and its file stays,
    to be taken by the next run. Of several processes only the writer (process 0) locks
    and writes. A folder that holds a run (``summary.json`` or ``checkpoint.npz``) is
    refused unless the run resumes it or ``overwrite`` (which removes that run's results,
    checkpoint and ``elapsed.json`` first; the reference's ``reference.npz`` stays, reused
    where it is this run's).
    """

    LOCK = ".jaxps.lock"
    ELAPSED = "elapsed.json"  # the run's times so far (``_Clock``), for --resume
    RESULTS = ("summary.json", "checkpoint.npz", "history.npz", "skill.npz", "rollouts.png",
               ELAPSED)

    def __init__(self, out: Path | None, resume: bool, writer: bool = True,
                 overwrite: bool = False):
        self.out, self.resume, self.writer, self._lock = out, resume, writer, None
        self.overwrite = overwrite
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
            self.__exit__()  # a lock taken before the refusal is given back
            raise error
        return self

    def _open(self) -> None:
        if self.resume and not self.checkpoint.is_file():
            raise ValueError(f"no checkpoint to resume from at {self.checkpoint}")
        if self.out is None or not self.writer:
            return
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self._take_lock()
        except BlockingIOError:
            raise ValueError(f"another jaxps run is writing to {self.out}; wait for it or "
                             "choose another --out") from None
        except OSError as err:
            raise ValueError(f"--out {self.out} cannot be written or locked: "
                             f"{err.strerror or err}") from None
        for name in (*self.RESULTS, "reference.npz"):
            if (self.out / name).is_dir():
                raise ValueError(f"--out {self.out}: {name} is a directory")
        io.remove_stale_temporaries(self.out, min_age=0.0)  # a killed run's (the lock is ours)
        if not self.resume:
            self._check_previous()

    def _take_lock(self, tries: int = 10) -> None:
        """Lock ``OUT/.jaxps.lock`` (``flock``, not waiting). A lock taken on a file that a
        finishing run removed meanwhile is given up and taken again on the file now at
        that name, so that two runs never hold the lock of two files.

        Raises:
            BlockingIOError: another run holds the lock. OSError: it cannot be taken.
        """
        path = self.out / self.LOCK
        for _ in range(tries):
            lock = open(path, "a+b")  # noqa: SIM115
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                if _same_file(lock, path):
                    self._lock = lock
                    return
            except OSError:
                lock.close()
                raise
            lock.close()
        raise OSError(f"{path} kept being replaced while it was locked")

    def _check_previous(self) -> None:
        """Refuse a folder that holds a run; with ``overwrite``, remove that run's files."""
        found = [name for name in self.RESULTS[:2] if (self.out / name).is_file()]
        if found and not self.overwrite:
            what = "a finished run" if found[0] == "summary.json" else "an unfinished run"
            raise ValueError(f"--out {self.out} holds {what} ({found[0]}): continue it with "
                             "--resume, choose another --out, or replace it with --overwrite")
        if self.overwrite:
            try:
                for name in self.RESULTS:
                    (self.out / name).unlink(missing_ok=True)
            except OSError as err:
                raise ValueError(f"--overwrite: cannot remove {err.filename}: "
                                 f"{err.strerror or err}") from None

    def saver(self, run_id: dict, learner):
        """``on_chunk`` for ``run_batch``: a checkpoint of ``learner``'s batch after every
        chunk (None: no folder)."""
        if self.out is None:
            return None

        def save(done, state, history):  # every process gathers (run_batch); one writes
            if self.writer:
                io.save_checkpoint(self.checkpoint, learner, done, state, history, run_id)

        return save

    def check_resume(self, run_id: dict, n_tasks: int) -> dict | None:
        """Check the checkpoint's identity before anything is built; the summary if complete."""
        header = io.read_checkpoint_header(self.checkpoint)
        found = io.differences(header["meta"], io.jsonable(run_id))
        if found:
            raise ValueError(f"{self.checkpoint} is of another run: " + "; ".join(found)
                             + "; use another --out for a new run")
        summary = self.out / "summary.json"
        if header.get("tasks_done") == n_tasks and summary.is_file():
            return json.loads(summary.read_text())
        return None

    @property
    def elapsed(self) -> dict | None:
        """The data of ``OUT/elapsed.json`` (``_Clock``), None where it is missing or
        unreadable (the run's earlier time is then unknown, counted as 0)."""
        path = None if self.out is None else self.out / self.ELAPSED
        if path is None or not path.exists():
            return None
        try:
            with io.regular_file(path, "file of the run's times") as f:
                return json.loads(f.read(1 << 16))
        except (OSError, ValueError):
            return None

    def __exit__(self, *exc) -> None:
        """Remove the lock file, while holding its lock, where it is still ours (never
        another run's); closing it releases the lock."""
        if self._lock is None:
            return
        path = self.out / self.LOCK
        with contextlib.suppress(OSError):
            if _same_file(self._lock, path):
                os.unlink(path)
        self._lock.close()
        self._lock = None


def _same_file(handle, path: Path) -> bool:
    """Whether ``path`` names the file open as ``handle`` (the same inode)."""
    try:
        here, there = os.fstat(handle.fileno()), os.stat(path)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)
