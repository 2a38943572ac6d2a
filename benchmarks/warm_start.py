"""Does a smarter start pay? Ablation of σ₀ from what PS knows, a start from home, restarts
and polishing, each alone and together, against the seed's algorithm.

    python benchmarks/warm_start.py --task {planar-arm,reaching} [--links N] [--quick] \
        --out X.json

Every variant runs the experiment's preset (α = 1e-3, the same task sequences and seeds)
as one jitted, vmapped call of ``--seeds`` learners; ``scratch`` is the search from home
on the same tasks. Per variant: total rollouts (median over seeds), mean rollouts per
task over the last third (mean over tasks and seeds), rollouts of the first 10 tasks,
searches that hit the generation cap, held-out success of PS alone at the end, and
scratch's median total over the variant's with its 90 % bootstrap confidence interval over
seeds (``scratch_over_total``, ``scratch_over_total_ci90``). The
variants (``jaxps.warm_start``; restarts and polish are options of the search):

* ``seed``: the seed's algorithm (start at θ_PS with the task's σ₀);
* ``sigma_residual`` / ``sigma_uncertainty``: σ₀ from earlier corrections (/ and u(τ));
* ``home_start``: when PS fails, also roll out home and start from the better;
* ``nearest_start``: when PS fails, also roll out the θ* of the nearest solved task (in
  τ's own cell for a tiled skill) and start from the better; one that solves τ is its θ*;
* ``restarts``: a search stalled for 10 generations restarts from home (task's σ₀);
* ``progress_restarts``: a search whose last 40 generations gained less than half the
  gap to r_th still left (a third of the gap 40 generations before) restarts from home
  (task's σ₀), once;
* ``polish``: 3 generations more after r_th;
* ``alpha_once``: no regularization while PS knows nothing at τ (θ_PS = home: before
  the first consolidation; with a tiled skill, in τ's cell);
* ``solved_first``: a candidate that solves the task beats any that does not (the
  search stops at its first success even with α > 0);
* ``small_population``: Nλ = 4 instead of 4 + ⌊3 ln F⌋ (search option ``pop_size``; the
  planar arm's ``--efficient``);
* ``hybrid``: the hybrid search: 5 CMA-ES generations over the task manifold first
  (``LearnerConfig.manifold_generations``, ``jaxps.manifold``; Nλ = 4 + ⌊3 ln E⌋ = 6,
  σ₀ 10 % of the task box: session 7's);
* ``search_shape``: each search starts with the covariance of the directions earlier
  searches moved (``LearnerConfig.search_shape`` w = 0.95, ``jaxps.warm_start``);
* ``hindsight``: θ* consolidated at the task it achieved (``LearnerConfig.hindsight``:
  the hand position it reaches, ``Task.outcome``), not at the target;
* ``subspace``: a search from home first moves the task's ``subspace`` of θ alone (the
  reaching DMP's goal offsets; ``LearnerConfig.subspace_generations`` = 60,
  ``jaxps.subspace``); only for tasks that have one (not the planar arm);
* ``fallback``: a search that does not start from home gives up once its last 80
  generations gained less than half the gap to r_th still left, and the search from home
  (task's σ₀, on R alone since session 13; in two stages where the learner has
  ``subspace_generations``; the full space with the generations left under the cap)
  takes over; its θ* goes into the memory of solved tasks, not PS
  (``LearnerConfig.fallback_window``, ``jaxps.fallback``);
* ``small_manifold``: ``hybrid`` with Nλ = 4 and σ₀ 5 % of the box (``EFFICIENT``'s);
* ``hybrid_uncertainty``: the hybrid search with σ₀ from the skill's uncertainty;
* ``tiled``: the preset's skill, one copy per cell of a 2 × … × 2 grid over the task box
  (``jaxps.skills.tiled``);
* ``warm_starts``: σ₀ from the uncertainty + home start + polish (session 3's
  ``--efficient``);
* ``common``: ``jaxps.EFFICIENT``, what ``--efficient`` turns on for every task: σ₀ from
  the uncertainty + home start + small_manifold + alpha_once + solved_first;
* ``common_tiled``: that with the tiled skill;
* ``efficient``: exactly what ``jaxps run TASK --efficient`` runs (``Setting.efficient()``:
  ``common`` and the preset's own additions; reaching: the tiled skill, the nearest
  start, the two-stage search, the fallback, the retry, polish and σ₀ 0.07);
* ``efficient_nearest``: ``efficient`` with ``nearest_start`` (reaching: = ``efficient``,
  so left out of the default list, as is every variant that is the preset on the task);
* ``efficient_s5``: ``efficient`` without it (reaching: session 5's ``--efficient`` with
  the later changes to the rest of it);
* ``efficient_restarts``: ``efficient`` with ``progress_restarts``;
* ``efficient_shape``: ``efficient`` with ``search_shape``;
* ``efficient_hindsight``: ``efficient`` with ``hindsight`` (the planar arm's
  ``efficient`` has it);
* ``efficient_s9``: ``efficient`` without hindsight labels (session 9's);
* ``efficient_s10``: ``efficient`` without the two-stage search (session 10's);
* ``efficient_s11``: ``efficient`` without the fallback (session 11's);
* ``efficient_own_cap``: ``efficient`` with a fallback that has a cap of its own, not the
  generations left under the cap (``LearnerConfig.fallback_own_cap``);
* ``efficient_after_subspace``: ``efficient`` where a two-stage search from home may fall
  back too, to the full-space search from home (``LearnerConfig.fallback_after_subspace``);
* ``efficient_s13``: ``efficient`` without the last search from home for a task still
  unsolved (``LearnerConfig.retry_from_home``; reaching's preset has it since session 14);
* ``efficient_s14``: ``efficient`` with the last search's Nλ the search's own, not twice
  it (``LearnerConfig.retry_pop_size``; reaching's preset has 26 since session 15);
* ``efficient_polish3``: ``efficient`` with 3 generations of polish (reaching's before
  session 13; its preset has 1);
* ``efficient_s16``: ``efficient`` with the task's σ₀ (search option ``sigma0`` unset;
  reaching's preset starts its searches with 0.07 since session 17, the task's is 0.1);
* ``efficient_s7``: session 7's ``--efficient`` (``hybrid``'s first stage, the default Nλ);
* ``efficient_s4``: the reaching ``--efficient`` before ``alpha_once`` and
  ``solved_first`` (warm_starts + hybrid + tiled; on today's code, which also skips the
  hybrid search's first stage while PS is empty).
The ``efficient_*`` variants are today's ``efficient`` with one change. Capped: a search
that hit the generation cap without solving its task (in "capped, scratch solved": on a
task the preset's ``scratch`` solved). For every other Nλ a variant searches with (the
planar arm's ``efficient``: 4), ``scratch_popN`` is the search from home with Nλ = N too,
the fair reference for it.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import (  # noqa: E402
    EFFICIENT,
    LearnerConfig,
    get_experiment,
    make_batch,
    make_params,
    ratio_with_interval,
    run_batch,
    run_scratch,
    tasks,
)

SUBSPACE_GENERATIONS = 60  # the reaching preset's (probes: 30 / 60 / 100 generations)
FALLBACK_WINDOW = 80  # W of fallback, the reaching preset's (probes: 40 / 60 / 80)
NO_FALLBACK = {"fallback_window": None, "fallback_own_cap": None,  # sessions before 12
               "fallback_after_subspace": None, "retry_from_home": None,
               "retry_pop_size": None}
SHAPE_WEIGHT = 0.95  # w of search_shape (reaching probes: 0.5–0.95 within the noise)
VARIANTS = {
    "seed": ({}, {}),
    "sigma_residual": ({"sigma0_rule": "residual"}, {}),
    "sigma_uncertainty": ({"sigma0_rule": "uncertainty"}, {}),
    "home_start": ({"start_from_home": True}, {}),
    "nearest_start": ({"start_from_nearest": True}, {}),
    "restarts": ({}, {"restart_after": 10}),
    "progress_restarts": ({}, {"restart_window": 40, "max_restarts": 1}),
    "polish": ({}, {"polish_generations": 3}),
    "alpha_once": ({"alpha_once_learned": True}, {}),
    "solved_first": ({}, {"solved_first": True}),
    "small_population": ({}, {"pop_size": 4}),
    "hybrid": ({"manifold_generations": 5}, {}),
    "search_shape": ({"search_shape": SHAPE_WEIGHT}, {}),
    "hindsight": ({"hindsight": True}, {}),
    "subspace": ({"subspace_generations": SUBSPACE_GENERATIONS}, {}),
    "fallback": ({"fallback_window": FALLBACK_WINDOW}, {}),
    "small_manifold": ({"manifold_generations": 5, "manifold_pop_size": 4,
                        "manifold_sigma": 0.05}, {}),
    "hybrid_uncertainty": ({"manifold_generations": 5, "sigma0_rule": "uncertainty"}, {}),
    "tiled": ({}, {}, "tiled"),
    "warm_starts": ({"sigma0_rule": "uncertainty", "start_from_home": True},
                    {"polish_generations": 3}),
    "common": EFFICIENT,
    "common_tiled": (*EFFICIENT, "tiled"),
    "efficient": None,  # the preset's own: Setting.efficient()
    "efficient_nearest": ("efficient", {"start_from_nearest": True}, {}),
    # the reaching --efficient of session 5 (no nearest start; on today's code, which
    # decides "PS knows nothing at τ" per cell of a tiled skill)
    "efficient_s5": ("efficient", {"start_from_nearest": False, "hindsight": None,
                                   "subspace_generations": None, **NO_FALLBACK}, {}),
    "efficient_restarts": ("efficient", {}, {"restart_window": 40, "max_restarts": 1}),
    # session 7's --efficient: the first stage of hybrid, the search's default Nλ
    "efficient_s7": ("efficient", {k: LearnerConfig._field_defaults[k]
                                   for k in ("manifold_pop_size", "manifold_sigma",
                                             "hindsight", "subspace_generations",
                                             *NO_FALLBACK)},
                     {"pop_size": None}),  # the presets' own Nλ: es_search's default
    "efficient_shape": ("efficient", {"search_shape": SHAPE_WEIGHT}, {}),
    "efficient_hindsight": ("efficient", {"hindsight": True}, {}),
    # session 9's --efficient (the planar arm's has hindsight labels since session 10)
    "efficient_s9": ("efficient", {"hindsight": None, "subspace_generations": None,
                                   **NO_FALLBACK}, {}),
    # session 10's --efficient (reaching's has the two-stage search since session 11)
    "efficient_s10": ("efficient", {"subspace_generations": None, **NO_FALLBACK}, {}),
    # session 11's --efficient (reaching's has the fallback from home since session 12)
    "efficient_s11": ("efficient", NO_FALLBACK, {}),
    # the fallback with a cap of its own (session 13's first runs of efficient)
    "efficient_own_cap": ("efficient", {"fallback_own_cap": True}, {}),
    "efficient_after_subspace": ("efficient", {"fallback_after_subspace": True}, {}),
    # session 13's --efficient: without the last search from home (reaching's has it)
    "efficient_s13": ("efficient", {"retry_from_home": None, "retry_pop_size": None}, {}),
    # session 14's --efficient: the last search with the search's own Nλ (reaching's has
    # twice that since session 15)
    "efficient_s14": ("efficient", {"retry_pop_size": None}, {}),
    # the reaching preset's polish before session 13 (3 generations, not 1)
    "efficient_polish3": ("efficient", {}, {"polish_generations": 3}),
    # session 16's --efficient: the task's σ₀ (reaching's searches start with 0.07 since
    # session 17; on the planar arm = efficient, so left out there)
    "efficient_s16": ("efficient", {}, {"sigma0": None}),
    # session 4's reaching --efficient, for a before/after on one table
    "efficient_s4": ({"sigma0_rule": "uncertainty", "start_from_home": True,
                      "manifold_generations": 5}, {"polish_generations": 3}, "tiled"),
}
ALPHA = 1e-3


def tiled_skill(setting) -> dict:
    """The setting's skill, one per cell of a 2 × … × 2 grid over the task box."""
    dim = tasks.make(**setting.task).task_dim
    return {**setting.skill, "name": "tiled", "cells": [2] * dim,
            "base": setting.skill.get("name", "elm")}


def _applies(config, has_subspace: bool) -> bool:
    """Whether a variant's learner options apply to the preset: the two-stage search needs
    ``Task.subspace``; the fallback's switches need a fallback (reaching's preset)."""
    if (config.subspace_generations or config.fallback_after_subspace) and not has_subspace:
        return False
    return config.fallback_window is not None or not (config.fallback_own_cap
                                                      or config.fallback_after_subspace)


def variant_setting(base, name: str):
    """The setting of variant ``name`` on the preset ``base``."""
    if VARIANTS[name] is None:
        return base.efficient()
    if VARIANTS[name][0] == "efficient":  # the preset's --efficient with more options
        _, learner_opts, search_opts = VARIANTS[name]
        eff = base.efficient()
        search = {k: v for k, v in {**eff.search, **search_opts}.items()
                  if v is not None}  # None: the option's default (unset)
        return dataclasses.replace(eff, config=eff.config._replace(**learner_opts),
                                   search=search)
    learner_opts, search_opts, *tiled = VARIANTS[name]
    return dataclasses.replace(base, config=base.config._replace(**learner_opts),
                               search={**base.search, **search_opts},
                               skill=tiled_skill(base) if tiled else base.skill)


def variant_spec(base, name: str) -> dict:
    """JSON of what a variant changes: learner options, search, skill."""
    setting = variant_setting(base, name)
    changed = {k: v for k, v in setting.config._asdict().items()
               if getattr(base.config, k) != v}
    return {"learner": changed, "search": setting.search, "skill": setting.skill}


def summary(rollouts, capped, success, reference=None) -> dict:
    """Totals over seeds of ``rollouts`` (seeds, tasks); ``capped`` (seeds, tasks) bool:
    the searches that hit the cap without solving their task."""
    n3 = max(1, rollouts.shape[1] // 3)
    out = {"total": float(np.median(rollouts.sum(axis=1))),
           "mean_total": float(np.mean(rollouts.sum(axis=1))),
           "total_per_seed": rollouts.sum(axis=1).astype(int).tolist(),
           "mean_last_third": float(np.mean(rollouts[:, -n3:])),
           "median_last_third": float(np.median(rollouts[:, -n3:])),
           "first_10": float(np.median(rollouts[:, :10].sum(axis=1))),
           # the searches that did not hit the cap: free of the ±2,600 rollouts of one
           # capped search, the cost of the ordinary ones
           "total_uncapped": float(np.median(np.where(capped, 0, rollouts).sum(axis=1))),
           "capped": int(capped.sum()), "final_eval_success_rate": success}
    if reference is not None:  # per task: a PS search capped where scratch solved it
        out["capped_where_scratch_solved"] = int(reference)
    return out


def scratch_over_total(scratch, rollouts) -> dict:
    """median total from scratch / a variant's, and its 90 % bootstrap confidence interval
    over seeds (``jaxps.app.report.ratio_with_interval``; both (seeds, tasks), same tasks)."""
    ratio, ci = ratio_with_interval(scratch.sum(axis=1), rollouts.sum(axis=1))
    return {"scratch_over_total": ratio, "scratch_over_total_ci90": ci}


def scratch_reference(setting, exp, args, name: str, results: dict, curves: dict):
    """Run ``setting``'s search from home on the seeds' tasks into ``results[name]`` and
    ``curves[name]``; returns which of the (seeds, tasks) it solved."""
    t1 = time.perf_counter()
    learner = setting.build()
    scratch = run_scratch(learner, make_batch(learner, args.seed, args.seeds, make_params(
        learner, alpha=ALPHA, **exp.params)), 1, args.seed)
    solved = np.asarray(scratch.solved)
    curves[name] = np.asarray(scratch.n_rollouts)
    results[name] = {**summary(curves[name], ~solved, 0.0),
                     "wall_s": time.perf_counter() - t1}
    return solved


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/warm_start.json")
    p.add_argument("--task", choices=["planar-arm", "reaching"], default="planar-arm")
    p.add_argument("--links", type=int, default=None, help="planar arm: number of links")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=None)
    p.add_argument("--variants", nargs="*", default=None, choices=list(VARIANTS),
                   help="default: every variant the task supports")
    args = p.parse_args(argv)
    exp = get_experiment(args.task)
    base = exp.setting(args.quick and args.task == "reaching")
    task_spec = {**base.task, **({"n_links": args.links} if args.links else {})}
    if args.variants is None:  # the two-stage search needs a task with a subspace
        has_subspace = tasks.make(**task_spec).subspace is not None
        preset = base.efficient()  # a variant that is the preset on this task is left out
        args.variants = [v for v in VARIANTS if v == "efficient" or (
            variant_setting(base, v) != preset
            and _applies(variant_setting(base, v).config, has_subspace))]
    n_tasks = args.tasks or (30 if args.quick else base.config.n_train_tasks)
    base = dataclasses.replace(base, task=task_spec,
                               config=base.config._replace(n_train_tasks=n_tasks))
    cap = base.search.get("max_generations", 100)
    # the reference: the preset's own search from home (the variants' options are not in it)
    results, curves = {}, {}
    scratch_solved = scratch_reference(base, exp, args, "scratch", results, curves)
    pops = {variant_setting(base, v).search.get("pop_size") for v in args.variants}
    for pop in sorted(pops - {None, base.search.get("pop_size")}):
        scratch_reference(dataclasses.replace(base, search={**base.search, "pop_size": pop}),
                          exp, args, f"scratch_pop{pop}", results, curves)
    for name in args.variants:
        setting = variant_setting(base, name)
        learner = setting.build()
        batch = make_batch(learner, args.seed, args.seeds,
                           make_params(learner, alpha=ALPHA, **exp.params))
        t0 = time.perf_counter()
        _, hist, _ = run_batch(learner, batch, progress=None)
        wall = time.perf_counter() - t0
        rollouts = np.asarray(hist.rollouts)
        # hit the cap without solving (a search solved during polish may end at the cap)
        capped = (np.asarray(hist.generations) >= cap) & ~np.asarray(
            hist.r_opt >= batch.params.reward_threshold[:, None])
        results[name] = summary(rollouts, capped, float(np.median(
            hist.eval_success_rate[:, -1])), np.sum(capped & scratch_solved))
        results[name].update(wall_s=wall, restarts=int(np.sum(hist.restarts)),
                             from_home=int(np.sum(hist.from_home)),
                             from_nearest=int(np.sum(hist.from_nearest)),
                             median_sigma0=float(np.median(hist.sigma0[hist.generations > 0]))
                             if np.any(hist.generations > 0) else None)
        curves[name] = rollouts
        r = results[name]
        r.update(scratch_over_total(curves["scratch"], rollouts))
        print(f"  {name}: total {r['total']:.0f}, mean last third {r['mean_last_third']:.1f}, "
              f"held-out {r['final_eval_success_rate']:.2f}, capped {r['capped']}, "
              f"scratch/total {r['scratch_over_total']:.2f} ({wall:.1f} s)", flush=True)
    payload = {**_common.provenance(args), "task": task_spec, "n_seeds": args.seeds,
               "n_train_tasks": n_tasks, "alpha": ALPHA, "max_generations": cap,
               "variants": {k: variant_spec(base, k) for k in args.variants},
               "results": results}
    out = _common.write_json(args.out, payload)
    fig, ax = plt.subplots(figsize=(8, 4))
    x = np.arange(1, n_tasks + 1)
    for name, r in curves.items():
        grey = "0.4" if name == "scratch" else "0.7" if name.startswith("scratch") else None
        ax.plot(x, np.mean(r, axis=0), label=name, color=grey, lw=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("training task")
    ax.set_ylabel(f"rollouts (mean of {args.seeds} seeds)")
    links = f" ({args.links} links)" if args.links else ""
    ax.set_title(f"{args.task}{links}: warm-start ablation")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    plt.close(fig)

    def ratio(r):
        ci = r.get("scratch_over_total_ci90")
        return "" if "scratch_over_total" not in r else f"{r['scratch_over_total']:.2f}" + (
            "" if ci is None else f" [{ci[0]:.1f}, {ci[1]:.1f}]")

    rows = [[k, r["total"], r["mean_total"], r["total_uncapped"], r["mean_last_third"],
             r["first_10"], r["capped"], r.get("capped_where_scratch_solved", ""),
             r["final_eval_success_rate"], ratio(r)] for k, r in results.items()]
    print(_common.table(rows, ["variant", "total (median)", "total (mean)", "uncapped",
                               "mean last third", "first 10", "capped",
                               "capped, scratch solved", "held-out success",
                               "scratch / total (90 % CI)"]))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
