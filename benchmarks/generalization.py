"""Does PS alone generalize? Held-out success against training tasks and rollouts.

    python benchmarks/generalization.py --experiment {planar-arm-efficient,reaching,...} \
        [--quick] [--seeds N] [--seed S] [--tasks N] [--links L] [--box X0 Y0 X1 Y1] \
        [--conditions NAME ...] [--candidates K] [--scratch] --out X.json

A condition is ``preset`` or a ``+``-joined set of changes to the experiment (e.g.
``gcv+margin``), all at α = 1e-3 (``rollout_counts.py``'s) on the same held-out tasks per
seed:

* ``preset``: the experiment's parts, plan and choice of tasks (``LearnerConfig``'s
  ``n_candidates``, ``score``: the tasks of ``jaxps run EXPERIMENT --seed S --seeds N``);
* ``margin``: the plan with ``label_margin`` before a ``hindsight`` stage (else last):
  labels searched on to an error of ``--margin-fraction`` × the tolerance;
* ``active``: each training task the most uncertain of ``--candidates`` K draws of the
  task sampler (``jaxps.active``'s score ``uncertainty``); ``reduction``: the draw whose
  pair would lower the uncertainty summed over the K draws most (``variance_reduction``);
* ``gcv``: the skill's ELMs (a tiled skill's cells too) replaced by the GCV ridge ELM
  (``jaxps.skills.gcv``: γ chosen from the data, not the preset's ``ridge``);
* ``linear``: the ELMs replaced by affine maps of τ (``jaxps.skills.polynomial``, degree
  1, the preset's ``ridge``), ``local``: by local linear regression
  (``jaxps.skills.local``, bandwidth 0.3); both without the ``sigma0`` stage (see
  ``with_base``);
* an evolution strategy of ``jaxps.search.es`` (``snes``, ``cr_fm_nes``, ...): the
  learner's Search part (its search, fallback and retry) with that strategy, the rest of
  its spec kept; the stages' own searches and the reference stay CMA-ES.

Every condition runs its learners as one vmapped call per chunk of tasks (K = 1 is
uniform sampling, bit for bit ``run_batch``'s). With ``--scratch`` the reference, CMA-ES
from home (``run_scratch``'s keys), runs on each condition's training tasks (once for
the conditions that share them). Per condition: total rollouts (median); after each
checkpoint's number of tasks, held-out success of PS alone (median over seeds, its 90 %
bootstrap interval) and the reference's rollouts on those tasks over the condition's
(median over median, 90 % bootstrap interval over seeds); the fraction of the last third
of its own training tasks (chosen ones for ``active``, ``reduction``) that θ_PS solved
before any search; and the held-out success per 1,000 training rollouts at the end.
JSON (the curves per seed too), a printed table and a PNG: held-out success against
training tasks and against cumulative training rollouts (median, quartiles).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import make_batch, make_params, run_active_tasks  # noqa: E402
from jaxps.active import sample_candidates  # noqa: E402
from jaxps.app.presets import EXPERIMENTS, get_experiment  # noqa: E402
from jaxps.app.report import ratio_with_interval  # noqa: E402
from jaxps.runner import run_scratch_tasks  # noqa: E402
from jaxps.search.es import STRATEGIES  # noqa: E402

ALPHA = 1e-3
CHANGES = ("margin", "active", "reduction", "gcv", "linear", "local", *STRATEGIES)
CHOICES = {"active": "uncertainty", "reduction": "variance_reduction"}  # change: score
CONDITIONS = ("preset", "margin", "active", "gcv", "gcv+margin+active")
CHECKPOINTS = (25, 50, 60, 100, 200)


def parse(argv):
    p = _common.parser(__doc__.splitlines()[0], "results/generalization.json")
    p.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="planar-arm-efficient")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=None, help="training tasks (default: preset)")
    p.add_argument("--eval-tasks", type=int, default=None, help="held-out tasks per seed")
    p.add_argument("--links", type=int, default=None, help="planar arm: number of links")
    p.add_argument("--box", type=float, nargs=4, default=None, metavar=("X0", "Y0", "X1", "Y1"),
                   help="planar arm: the target box")
    p.add_argument("--conditions", nargs="*", default=list(CONDITIONS),
                   help=f"preset or +-joined changes of {CHANGES}")
    p.add_argument("--candidates", type=int, default=8, help="K of active task choice")
    p.add_argument("--margin-fraction", type=float, default=0.5)
    p.add_argument("--margin-generations", type=int, default=5)
    p.add_argument("--margin-sigma", type=float, default=0.5,
                   help="σ₀ of the margin search as a fraction of the job's")
    p.add_argument("--scratch", action="store_true",
                   help="run the reference (CMA-ES from home) on each condition's tasks")
    args = p.parse_args(argv)
    for name in args.conditions:
        if name != "preset" and not set(name.split("+")) <= set(CHANGES):
            p.error(f"condition {name!r}: preset or +-joined changes of {CHANGES}")
        if len(set(name.split("+")) & set(BASES)) > 1:
            p.error(f"condition {name!r}: at most one of {sorted(BASES)} replaces the ELMs")
        if len(set(name.split("+")) & set(CHOICES)) > 1:
            p.error(f"condition {name!r}: at most one of {sorted(CHOICES)} chooses the tasks")
        if len(set(name.split("+")) & set(STRATEGIES)) > 1:
            p.error(f"condition {name!r}: at most one strategy of {sorted(STRATEGIES)}")
    return args


def base_experiment(args):
    exp = get_experiment(args.experiment).setting(args.quick)
    task = {**({"n_links": args.links} if args.links else {}),
            **({"target_low": args.box[:2], "target_high": args.box[2:]} if args.box else {})}
    config = exp.config._replace(n_train_tasks=args.tasks or exp.config.n_train_tasks,
                                 n_eval_tasks=args.eval_tasks or exp.config.n_eval_tasks)
    return dataclasses.replace(exp.with_task(**task), config=config)


def with_margin(exp, args):
    margin = {"name": "margin", "error_fraction": args.margin_fraction,
              "generations": args.margin_generations, "sigma_fraction": args.margin_sigma}
    plan = list(exp.plan)
    at = next((i for i, s in enumerate(plan) if s["name"] == "hindsight"), len(plan))
    return dataclasses.replace(exp, plan=(*plan[:at], margin, *plan[at:]))


# The skill bases a condition can put in place of the preset's ELMs: the registered skill,
# and the ELM settings (of the skill spec and of the params) that it does not take.
BASES = {"gcv": ("gcv", ("ridge", "forgetting", "dtype")),
         "linear": ("polynomial", ("n_hidden", "input_scale", "bias_scale")),
         "local": ("local", ("n_hidden", "input_scale", "bias_scale", "ridge", "forgetting",
                             "dtype"))}


def with_base(exp, base: str):
    """The experiment with its ELM skill (or a tiled skill's ELM cells) replaced: ``gcv``
    by the GCV ridge ELM; ``linear`` by the polynomial skill of degree 1 (the preset's
    ridge) and ``local`` by the local skill (its own ridge 1e-3), both with no ``sigma0``
    stage (chosen on seeds 0–7: with it, the linear fits' σ₀ settles at its floor and
    ``local+active`` spends 15,162 rollouts on 100 targets instead of 10,766)."""
    skill, (name, drop) = dict(exp.skill), BASES[base]
    if skill["name"] == "tiled" and skill.get("base", "elm") == "elm":
        skill["base"] = name
    elif skill["name"] == "elm":
        skill["name"] = name
    else:
        raise ValueError(f"{base}: the skill {exp.skill} has no ELM to replace")
    skill = {k: v for k, v in skill.items() if k not in drop}
    params = {k: v for k, v in exp.params.items() if k not in drop}
    plan = exp.plan
    if base == "linear":
        skill["degree"] = 1
    if base in ("linear", "local"):
        plan = tuple(stage for stage in plan if stage["name"] != "sigma0")
    return dataclasses.replace(exp, skill=skill, params=params, plan=plan)


def condition(exp, args, name: str):
    """(experiment, K, score) of a condition."""
    changes = set() if name == "preset" else set(name.split("+"))
    for base in BASES:
        exp = with_base(exp, base) if base in changes else exp
    exp = with_margin(exp, args) if "margin" in changes else exp
    for strategy in changes & set(STRATEGIES):
        exp = dataclasses.replace(exp, search={**exp.search, "name": strategy})
    score = next((CHOICES[c] for c in CHOICES if c in changes), None)
    if score is None:  # the experiment's own choice (K = 1: uniform)
        return exp, exp.config.n_candidates, exp.config.score
    return exp, args.candidates, score


def run_condition(exp, args, n_candidates: int, score: str, label: str):
    """(history as NumPy (B, N, ...), wall s) of one condition's learners."""
    learner = exp.build()
    batch = make_batch(learner, args.seed, args.seeds,
                       make_params(learner, alpha=ALPHA, **exp.params))
    seed_keys = jax.random.split(jax.random.key(args.seed), args.seeds)
    task_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0))(seed_keys)  # make_batch's
    candidates, _ = jax.vmap(lambda k: sample_candidates(learner, k, n_candidates))(task_keys)
    state = jax.jit(jax.vmap(learner.init))(batch.keys, batch.params)
    chunk_fn = jax.jit(jax.vmap(
        lambda st, c, e, p: run_active_tasks(learner, st, c, e, p, score)))
    n, step, records = exp.config.n_train_tasks, exp.chunk_size, []
    t0 = time.perf_counter()
    for start in range(0, n, step):
        state, rec = chunk_fn(state, candidates[:, start:start + step], batch.eval_taus,
                              batch.params)
        records.append(jax.tree.map(np.asarray, rec))
        held = np.median(records[-1].eval_success_rate[:, -1])
        print(f"  {label}: {start + step}/{n} tasks, held-out {held:.2f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    hist = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *records)
    return hist, time.perf_counter() - t0


def run_reference(exp, args, taus) -> np.ndarray:
    """(S, N) rollouts of the reference on each seed's training tasks ``taus`` (S, N, E):
    ``run_scratch``'s keys (as ``jaxps run``'s reference), in chunks of tasks."""
    reference = exp.reference_learner()
    batch = make_batch(reference, args.seed, args.seeds, make_params(reference, alpha=ALPHA))
    batch = batch._replace(taus=jnp.asarray(taus))
    n, step, counts = taus.shape[1], exp.chunk_size, []
    t0 = time.perf_counter()
    for start in range(0, n, step):
        result = run_scratch_tasks(reference, batch, 1, args.seed, start, start + step)
        counts.append(np.asarray(result.n_rollouts))
        print(f"  reference: {start + step}/{n} tasks ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    return np.concatenate(counts, axis=1)


def checkpoints(n_tasks: int) -> list[int]:
    """The numbers of training tasks after which held-out success is reported."""
    return sorted({k for k in CHECKPOINTS if k < n_tasks} | {n_tasks})


def summarize(hist, threshold, n_tasks: int, wall: float, scratch=None) -> dict:
    """One condition's numbers; ``scratch`` (S, N): the reference's rollouts per task."""
    success = hist.eval_success_rate  # (B, N)
    cumulative = np.cumsum(hist.rollouts, axis=1)
    last_third = slice(n_tasks - max(1, n_tasks // 3), n_tasks)  # at least the last task
    ps_solved = (hist.r_ps >= threshold)[:, last_third].mean(axis=1)
    at = {k: {"median": float(np.median(success[:, k - 1])),
              "ci90": _common.median_interval(success[:, k - 1]),
              "total": float(np.median(cumulative[:, k - 1]))}
          for k in checkpoints(n_tasks)}
    if scratch is not None:
        scratch_cumulative = np.cumsum(scratch, axis=1)
        for k, row in at.items():
            ratio, ci = ratio_with_interval(scratch_cumulative[:, k - 1], cumulative[:, k - 1])
            row.update(scratch_total=float(np.median(scratch_cumulative[:, k - 1])),
                       scratch_over_total=ratio, scratch_over_total_ci90=ci)
    final = at[n_tasks]
    return {"total": float(np.median(cumulative[:, -1])),
            "scratch_total": final.get("scratch_total"),
            "scratch_over_total": final.get("scratch_over_total"),
            "scratch_over_total_ci90": final.get("scratch_over_total_ci90"),
            "total_per_seed": cumulative[:, -1].astype(int).tolist(),
            "held_out_after": at,
            "last_third_solved_by_ps": float(np.median(ps_solved)),
            "held_out_per_1000_rollouts": float(np.median(success[:, -1] / cumulative[:, -1]
                                                          * 1000)),
            "wall_s": wall, "curves": {"held_out": success.tolist(),
                                       "cumulative_rollouts": cumulative.tolist()}}


def plot(path, results: dict, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, r in results.items():
        y = np.asarray(r["curves"]["held_out"])
        x = np.median(np.asarray(r["curves"]["cumulative_rollouts"]), axis=0)
        tasks = np.arange(1, y.shape[1] + 1)
        q1, med, q3 = np.quantile(y, [0.25, 0.5, 0.75], axis=0)
        for ax, xs in ((a1, tasks), (a2, x)):
            ax.plot(xs, med, label=name)
            ax.fill_between(xs, q1, q3, alpha=0.2)
    a1.set_xlabel("training tasks")
    a2.set_xlabel("training rollouts (median over seeds)")
    a2.set_xscale("log")
    for ax in (a1, a2):
        ax.set_ylabel("held-out success of PS alone")
        ax.set_ylim(0, 1.02)
        ax.axhline(0.8, color="grey", ls=":", lw=1)
        ax.legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(results: dict, marks: list[int], scratch: bool) -> None:
    """The conditions' table: after each checkpoint's tasks, held-out success and (where
    the reference ran) the reference's rollouts over the condition's on the same tasks."""
    def interval(ci, digits):
        return "" if ci is None else f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"

    def held(r, k):
        row = r["held_out_after"][k]
        cell = f"{row['median']:.2f}" + interval(row["ci90"], 2)
        if scratch:
            cell += (f" at {row['scratch_over_total']:.1f}×"
                     + interval(row["scratch_over_total_ci90"], 1))
        return cell

    rows = [[name, r["total"], *(held(r, k) for k in marks), r["last_third_solved_by_ps"],
             r["held_out_per_1000_rollouts"]] for name, r in results.items()]
    after = "held-out after {} (90 % CI)" + (" at from home / PS" if scratch else "")
    print(_common.table(rows, ["condition", "total rollouts (median)",
                               *(after.format(k) for k in marks),
                               "last third of its own tasks solved by θ_PS",
                               "held-out per 1,000 rollouts"]))


def main(argv=None):
    args = parse(argv)
    exp = base_experiment(args)
    threshold = exp.build().task.reward_threshold
    results, references = {}, {}
    for name in args.conditions:
        cond, k, score = condition(exp, args, name)
        hist, wall = run_condition(cond, args, k, score, name)
        scratch = None
        if args.scratch:  # conditions on the same tasks share one reference run
            tasks = hist.tau.tobytes()
            if tasks not in references:
                references[tasks] = run_reference(exp, args, hist.tau)
            scratch = references[tasks]
        results[name] = summarize(hist, threshold, exp.config.n_train_tasks, wall, scratch)
    payload = {**_common.provenance(args), "experiment": exp.name, "task": exp.task,
               "n_seeds": args.seeds, "n_train_tasks": exp.config.n_train_tasks,
               "n_eval_tasks": exp.config.n_eval_tasks, "alpha": ALPHA,
               "candidates": args.candidates,
               "margin": {"error_fraction": args.margin_fraction,
                          "generations": args.margin_generations,
                          "sigma_fraction": args.margin_sigma}, "results": results}
    out = _common.write_json(args.out, payload)
    options = ", ".join(f"{k} {v}" for k, v in exp.task.items() if k != "name")
    plot(out.with_suffix(".png"), results,
         f"{exp.name} ({options}), {args.seeds} seeds from {args.seed}" if options else
         f"{exp.name}, {args.seeds} seeds from {args.seed}")
    print_table(results, checkpoints(exp.config.n_train_tasks), args.scratch)
    print(f"{exp.name}, {args.seeds} seeds from --seed {args.seed}; wrote {out} and "
          f"{out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
