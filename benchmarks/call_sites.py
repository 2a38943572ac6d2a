"""How many times does a compiled chunk hold the task's rollout? Call sites and compile time.

    python benchmarks/call_sites.py [--quick] [--presets NAME ...] [--backend c|mjx] \
        [--learners B] [--chunk N] --out X.json

XLA compiles a simulator once per place in the program that calls it: a chunk of tasks
whose plan calls the rollout from five stages holds five copies of MJX's step (minutes
to compile on a GPU). Per preset, the chunk ``run_batch`` compiles (``jit(vmap(
run_tasks))`` over B learners and N tasks) is traced with the task's ``rollout_reward``
wrapped in a call of its own (a nested ``jit``), and the call sites are counted in its
jaxpr (every nested jaxpr: loops, conditionals, inner calls): the plan's loop and the
held-out evaluation, or the loop alone where the task's rollout is a large program
(``Task.one_call_site``: reaching on MJX), the evaluation riding in the loop's call; then
the chunk is lowered and compiled on the device at hand (seconds: ``lower_s``,
``compile_s``; ``hlo_lines``: the lines of the optimized HLO, the program's size).
``ops_by_source``: the lowered program's operations by the innermost source file that
made them (a jaxps module, else the library's top package; ``(no source)`` where the
location names none): where the program's size comes from.
Reaching runs on ``--backend`` (default: MuJoCo's C engine on a CPU).
JSON per preset and a printed table.
"""

from __future__ import annotations

import collections
import dataclasses
import re
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import jaxps  # noqa: E402
from jaxps import make_batch, make_learner  # noqa: E402
from jaxps.app.presets import EXPERIMENTS, get_experiment  # noqa: E402

MARK = "jaxps_rollout"


def marked(learner):
    """The learner with its task's rollout as a call named ``MARK`` in every jaxpr."""
    task = learner.task

    def jaxps_rollout(thetas, tau):  # a nested jit: one ``pjit`` equation of this name
        return task.rollout_reward(thetas, tau)

    rollout = jax.jit(jaxps_rollout)
    return make_learner(task._replace(rollout_reward=rollout), learner.skill, learner.search,
                        plan=learner.plan, config=learner.config)


def call_sites(jaxpr) -> int:
    """Equations named ``MARK`` in a (closed) jaxpr and all the jaxprs nested in it."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    count = 0
    for eqn in jaxpr.eqns:
        if str(eqn.params.get("name", "")) == MARK:
            count += 1
            continue
        for value in eqn.params.values():
            for sub in (value if isinstance(value, (tuple, list)) else (value,)):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    count += call_sites(sub)
    return count


_ALIAS = re.compile(r"^(#loc\d*) = loc\((.*)\)$", re.M)
_OP = re.compile(r"^\s*(?:%\S+ = )?\"?[a-z_]+\.[a-z_.]+\b.*loc\((#loc\d*)\)\s*$", re.M)
_TOKEN = re.compile(r'#loc\d*|"([^"]+\.py)":\d+')  # a location's reference or file
_PACKAGE = str(Path(jaxps.__file__).parent.parent) + "/"  # the folder above jaxps/


def ops_by_source(stablehlo: str) -> dict[str, int]:
    """Operations of a lowered program (``Lowered.as_text(debug_info=True)``) by the
    innermost source file of their location: ``jaxps/...py``, else the top package of
    the file (``evosax``, ``jax``), else ``(no source)``; largest first."""
    alias = dict(_ALIAS.findall(stablehlo))
    files: dict[str, list[str]] = {}

    def frames(ref: str, depth: int = 0) -> list[str]:
        """The files of a location, innermost first (as they are written)."""
        if ref not in files:
            found = []
            for token in _TOKEN.finditer(alias.get(ref, "") if depth < 200 else ""):
                found += [token[1]] if token[1] else frames(token[0], depth + 1)
            files[ref] = found
        return files[ref]

    counts = collections.Counter()
    for ref in _OP.findall(stablehlo):
        found = frames(ref)
        ours = [f for f in found if _source(f).startswith("jaxps/")]
        counts[_source((ours or found)[0]) if found else "(no source)"] += 1
    return dict(counts.most_common())


def _source(path: str) -> str:
    """A file's name in the table: relative to the checkout, else its installed package."""
    if "site-packages/" in path:
        installed = path.split("site-packages/")[-1]
        return installed if installed.startswith("jaxps/") else installed.split("/")[0]
    return path[len(_PACKAGE):] if path.startswith(_PACKAGE) else path


def measure(name: str, args) -> dict:
    exp = get_experiment(name).setting(True)
    if exp.task["name"] == "reaching":
        exp = exp.with_task(backend=args.backend)
    exp = dataclasses.replace(exp, config=exp.config._replace(n_train_tasks=args.chunk))
    learner = marked(exp.build())
    n_seeds = max(1, args.learners // len(exp.alphas))
    batch = make_batch(learner, 0, n_seeds, exp.learner_params(learner))
    state = jax.jit(jax.vmap(learner.init))(batch.keys, batch.params)
    chunk = jax.vmap(learner.run_tasks)
    inputs = (state, batch.taus, batch.eval_taus, batch.params)
    sites = call_sites(jax.make_jaxpr(chunk)(*inputs))
    t0 = time.perf_counter()
    lowered = jax.jit(chunk).lower(*inputs)
    lower_s = time.perf_counter() - t0
    by_source = ops_by_source(lowered.as_text(debug_info=True))
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    return {"preset": name, "plan": list(learner.stage_names[1:]),
            "learners": int(batch.keys.shape[0]), "chunk_tasks": args.chunk,
            "call_sites": sites, "lower_s": lower_s, "compile_s": compile_s,
            "hlo_lines": compiled.as_text().count("\n"), "ops_by_source": by_source}


def main(argv=None) -> dict:
    p = _common.parser(__doc__.splitlines()[0], "results/call_sites.json")
    p.add_argument("--presets", nargs="*", default=sorted(EXPERIMENTS),
                   choices=sorted(EXPERIMENTS))
    p.add_argument("--backend", choices=["c", "mjx"], default="c")
    p.add_argument("--learners", type=int, default=8)
    p.add_argument("--chunk", type=int, default=10, help="tasks per chunk")
    args = p.parse_args(argv)
    if args.quick:
        args.learners, args.chunk = min(args.learners, 2), min(args.chunk, 2)
    rows = []
    for name in args.presets:
        rows.append(measure(name, args))
        r = rows[-1]
        print(f"  {name}: {r['call_sites']} rollout call sites, compile "
              f"{r['compile_s']:.1f} s", flush=True)
    payload = {**_common.provenance(args), "backend": args.backend, "rows": rows}
    _common.write_json(args.out, payload)
    print(_common.table([[r["preset"], len(r["plan"]), r["call_sites"], r["hlo_lines"],
                          r["lower_s"], r["compile_s"]] for r in rows],
                        ["preset", "stages", "rollout call sites", "optimized HLO lines",
                         "lower [s]", "compile [s]"]))
    for r in rows:
        ops = sum(r["ops_by_source"].values())
        top = list(r["ops_by_source"].items())[:8]
        print(f"{r['preset']}: {ops} lowered ops; " + ", ".join(
            f"{source} {n / ops:.0%}" for source, n in top))
    return payload


if __name__ == "__main__":
    main()
