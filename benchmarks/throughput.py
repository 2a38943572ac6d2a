"""Rollouts per second on the reaching model: jaxps's two backends (MJX; MuJoCo's C engine
through a host callback) against the raw ``mujoco.rollout`` call, and a whole search
generation against its rollouts alone.

    python benchmarks/throughput.py [--quick] [--backends c mjx] [--batches ...] --out X.json

Same model, horizon T and controls (the DMP trajectories of random θ) everywhere:

* ``jaxps c``: ``task.rollout_reward`` of ``make_reaching(backend="c")``, jitted: DMP in
  JAX, one ``mujoco.rollout`` call (persistent pool, all cores) through
  ``jax.pure_callback``, reward in JAX;
* ``mujoco.rollout``: the same C call alone on precomputed controls (the same model with
  its sensors, T + 1 steps, all cores): ``jaxps c`` / this = 1 − the callback's overhead;
* ``jaxps mjx``: ``make_reaching(backend="mjx")`` (on a CPU only at small batches);
* ``generation <backend>``: one CMA-ES generation of B/Nλ learners (ask, DMP, rollouts,
  tell, bookkeeping) on that backend (MJX: at the largest batch only); 1 − its rollouts/s
  over the backend's = the learner's overhead.

Timings are medians of ``--repeats`` calls after one warm-up call, whose time (compile
included) is ``compile_s``. With ``--profile`` the MJX rollout at the largest batch is
split into its parts (DMP alone, MJX steps alone, steps with contacts or all
constraints switched off). Writes JSON after every batch (a run cut short keeps its
numbers) and prints the table last.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxps import DMPConfig, SearchParams, es_search, make_dmp  # noqa: E402
from jaxps.stages import regularized_objective  # noqa: E402
from jaxps.tasks import mujoco_sim, reaching  # noqa: E402

TAU = (-0.3, 0.45)


def timed(fn, repeats):
    """(compile-and-first-call seconds, median of ``repeats`` further calls)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)


def raw_c_rollout():
    """(controls (B, T, 7) -> results, threads) of the bare C call jaxps's C backend makes."""
    engine = mujoco_sim.c_rollout(Path(reaching.model_path()).read_text(), reaching.HOME, "hand")
    return engine.run, engine.threads


def generation_fn(task, n_learners: int):
    """One CMA-ES generation for n_learners searches: () -> best rewards."""
    search = es_search(task.num_params)
    params = SearchParams(jnp.float32(task.sigma0))
    tau = jnp.asarray(TAU)
    objective = regularized_objective(task, tau, task.theta_home, 1e-3)

    def one(key):
        carry = search.init(key, task.theta_home, params, (-1.0, -1.0))
        return search.generation(carry, objective, params, task.reward_threshold).best_reward

    keys = jax.random.split(jax.random.key(1), n_learners)
    f = jax.jit(jax.vmap(one))
    return (lambda: f(keys)), search.pop_size


def dmp_controls(n_steps: int):
    """thetas (B, F) -> the servo targets (B, T, 7) that the reaching task's DMP gives."""
    dmp = make_dmp(DMPConfig(n_dof=7, n_kernels=3, n_steps=n_steps, duration=0.01 * n_steps,
                             canonical="linear", learn_goal=True))
    home = jnp.asarray(reaching.HOME, jnp.float32)
    return jax.jit(jax.vmap(lambda th: dmp.rollout(th, home, home).pos))


def profile_mjx(task, n_steps, thetas, repeats):
    """Seconds per call at this batch for the parts of an MJX rollout."""
    import mujoco
    from mujoco import mjx

    q_des = dmp_controls(n_steps)
    home = jnp.asarray(reaching.HOME, jnp.float32)

    def steps(disable=0):
        model = reaching.load_model()
        model.opt.disableflags |= disable
        mx = mjx.put_model(model, impl="jax")
        d0 = mjx.forward(mx, mjx.make_data(mx, impl="jax").replace(qpos=home))
        f = jax.jit(jax.vmap(lambda q: jax.lax.scan(
            lambda d, u: (mjx.step(mx, d.replace(ctrl=u)), None), d0, q)[0].qpos))
        q = q_des(thetas)
        return lambda: f(q)

    flags = mujoco.mjtDisableBit
    parts = {"DMP integration": lambda: q_des(thetas),
             "MJX steps": steps(), "MJX steps, contacts off": steps(flags.mjDSBL_CONTACT),
             "MJX steps, constraints off": steps(flags.mjDSBL_CONSTRAINT),
             "whole rollout (DMP + MJX + reward)":
                 lambda: jax.jit(task.rollout_reward)(thetas, jnp.asarray(TAU))[0]}
    return {name: timed(fn, repeats)[1] for name, fn in parts.items()}


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/throughput.json")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--batches", type=int, nargs="*", default=None)
    p.add_argument("--backends", nargs="*", default=None, choices=["c", "mjx"],
                   help="default: c on a CPU, c and mjx on a GPU")
    p.add_argument("--mjx-max-batch", type=int, default=None,
                   help="skip MJX above this batch (default: 64 on a CPU)")
    p.add_argument("--profile", action="store_true", help="split the MJX rollout into parts")
    args = p.parse_args(argv)
    on_cpu = jax.default_backend() == "cpu"
    n_steps = 60
    batches = args.batches or ([64, 256, 1024] if args.quick else [16, 256, 1024, 16384])
    backends = args.backends or (["c"] if on_cpu else ["c", "mjx"])
    mjx_max = args.mjx_max_batch or (64 if on_cpu else max(batches))
    tasks = {b: reaching.make_reaching(n_kernels=3, n_steps=n_steps, backend=b)
             for b in backends}
    any_task = next(iter(tasks.values()))
    q_des = dmp_controls(n_steps)
    raw, threads = raw_c_rollout()
    rps, compile_s, profile = {}, {}, {}

    def record(impl, b, first, t, n=None):
        rps.setdefault(impl, {})[b] = (n or b) / t
        compile_s.setdefault(impl, {})[b] = first

    def write(done):
        return _common.write_json(args.out, {
            **_common.provenance(args), "n_steps": n_steps, "cpu_threads": os.cpu_count(),
            "c_threads": threads, "backends": backends, "batches": done,
            "rollouts_per_s": rps, "compile_s": compile_s, "profile_s": profile})

    done = []
    for b in batches:
        thetas = 0.1 * jax.random.normal(jax.random.key(b), (b, any_task.num_params))
        controls = np.asarray(q_des(thetas), np.float64)
        record("mujoco.rollout", b, *timed(lambda c=controls: raw(c), args.repeats))
        for name, task in tasks.items():
            if name == "mjx" and b > mjx_max:
                continue
            reward = jax.jit(lambda th, t=task: t.rollout_reward(th, jnp.asarray(TAU))[0])
            record(f"jaxps {name}", b, *timed(lambda th=thetas, f=reward: f(th), args.repeats))
            if name == "mjx" and b != max(batches):
                continue  # each MJX shape is a long compile: the generation at the largest only
            gen, pop = generation_fn(task, max(1, b // 13))
            first, t = timed(gen, args.repeats)
            record(f"generation {name}", b, first, t, max(1, b // 13) * pop)
        if args.profile and "mjx" in tasks and b == max(batches):
            profile[b] = profile_mjx(tasks["mjx"], n_steps, thetas, args.repeats)
        done.append(b)
        out = write(done)
        print(f"  batch {b}: done", flush=True)
    impls = list(rps)
    rows = [[b, *[rps[i].get(b, float("nan")) for i in impls]] for b in done]
    print(_common.table(rows, ["batch", *[f"{i} [rollouts/s]" for i in impls]]))
    for b in done:
        parts = [f"jaxps c / mujoco.rollout {rps['jaxps c'][b] / rps['mujoco.rollout'][b]:.2f}"
                 if "jaxps c" in rps else ""]
        for name in backends:
            if b in rps.get(f"generation {name}", {}):
                over = 1 - rps[f"generation {name}"][b] / rps[f"jaxps {name}"][b]
                parts.append(f"learner overhead ({name}) {over:.0%}")
        print(f"  batch {b}: " + ", ".join(x for x in parts if x))
    for b, prof in profile.items():
        print(_common.table([[k, v] for k, v in prof.items()], [f"MJX part, batch {b}", "s"]))
    print("compile [s]: " + ", ".join(f"{i} {min(v.values()):.1f}" for i, v in compile_s.items())
          + f"; wrote {out}")


if __name__ == "__main__":
    main()
