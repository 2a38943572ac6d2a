"""Named experiments: a task family, learner settings, conditions and their quick variant.

``run_experiment`` runs all seeds × conditions of one experiment in one vmapped, jitted
call (chunked for progress), runs the from-scratch CMA-ES reference on the same tasks,
and writes ``summary.json``, ``history.npz``, ``rollouts.png`` and ``skill.npz``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import io, plot, validation
from jaxps.bootstrap import LearnerConfig, make_learner, make_params
from jaxps.runner import make_batch, run_batch, run_scratch
from jaxps.tasks.base import Task
from jaxps.tasks.planar_arm import make_planar_arm


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A named bootstrapping experiment.

    Attributes:
        name: CLI name.
        description: one line for ``jaxps list``.
        make_task: () -> Task.
        config, quick_config: LearnerConfig for the full and the ``--quick`` setting.
        alphas: conditions, the regularization-of-reward weights α (learners = seeds × α).
        seeds, quick_seeds: default number of seeds.
        ridge: ELM ridge γ.
        chunk_size, quick_chunk_size: tasks per compiled chunk (progress granularity).
        extra_outputs: optional (out_dir, learner, state, batch) -> None, e.g. the
            reaching paths plot; called after the standard outputs are written.
    """

    name: str
    description: str
    make_task: Callable[[], Task]
    config: LearnerConfig
    quick_config: LearnerConfig
    alphas: tuple[float, ...] = (0.0, 1e-3)
    seeds: int = 8
    quick_seeds: int = 4
    ridge: float = 1e-5
    chunk_size: int = 10
    quick_chunk_size: int = 10
    extra_outputs: Callable | None = None


EXPERIMENTS: dict[str, Experiment] = {
    "planar-arm": Experiment(
        name="planar-arm",
        description="10-DOF planar arm, static postures reaching 2-D targets (seed Fig. 3.6/3.7)",
        make_task=make_planar_arm,
        config=LearnerConfig(n_train_tasks=100, n_eval_tasks=64, n_hidden=30,
                             max_generations=200),
        quick_config=LearnerConfig(n_train_tasks=60, n_eval_tasks=32, n_hidden=30,
                                   max_generations=200),
        alphas=(0.0, 1e-3),
        seeds=16,
        quick_seeds=4,
    ),
}


def reaching_outputs(out: Path, learner, state, batch) -> None:
    """Fig. 3.2-style plot of PS-alone hand paths on held-out targets, and a rendered frame."""
    import matplotlib.pyplot as plt

    from jaxps.tasks import reaching

    simulate = learner.task.simulate
    first = jax.tree.map(lambda x: x[0], state)
    taus = batch.eval_taus[0]
    thetas = jax.vmap(lambda t: learner.predict(first, t))(taus)
    sims = jax.jit(jax.vmap(simulate))(thetas)
    _, info = jax.jit(jax.vmap(lambda th, t: learner.task.rollout_reward(th[None], t)))(
        thetas, taus)
    targets = np.concatenate([np.full((len(taus), 1), reaching.TARGET_X), np.asarray(taus)], 1)
    bars = reaching.grid_bars(reaching.load_model())
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    plot.plot_reaching_paths(ax1, ax2, sims.hand, targets, bars, info.success[:, 0])
    fig.tight_layout()
    fig.savefig(out / "reaching_paths.png", dpi=120)
    plt.close(fig)
    img = reaching.render_frame(sims.qpos[0, -1], targets[0], sims.hand[0])
    if img is not None:
        plt.imsave(out / "reaching_frame.png", img)


def register(experiment: Experiment) -> None:
    """Add an experiment to the registry."""
    EXPERIMENTS[experiment.name] = experiment


def _reaching_task():
    from jaxps.tasks.reaching import ReachingConfig, make_reaching

    return make_reaching(ReachingConfig(n_kernels=3, n_steps=60))


register(Experiment(
    name="reaching",
    description="humanoid upper body reaching through a grid, MJX (seed Fig. 3.2)",
    make_task=_reaching_task,
    config=LearnerConfig(n_train_tasks=50, n_eval_tasks=20, n_hidden=30,
                         max_generations=120),
    quick_config=LearnerConfig(n_train_tasks=6, n_eval_tasks=4, n_hidden=30,
                               max_generations=25),
    alphas=(1e-3,),
    seeds=8,
    quick_seeds=1,
    chunk_size=10,
    quick_chunk_size=3,
    extra_outputs=reaching_outputs,
))


def get_experiment(name: str) -> Experiment:
    """Look up an experiment by name; ValueError listing the known names otherwise."""
    if name not in EXPERIMENTS:
        raise ValueError(
            f"unknown experiment {name!r}; known: {', '.join(sorted(EXPERIMENTS))}"
        )
    return EXPERIMENTS[name]


def device_description() -> str:
    """E.g. 'cpu: cpu (2 cores)' or 'gpu: NVIDIA H100 80GB HBM3'."""
    dev = jax.devices()[0]
    kind = getattr(dev, "device_kind", str(dev))
    if dev.platform == "cpu":
        import os

        kind = f"{kind} ({os.cpu_count()} cores)"
    return f"{dev.platform}: {kind} x{jax.device_count()}"


def _median_curve(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.median(x, axis=0)]


def tail_comparison(rollouts, scratch, n_tail=20) -> dict:
    """Median rollouts per task over the last ``n_tail`` tasks, with PS and from scratch.

    rollouts (B, N) of the learners, scratch (S, N) of CMA-ES from home on the same tasks.
    """
    n = min(n_tail, rollouts.shape[1])
    ps, ref = float(np.median(rollouts[:, -n:])), float(np.median(scratch[:, -n:]))
    return {"tail_tasks": n, "tail_median_rollouts": ps,
            "scratch_tail_median_rollouts": ref, "tail_ratio_ps_over_scratch": ps / ref}


def summarize(exp_name, learner, params, history, scratch, timing, n_seeds) -> dict:
    """The summary.json dictionary (fields documented in the README)."""
    rollouts = np.asarray(history.rollouts)  # (B, N)
    alphas = np.asarray(params.alpha)
    conditions = {}
    for a in np.unique(alphas):
        sel = alphas == a
        conditions[f"{a:g}"] = {
            "alpha": float(a),
            "n_learners": int(sel.sum()),
            "total_rollouts": float(np.median(rollouts[sel].sum(axis=1))),
            "final_eval_success_rate": float(np.median(history.eval_success_rate[sel, -1])),
            "final_eval_error": float(np.median(history.eval_error[sel, -1])),
        }
    return {
        "experiment": exp_name,
        "device": device_description(),
        "date": datetime.date.today().isoformat(),
        "jax_version": jax.__version__,
        "wall_s": timing["wall_s"],
        "first_chunk_s": timing["first_chunk_s"],
        "compile_s": timing["compile_s"],
        "scratch_wall_s": timing.get("scratch_wall_s"),
        "n_learners": int(rollouts.shape[0]),
        "n_seeds": int(n_seeds),
        "n_train_tasks": int(rollouts.shape[1]),
        "n_eval_tasks": int(learner.config.n_eval_tasks),
        "reward_threshold": float(np.asarray(params.reward_threshold)[0]),
        "alphas": sorted({float(a) for a in alphas}),
        "learner_config": learner.config._asdict(),
        "pop_size": int(learner.pop_size),
        "rollouts_per_task": _median_curve(rollouts),
        "eval_success_rate": _median_curve(history.eval_success_rate),
        "eval_error": _median_curve(history.eval_error),
        "final_eval_success_rate": float(np.median(history.eval_success_rate[:, -1])),
        "total_rollouts": float(np.median(rollouts.sum(axis=1))),
        "scratch_rollouts_per_task": _median_curve(np.asarray(scratch.n_rollouts)),
        "scratch_success_rate": float(np.mean(scratch.solved)),
        **tail_comparison(rollouts, np.asarray(scratch.n_rollouts)),
        "conditions": conditions,
    }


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

    Returns:
        The summary dictionary (also written as ``out_dir/summary.json``).
    """
    exp = get_experiment(name)
    say = print if progress else (lambda *_: None)
    config = exp.quick_config if quick else exp.config
    n_seeds = (exp.quick_seeds if quick else exp.seeds) if n_seeds is None else n_seeds
    validation.positive_int("seeds", n_seeds)
    chunk = (exp.quick_chunk_size if quick else exp.chunk_size)
    if checkpoint_every is not None:
        chunk = validation.positive_int("checkpoint_every", checkpoint_every)
    if chunk > config.n_train_tasks or config.n_train_tasks % chunk:
        raise ValueError(f"checkpoint_every must divide the {config.n_train_tasks} training "
                         f"tasks, got {chunk}")
    if resume and out_dir is None:
        raise ValueError("resume needs out_dir (where the checkpoint is)")
    task = exp.make_task()
    learner = make_learner(task, config)
    params = make_params(task, alpha=jnp.asarray(exp.alphas), ridge=exp.ridge)
    batch = make_batch(learner, seed, n_seeds, params)
    n_learners = batch.keys.shape[0]
    say(f"jaxps run {name}{' --quick' if quick else ''}: {n_learners} learners "
        f"({n_seeds} seeds x {len(exp.alphas)} alphas), {config.n_train_tasks} tasks, "
        f"device {device_description()}")

    out = None if out_dir is None else Path(out_dir)
    run_id = {"experiment": name, "quick": bool(quick), "n_seeds": int(n_seeds),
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

    say("  CMA-ES from scratch on the same tasks (reference) ...")
    t0 = time.perf_counter()
    scratch = run_scratch(learner, batch, len(exp.alphas), seed)
    timing["scratch_wall_s"] = time.perf_counter() - t0

    summary = summarize(name, learner, batch.params, history, scratch, timing, n_seeds)
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        io.save_history(out / "history.npz", history, batch.params, scratch.n_rollouts)
        io.save_skill(out / "skill.npz", learner, jax.tree.map(lambda x: x[0], state),
                      name=name, extra={"quick": bool(quick)})
        plot.save_summary_figure(out / "rollouts.png", history, scratch.n_rollouts,
                                 batch.params.alpha, title=f"{name}: bootstrapping")
        if exp.extra_outputs is not None:
            exp.extra_outputs(out, learner, state, batch)
        say(f"  wrote {out}/summary.json, history.npz, skill.npz, rollouts.png")
    say(format_summary(summary))
    return summary


def format_summary(summary: dict) -> str:
    """A short table of the headline numbers."""
    r = np.asarray(summary["rollouts_per_task"])
    s = np.asarray(summary["scratch_rollouts_per_task"])
    n3 = max(1, len(r) // 3)
    lines = [
        f"{'':28s}{'value':>12s}",
        f"{'rollouts/task, first third':28s}{np.median(r[:n3]):12.1f}",
        f"{'rollouts/task, last third':28s}{np.median(r[-n3:]):12.1f}",
        f"{'rollouts/task, scratch':28s}{np.median(s):12.1f}",
        f"{'total rollouts (median)':28s}{summary['total_rollouts']:12.0f}",
        f"{'scratch total (median)':28s}{np.sum(s):12.0f}",
        f"{'last {} tasks: PS / scratch'.format(summary['tail_tasks']):28s}"
        f"{summary['tail_ratio_ps_over_scratch']:12.3f}",
        f"{'final held-out success':28s}{summary['final_eval_success_rate']:12.2f}",
        f"{'wall time [s]':28s}{summary['wall_s']:12.1f}",
    ]
    return "\n".join(lines)
