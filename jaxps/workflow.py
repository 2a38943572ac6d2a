"""``jaxps run NAME``: one experiment end to end, and the files it writes.

All seeds × conditions of the experiment run in one vmapped, jitted call (chunked for
progress and checkpoints), then the search from home runs on the same tasks as the
reference, and ``summary.json``, ``history.npz``, ``skill.npz`` and ``rollouts.png`` (plus
the experiment's own figures) are written.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxps import io, plot, report, validation
from jaxps.bootstrap import make_params
from jaxps.experiments import Experiment, Setting, get_experiment
from jaxps.runner import make_batch, run_batch, run_scratch


def _chunk(exp: Experiment, quick: bool, checkpoint_every: int | None) -> int:
    setting = exp.setting(quick)
    n_tasks = setting.config.n_train_tasks
    chunk = setting.chunk_size if checkpoint_every is None else validation.positive_int(
        "checkpoint_every", checkpoint_every)
    if chunk > n_tasks or n_tasks % chunk:
        raise ValueError(f"checkpoint_every must divide the {n_tasks} training tasks, "
                         f"got {chunk}")
    return chunk


def _with_backend(setting: Setting, backend: str | None) -> Setting:
    if backend is None:
        return setting
    if setting.task["name"] != "reaching":
        raise ValueError(f"--backend: the task {setting.task['name']!r} has no simulator "
                         "backend (only reaching has)")
    return dataclasses.replace(setting, task={**setting.task, "backend": backend})


def _write_outputs(out: Path, exp: Experiment, quick, learner, state, batch, history, scratch,
                   summary, say) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    io.save_history(out / "history.npz", history, batch.params, scratch.n_rollouts)
    io.save_skill(out / "skill.npz", learner, jax.tree.map(lambda x: x[0], state),
                  extra={"experiment": exp.name, "quick": bool(quick)})
    plot.save_summary_figure(out / "rollouts.png", history, scratch.n_rollouts,
                             batch.params.alpha, title=f"{exp.name}: bootstrapping")
    if exp.figures is not None:
        exp.figures(out, learner, state, batch)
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
) -> dict:
    """Run a named experiment and (if ``out_dir``) write its outputs.

    Args:
        name: a registered experiment (``jaxps list``).
        quick: the small setting.
        n_seeds: seeds (learners = seeds × α); default the experiment's.
        out_dir: where to write summary.json, history.npz, skill.npz, rollouts.png.
        seed: root random seed.
        progress: print a line per chunk of tasks.
        checkpoint_every: tasks per chunk, with a checkpoint in ``out_dir`` after each
            (must divide the number of training tasks); default the experiment's chunk.
        resume: continue from ``out_dir/checkpoint.npz``; a missing, corrupt or
            incompatible checkpoint is an error, never a silent restart.
        devices: None, "all" or N: shard the learners over devices (``run_batch``).
        backend: simulator of a MuJoCo task ("auto", "mjx", "c"); default the preset's.
        efficient: turn on ``EFFICIENT``, the warm-start options that pay.

    Returns:
        The summary dictionary (also written as ``out_dir/summary.json``).
    """
    exp = get_experiment(name)
    say = print if progress else (lambda *_: None)
    setting = _with_backend(exp.setting(quick, efficient), backend)
    n_seeds = validation.positive_int("seeds", setting.seeds if n_seeds is None else n_seeds)
    chunk = _chunk(exp, quick, checkpoint_every)
    if resume and out_dir is None:
        raise ValueError("resume needs out_dir (where the checkpoint is)")
    learner = setting.build()
    params = make_params(learner, alpha=jnp.asarray(exp.alphas), **exp.params)
    batch = make_batch(learner, seed, n_seeds, params)
    n_learners = batch.keys.shape[0]
    say(f"jaxps run {name}{' --quick' if quick else ''}: {n_learners} learners "
        f"({n_seeds} seeds x {len(exp.alphas)} alphas), {setting.config.n_train_tasks} tasks, "
        f"device {report.device_description()}")
    out = None if out_dir is None else Path(out_dir)
    run_id = {"experiment": name, "quick": bool(quick), "efficient": bool(efficient),
              "backend": backend,
              "n_seeds": int(n_seeds),
              "seed": int(seed), "chunk": int(chunk), "n_learners": int(n_learners)}
    on_chunk, start = None, None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        ckpt = out / "checkpoint.npz"

        def on_chunk(done, state, history):
            io.save_checkpoint(ckpt, done, state, history, run_id)

        if resume:
            template = jax.eval_shape(jax.vmap(learner.init), batch.keys, batch.params)
            start = io.load_checkpoint(ckpt, template, run_id)
            say(f"  resuming after task {start[0]} from {ckpt}")
    state, history, timing = run_batch(learner, batch, chunk, progress=say if progress else None,
                                       on_chunk=on_chunk, start=start, devices=devices)
    say("  the search from home on the same tasks (reference) ...")
    t0 = time.perf_counter()
    scratch = run_scratch(learner, batch, len(exp.alphas), seed)
    timing["scratch_wall_s"] = time.perf_counter() - t0
    summary = report.summarize(name, learner, batch.params, history, scratch, timing, n_seeds)
    if out is not None:
        _write_outputs(out, exp, quick, learner, state, batch, history, scratch, summary, say)
    say(report.format_summary(summary))
    return summary
