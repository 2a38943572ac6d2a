"""Held-out success of a learned skill against the rollouts spent: PS against C-CMA-ES.

    python benchmarks/contextual.py --task {planar-arm,reaching} [--quick] [--seeds N] --out X.json

Per seed, every method is scored on the same M held-out tasks (the learners' own eval
tasks, ``make_batch``'s ``eval_taus``); success is the task's own test (``info.success``)
of the method's policy for each held-out task. Methods:

* ``ps``: the thesis's algorithm (the preset's setting, α = 1e-3 as in rollout_counts.py,
  the preset's params); its curve is (cumulative rollouts after training task k, held-out
  success of PS alone after task k) from the learner's TaskRecord history;
* ``ps_hybrid``: the same with the manifold search first (``manifold_search(5)``);
* ``ps_efficient``: the efficient preset (``planar-arm-efficient``, ``reaching``: its plan,
  skill and search);
* ``nearest``: the θ* of the nearest solved training task (the ``nearest`` skill);
* ``ccmaes``: contextual CMA-ES (``jaxps.search.contextual``, Abdolmaleki et al. 2017)
  learning an affine policy θ = Aᵀφ(τ), φ(τ) = (1, τ), on the task itself: each
  generation draws λ fresh training contexts (``task.sample_train``), one θ_i ~ π(·|τ_i)
  per context (``ask``, mean θ_home, σ₀ = the task's σ₀, λ = 4 + ⌊3 ln(F + E)⌋(1 + 2E)),
  one rollout each, ``tell``. Every ``--ccmaes-eval-every`` generations the mean policy
  Aᵀφ(τ) is rolled out on the held-out tasks. Those evaluation rollouts are NOT counted
  as training rollouts (neither are the learners' held-out evaluations); the x axis is
  the training episodes, generations × λ. All seeds run in one jitted, vmapped
  ``lax.scan``, cut into equal chunks (compiled once) so that progress can be printed;
* ``scratch``: what solving the held-out tasks themselves costs: the preset's search
  (CMA-ES) from home on each of the M held-out tasks (``run_scratch``). Its x axis means
  something else: cumulative rollouts spent on the held-out tasks themselves (in their
  order), y = the fraction of the M held-out tasks solved so far. It is the cost of not
  generalizing at all.

Every method's policy before any rollout is θ_home (PS and nearest predict a zero
offset, C-CMA-ES starts at A = (θ_home, 0)), so each learner's curve starts at home's
held-out success; scratch starts at 0.

Budgets of C-CMA-ES (``--budget``, training episodes): 50,000 on the planar arm and
150,000 on reaching by default (quick: 3,000 / 4,000), chosen so that its curve is seen
to plateau: measured to 100,000 episodes (planar arm, 8 seeds) and 300,000 (reaching, 1
seed), its held-out success levels off after about 10,000 episodes on the planar arm
(0.3-0.45) and after about 150,000 on reaching (0.15-0.35), far below 80 %.

Outputs: the JSON (provenance, settings; per method the median and quartiles over seeds
on a common log-spaced grid of rollouts, per seed the rollouts at which held-out success
first reaches 80 % (null: never), the final success, the total rollouts and the raw
curves), a PNG next to it (held-out success against total rollouts, log x, median and
IQR per method, dashed line at 0.8), and a table: method, median rollouts to 80 %
(seeds that never get there count as infinite; "not reached, best X at N rollouts"
where the median is infinite), final held-out success, wall time (compile included).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from rollout_counts import BEST_ALPHA  # noqa: E402

from jaxps import make_batch, make_params, run_batch, run_scratch  # noqa: E402
from jaxps.app.presets import get_experiment  # noqa: E402
from jaxps.search.contextual import make_contextual_cmaes  # noqa: E402

TARGET = 0.8  # held-out success that counts as "learned"
MANIFOLD_GENERATIONS = 5  # the hybrid search's first stage
METHODS = ("ps", "ps_hybrid", "ps_efficient", "nearest", "ccmaes", "scratch")
BUDGET = {"planar-arm": 50_000, "reaching": 150_000}  # C-CMA-ES training episodes
QUICK_BUDGET = {"planar-arm": 3_000, "reaching": 4_000}
EVAL_EVERY = {"planar-arm": 5, "reaching": 10}  # C-CMA-ES generations between evaluations
QUICK_TASKS = (20, 16)  # --quick: training tasks, held-out tasks
GRID_POINTS = 100


def parse(argv):
    p = _common.parser(__doc__.splitlines()[0], "results/contextual.json")
    p.add_argument("--task", choices=["planar-arm", "reaching"], default="planar-arm")
    p.add_argument("--seeds", type=int, default=None, help="default 8 (quick: 2)")
    p.add_argument("--tasks", type=int, default=None,
                   help="training tasks of the learners (default: the preset's; quick: 20)")
    p.add_argument("--eval-tasks", type=int, default=None,
                   help="held-out tasks per seed (default: the preset's; quick: 16)")
    p.add_argument("--budget", type=int, default=None,
                   help="C-CMA-ES training episodes (default: planar-arm 30,000, reaching "
                        "60,000; quick: 3,000 / 4,000)")
    p.add_argument("--ccmaes-eval-every", type=int, default=None,
                   help="C-CMA-ES generations between held-out evaluations "
                        "(default: planar-arm 5, reaching 10)")
    p.add_argument("--ccmaes-features", choices=["affine", "quadratic"], default="affine")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    return p.parse_args(argv)


def base_setting(args):
    """(experiment, setting of the thesis's algorithm with the task-count overrides)."""
    exp = get_experiment({"reaching": "reaching-thesis"}.get(args.task, args.task))
    setting = exp.setting(args.quick)
    n_train, n_eval = QUICK_TASKS if args.quick else (None, None)
    n_train, n_eval = args.tasks or n_train, args.eval_tasks or n_eval
    config = setting.config
    config = config._replace(n_train_tasks=n_train or config.n_train_tasks,
                             n_eval_tasks=n_eval or config.n_eval_tasks)
    return exp, dataclasses.replace(setting, config=config)


def learner_settings(setting) -> dict:
    """Method name -> Setting of the learner methods."""
    def hybrid(s):
        manifold = {"name": "manifold", "generations": MANIFOLD_GENERATIONS}
        return dataclasses.replace(s, plan=(manifold, *s.plan))

    efficient = get_experiment(setting.name, efficient=True)
    efficient = dataclasses.replace(efficient, config=setting.config, task=setting.task)
    nearest = {"name": "nearest", "capacity": setting.config.n_train_tasks}
    return {"ps": setting, "ps_hybrid": hybrid(setting), "ps_efficient": efficient,
            "nearest": dataclasses.replace(setting, skill=nearest)}


def run_learner(name, setting, exp, seed, n_seeds):
    """All seeds of one learner method in one call: (x (S, N), y (S, N), eval_taus, wall)."""
    learner = setting.build()
    extra = {} if setting.skill["name"] == "nearest" else exp.params  # the ELM's ridge
    batch = make_batch(learner, seed, n_seeds, make_params(learner, alpha=BEST_ALPHA, **extra))
    n_tasks = setting.config.n_train_tasks
    chunk = 10 if n_tasks % 10 == 0 else None
    t0 = time.perf_counter()
    _, hist, _ = run_batch(learner, batch, chunk,
                           progress=lambda m: print(f"  {name}: {m}", flush=True))
    wall = time.perf_counter() - t0
    x = np.cumsum(np.asarray(hist.rollouts, np.int64), axis=1)
    y = np.asarray(hist.eval_success_rate, np.float64)
    return x, y, np.asarray(batch.eval_taus), wall


def run_scratch_heldout(learner, batch, seed):
    """CMA-ES from home on each seed's held-out tasks: (x (S, M), y (S, M), wall)."""
    t0 = time.perf_counter()
    result = run_scratch(learner, batch._replace(taus=batch.eval_taus), 1, seed)
    wall = time.perf_counter() - t0
    x = np.cumsum(np.asarray(result.n_rollouts, np.int64), axis=1)
    solved = np.asarray(result.solved, np.float64)
    return x, np.cumsum(solved, axis=1) / solved.shape[1], wall


def home_success(task, eval_taus) -> np.ndarray:
    """Held-out success of θ_home per seed: (S,)."""
    def one(taus):
        _, info = jax.vmap(lambda t: task.rollout_reward(task.theta_home[None], t))(taus)
        return jnp.mean(info.success[:, 0])

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(eval_taus)), np.float64)


def make_ccmaes_block(task, es, eval_every: int):
    """block((state, key), eval_taus (M, E)) -> ((state, key), held-out success ()):
    ``eval_every`` generations of C-CMA-ES, then its mean policy on the held-out tasks."""
    def rollout_each(thetas, taus):  # one θ per task: (N, F), (N, E) -> reward, info (N,)
        reward, info = jax.vmap(lambda th, t: task.rollout_reward(th[None], t))(
            thetas.astype(jnp.float32), taus)
        return reward[:, 0], jax.tree.map(lambda a: a[:, 0], info)

    def generation(state, key):
        k_ctx, k_ask = jax.random.split(key)
        contexts = task.sample_train(k_ctx, es.pop_size)  # (λ, E), fresh every generation
        thetas, state = es.ask(k_ask, state, contexts)
        rewards, _ = rollout_each(thetas, contexts)
        return es.tell(None, contexts, thetas, rewards, state), None

    def block(carry, eval_taus):
        state, key = carry
        key, k_gen = jax.random.split(key)
        state, _ = jax.lax.scan(generation, state, jax.random.split(k_gen, eval_every))
        thetas = jax.vmap(lambda t: es.mean(state, t))(eval_taus)
        _, info = rollout_each(thetas, eval_taus)  # evaluation: not training rollouts
        return (state, key), jnp.mean(info.success)

    return block


def ccmaes_plan(budget: int, pop_size: int, eval_every: int) -> tuple[int, int]:
    """(evaluation blocks per chunk, chunks): about 10 chunks covering >= budget episodes."""
    blocks = max(1, math.ceil(budget / (pop_size * eval_every)))
    per_chunk = max(1, math.ceil(blocks / 10))
    return per_chunk, math.ceil(blocks / per_chunk)


def run_ccmaes(task, eval_taus, args, n_seeds):
    """All seeds in one jitted, vmapped scan (run in equal chunks): (x (S, B), y (S, B),
    wall, info dict)."""
    es = make_contextual_cmaes(task.num_params, task.task_dim,
                               features=args.ccmaes_features)
    budget = args.budget or (QUICK_BUDGET if args.quick else BUDGET)[args.task]
    eval_every = args.ccmaes_eval_every or EVAL_EVERY[args.task]
    per_chunk, n_chunks = ccmaes_plan(budget, es.pop_size, eval_every)
    block = make_ccmaes_block(task, es, eval_every)

    def chunk(carry, taus):
        return jax.lax.scan(lambda c, _: block(c, taus), carry, None, length=per_chunk)

    state0 = es.init(None, task.theta_home, task.sigma0)
    states = jax.tree.map(lambda a: jnp.broadcast_to(a, (n_seeds, *a.shape)), state0)
    keys = jax.random.split(jax.random.key(args.seed + 20_000), n_seeds)
    taus = jnp.asarray(eval_taus)
    t0 = time.perf_counter()
    run_chunk = jax.jit(jax.vmap(chunk)).lower((states, keys), taus).compile()
    print(f"  ccmaes: compiled {per_chunk * eval_every} generations x {es.pop_size} for "
          f"{n_seeds} seeds in {time.perf_counter() - t0:.1f} s", flush=True)
    carry, parts = (states, keys), []
    for c in range(n_chunks):
        carry, success = run_chunk(carry, taus)
        parts.append(np.asarray(success, np.float64))
        episodes = (c + 1) * per_chunk * eval_every * es.pop_size
        print(f"  ccmaes: episodes {episodes:7d} | median held-out success "
              f"{np.median(parts[-1][:, -1]):.2f} | sigma {np.median(carry[0].sigma):.3g} "
              f"| total {time.perf_counter() - t0:6.1f} s", flush=True)
    y = np.concatenate(parts, axis=1)
    x = np.broadcast_to((np.arange(y.shape[1]) + 1) * eval_every * es.pop_size, y.shape)
    info = {"pop_size": es.pop_size, "budget": int(budget), "episodes": int(x[0, -1]),
            "generations": int(y.shape[1] * eval_every), "eval_every": eval_every,
            "features": args.ccmaes_features, "sigma0": float(task.sigma0)}
    return x, y, time.perf_counter() - t0, info


def on_grid(x, y, y0, grid) -> np.ndarray:
    """Step functions of the curves (x, y) (S, K) at the grid (G,): the value of the last
    point at or before each grid x, y0 (S,) before the first one. (S, G)"""
    out = np.empty((x.shape[0], grid.shape[0]))
    for s in range(x.shape[0]):
        idx = np.searchsorted(x[s], grid, side="right") - 1
        out[s] = np.where(idx >= 0, y[s][np.maximum(idx, 0)], y0[s])
    return out


def first_reach(x, y, target=TARGET) -> list:
    """Per seed the rollouts at which y first reaches ``target``, None where never."""
    return [int(xs[np.argmax(ys >= target - 1e-9)]) if np.any(ys >= target - 1e-9) else None
            for xs, ys in zip(x, y, strict=True)]


def _listed(values) -> list:
    return [None if not np.isfinite(v) else float(v) for v in values]


def summarize(x, y, y0, grid, wall) -> dict:
    """One method's JSON entry: curves on the grid (null from the second grid point past its
    longest seed's last rollout; finished seeds hold their final value), per seed
    rollouts to reach TARGET, final success and totals, and its raw curves."""
    values = on_grid(x, y, y0, grid)
    end = x[:, -1].max()
    values[:, np.concatenate([[False], grid[:-1] >= end])] = np.nan  # one point past the end
    q25, med, q75 = (np.percentile(values, q, axis=0) for q in (25, 50, 75))
    reach = first_reach(x, y)
    reach_inf = [np.inf if r is None else r for r in reach]
    points = np.unique(x)  # every seed's breakpoints: the median curve exactly
    exact = np.median(on_grid(x, y, y0, points), axis=0)
    best = int(np.argmax(exact))
    return {
        "median": _listed(med), "q25": _listed(q25), "q75": _listed(q75),
        "rollouts_to_target": reach,
        "rollouts_to_target_median": (None if not np.isfinite(np.median(reach_inf))
                                      else float(np.median(reach_inf))),
        "seeds_reaching_target": int(sum(r is not None for r in reach)),
        "best_median_success": float(exact[best]), "best_at_rollouts": int(points[best]),
        "final_success": [float(v) for v in y[:, -1]],
        "final_success_median": float(np.median(y[:, -1])),
        "total_rollouts": [int(v) for v in x[:, -1]],
        "start_success": [float(v) for v in y0],
        "wall_s": float(wall),
        "curves": [{"x": [int(v) for v in xs], "y": [float(v) for v in ys]}
                   for xs, ys in zip(x, y, strict=True)],
    }


def plot(path, grid, results: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.8))
    for name, r in results.items():
        med, q25, q75 = (np.asarray([np.nan if v is None else v for v in r[k]])
                         for k in ("median", "q25", "q75"))
        style = ":" if name == "scratch" else "-"
        label = "scratch (rollouts on the held-out tasks)" if name == "scratch" else name
        (line,) = ax.plot(grid, med, style, label=label, lw=1.6)
        ax.fill_between(grid, q25, q75, color=line.get_color(), alpha=0.15, lw=0)
    ax.axhline(TARGET, color="k", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("total rollouts (training episodes)")
    ax.set_ylabel("held-out success")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table_rows(results: dict) -> list[list]:
    rows = []
    for name, r in results.items():
        med = r["rollouts_to_target_median"]
        reach = (f"{med:,.0f}" if med is not None else
                 f"not reached, best {r['best_median_success']:.2f} at "
                 f"{r['best_at_rollouts']:,.0f} rollouts")
        n_seeds = len(r["final_success"])
        rows.append([name, reach, f"{r['seeds_reaching_target']}/{n_seeds}",
                     f"{r['final_success_median']:.2f}",
                     f"{np.median(r['total_rollouts']):,.0f}", f"{r['wall_s']:.1f}"])
    return rows


def reference(setting, exp, seed, n_seeds):
    """(learner, batch) of the thesis's algorithm: its eval_taus (S, M, E) are every method's
    held-out tasks (all learners of one seed sample the same ones)."""
    learner = setting.build()
    return learner, make_batch(learner, seed, n_seeds,
                               make_params(learner, alpha=BEST_ALPHA, **exp.params))


def run_methods(args, exp, setting, n_seeds) -> tuple[dict, dict, dict]:
    """Run the chosen methods: (curves {name: (x, y, y0)}, wall times, C-CMA-ES info)."""
    learner, batch = reference(setting, exp, args.seed, n_seeds)
    eval_taus = np.asarray(batch.eval_taus)
    y0 = home_success(learner.task, eval_taus)
    curves, walls, cc_info = {}, {}, {}
    for name, method_setting in learner_settings(setting).items():
        if name not in args.methods:
            continue
        x, y, taus, walls[name] = run_learner(name, method_setting, exp, args.seed, n_seeds)
        if not np.array_equal(taus, eval_taus):
            raise RuntimeError(f"{name}: held-out tasks differ from the other methods'")
        curves[name] = (x, y, y0)
        print(f"  {name}: {walls[name]:.1f} s", flush=True)
    if "ccmaes" in args.methods:
        x, y, walls["ccmaes"], cc_info = run_ccmaes(learner.task, eval_taus, args, n_seeds)
        curves["ccmaes"] = (x, y, y0)
        print(f"  ccmaes: {walls['ccmaes']:.1f} s", flush=True)
    if "scratch" in args.methods:
        x, y, walls["scratch"] = run_scratch_heldout(learner, batch, args.seed)
        curves["scratch"] = (x, y, np.zeros(n_seeds))
        print(f"  scratch: {walls['scratch']:.1f} s", flush=True)
    return curves, walls, cc_info


def main(argv=None):
    args = parse(argv)
    exp, setting = base_setting(args)
    n_seeds = args.seeds or (2 if args.quick else 8)
    config = setting.config
    print(f"{args.task}: {n_seeds} seeds, {config.n_train_tasks} training tasks, "
          f"{config.n_eval_tasks} held-out tasks, methods {' '.join(args.methods)}", flush=True)
    curves, walls, cc_info = run_methods(args, exp, setting, n_seeds)
    lo = max(1, min(int(x[:, 0].min()) for x, _, _ in curves.values()))
    hi = max(int(x[:, -1].max()) for x, _, _ in curves.values())
    grid = np.geomspace(lo, max(hi, lo + 1), GRID_POINTS)
    results = {m: summarize(x, y, y0, grid, walls[m]) for m, (x, y, y0) in curves.items()}
    search = setting.search
    payload = {
        **_common.provenance(args), "task": args.task, "n_seeds": n_seeds,
        "n_train_tasks": config.n_train_tasks, "n_eval_tasks": config.n_eval_tasks,
        "alpha": BEST_ALPHA, "params": exp.params, "search": search, "skill": setting.skill,
        "manifold_generations": MANIFOLD_GENERATIONS, "target_success": TARGET,
        "ccmaes": cc_info,
        "notes": ["held-out evaluation rollouts are not counted as training rollouts",
                  "scratch: x = rollouts spent on the held-out tasks themselves, y = "
                  "fraction of them solved so far"],
        "grid_rollouts": [float(g) for g in grid], "methods": results,
    }
    out = _common.write_json(args.out, payload)
    plot(out.with_suffix(".png"), grid, results,
         f"{args.task}: held-out success, median and IQR over {n_seeds} seeds")
    print(_common.table(table_rows(results),
                        ["method", f"rollouts to {TARGET:.0%} held-out (median)",
                         f"seeds reaching {TARGET:.0%}", "final held-out success",
                         "total rollouts (median)", "wall s"]))
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return payload


if __name__ == "__main__":
    main()
