"""Which skill should ``make_learner(task)`` take? Each skill on tasks of known shape.

    python benchmarks/default_skill.py [--quick] [--seeds N] [--seed S] [--tasks N]
        [--families linear quadratic planar-arm] [--skills select elm ...] --out X.json

The learner is ``make_learner(task, skill)`` with the default search and the thesis's
plan (a search from θ_PS), α = 1e-3, ridge 1e-5; only the skill changes. Families:

* ``linear``: θ*(τ) = A τ + b exactly (F = 4, E = 2), R = −‖θ − θ*(τ)‖², tolerance 0.02;
* ``quadratic``: θ*(τ) a quadratic of τ, the same reward;
* ``planar-arm``: the 10-DOF planar arm (redundant: many θ reach a target).

Per family and skill (median over seeds, 90 % bootstrap interval): held-out success of PS
alone after the last task, the fraction of the last third of the training tasks that
θ_PS solved with no search (1 rollout: the PS check), total rollouts, and for ``select``
the base it predicts with at the end (``TaskRecord.skill_form``) per seed.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import jaxps  # noqa: E402

FAMILIES = ("linear", "quadratic", "planar-arm")
SKILLS = ("select", "elm", "local", "polynomial")
TOLERANCE = 0.02
A = jnp.array([[0.8, -0.3], [0.2, 0.5], [-0.4, 0.6], [0.1, 0.9]])
B = jnp.array([0.1, -0.2, 0.3, 0.0])


def exact_solution(family: str, tau):
    """θ*(τ) (F,) of the linear and quadratic families."""
    linear = A @ tau + B
    if family == "linear":
        return linear
    t1, t2 = tau[0], tau[1]
    return linear + jnp.array([0.5 * t1 * t1, -0.4 * t1 * t2, 0.3 * t2 * t2, 0.6 * t1 * t2])


def make_family(family: str):
    if family == "planar-arm":
        return jaxps.make_planar_arm()

    def reward(theta, tau):
        error = jnp.linalg.norm(theta - exact_solution(family, tau))
        return -(error**2), (error, error <= TOLERANCE)

    return jaxps.make_task(family, task_low=[-1.0, -1.0], task_high=[1.0, 1.0],
                           theta_home=jnp.zeros(4), reward_threshold=-(TOLERANCE**2),
                           sigma0=0.3, reward=reward)


def parse(argv):
    p = _common.parser(__doc__.splitlines()[0], "results/default_skill.json")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--tasks", type=int, default=60)
    p.add_argument("--eval-tasks", type=int, default=32)
    p.add_argument("--families", nargs="*", default=list(FAMILIES), choices=FAMILIES)
    p.add_argument("--skills", nargs="*", default=list(SKILLS),
                   help="registered skills: NAME, NAME:key=value,... or NAME:{JSON options}")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.tasks, args.eval_tasks = min(args.seeds, 2), min(args.tasks, 12), 8
    return args


def _options(text: str) -> dict:
    """The options of a ``--skills NAME:OPTIONS`` entry: a JSON object, or
    ``key=value,key=value`` (numbers)."""
    if text.startswith("{"):
        return json.loads(text)
    return {k: float(v) for k, v in (item.split("=") for item in text.split(",") if item)}


def run_one(family: str, skill_name: str, args) -> dict:
    task = make_family(family)
    config = jaxps.LearnerConfig(n_train_tasks=args.tasks, n_eval_tasks=args.eval_tasks)
    name, _, options = skill_name.partition(":")
    learner = jaxps.make_learner(task, jaxps.skills.make(name, task, **_options(options)),
                                 config=config)
    params = jaxps.make_params(learner, alpha=1e-3, **(
        {"ridge": 1e-5} if "ridge" in learner.skill.default_params._fields else {}))
    batch = jaxps.make_batch(learner, args.seed, args.seeds, params)
    t0 = time.perf_counter()
    _, hist, _ = jaxps.run_batch(learner, batch, progress=None)
    wall = time.perf_counter() - t0
    third = args.tasks // 3
    held = hist.eval_success_rate[:, -1]
    no_search = np.mean(hist.rollouts[:, -third:] == 1, axis=1)
    totals = hist.rollouts.sum(axis=1)
    return {"family": family, "skill": skill_name, "wall_s": wall,
            "held_out": float(np.median(held)), "held_out_ci90": _common.median_interval(held),
            "held_out_per_seed": held.tolist(),
            "last_third_no_search": float(np.median(no_search)),
            "last_third_no_search_per_seed": no_search.tolist(),
            "total_rollouts": float(np.median(totals)),
            "final_form_per_seed": hist.skill_form[:, -1].tolist()}


def _with_interval(row) -> str:
    ci = row["held_out_ci90"]
    return f"{row['held_out']:.2f}" + ("" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]")


def main(argv=None) -> dict:
    args = parse(argv)
    rows = []
    for family in args.families:
        for skill in args.skills:
            rows.append(run_one(family, skill, args))
            r = rows[-1]
            print(f"  {family} / {skill}: held-out {r['held_out']:.2f}, last third without "
                  f"search {r['last_third_no_search']:.2f} ({r['wall_s']:.0f} s)", flush=True)
    payload = {**_common.provenance(args), "seeds": args.seeds,
               "seed": args.seed, "tasks": args.tasks, "eval_tasks": args.eval_tasks,
               "rows": rows}
    _common.write_json(args.out, payload)
    print(_common.table([[r["family"], r["skill"], _with_interval(r),
                          f"{100 * r['last_third_no_search']:.0f} %", r["total_rollouts"]]
                         for r in rows],
                        ["family", "skill", "held-out (90 % CI)", "last third, no search",
                         "total rollouts"]))
    return payload


if __name__ == "__main__":
    main()
