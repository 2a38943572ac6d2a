"""Rollouts per second on the reaching model: jaxps (DMP + MJX, one vmapped call) against
MuJoCo's C engine through ``mujoco.rollout``, and a full CMA-ES generation against its
rollouts alone.

    python benchmarks/throughput.py [--quick] --out results/throughput.json

Same model, same horizon T and the same controls (the DMP trajectories of random θ) for
every implementation. Timings are the median of ``--repeats`` runs after one warm-up call
(whose time, compile included, is reported as ``compile_s``). Writes the JSON
(``rollouts_per_s[impl][batch]``, ``steps_per_s[impl][batch]``, ``compile_s``, ``device``,
``cpu_threads``) and prints the table and the ratio jaxps / mujoco.rollout (all threads)
at the largest batch. At the largest batch it also profiles where a rollout's time goes
(``profile_s``: the DMP alone, the MJX steps alone, and the MJX steps with contacts or all
constraints switched off), so a missed target can be explained (``--no-profile`` skips it).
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

from jaxps import DMPConfig, SearchParams, es_search, make_dmp, regularized_objective  # noqa: E402
from jaxps.tasks import reaching  # noqa: E402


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


def main(argv=None):
    p = _common.parser(__doc__.splitlines()[0], "results/throughput.json")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--batches", type=int, nargs="*", default=None)
    p.add_argument("--no-profile", dest="profile", action="store_false",
                   help="skip the breakdown of a rollout's time at the largest batch")
    args = p.parse_args(argv)
    n_steps = 20 if args.quick else 60
    batches = args.batches or ([16, 64] if args.quick else [16, 1024, 16384])
    config = reaching.ReachingConfig(n_kernels=3, n_steps=n_steps)
    task = reaching.make_reaching(config)
    tau = jnp.asarray([-0.3, 0.45])
    dmp = make_dmp(DMPConfig(n_dof=7, n_kernels=3, n_steps=n_steps, duration=n_steps * 0.01,
                             learn_goal=True))
    home = jnp.asarray(reaching.HOME, jnp.float32)
    cpu_threads = os.cpu_count()
    search = es_search(task.num_params)
    pop = search.pop_size
    reward_fn = jax.jit(lambda th: task.rollout_reward(th, tau)[0])
    q_des_fn = jax.jit(jax.vmap(lambda th: dmp.rollout(th, home, home).pos))

    import mujoco
    from mujoco import rollout as mj_rollout

    mj_model = reaching.load_model()
    mj_data = mujoco.MjData(mj_model)
    mj_data.qpos[:] = reaching.HOME
    mujoco.mj_forward(mj_model, mj_data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(mj_model, spec))
    mujoco.mj_getState(mj_model, mj_data, state0, spec)
    datas = {1: [mujoco.MjData(mj_model)],
             cpu_threads: [mujoco.MjData(mj_model) for _ in range(cpu_threads)]}

    def generation_fn(n_learners):
        """One CMA-ES generation for n_learners searches (ask, DMP, MJX, tell, bookkeeping)."""
        objective = regularized_objective(task, tau, task.theta_home, 1e-3)

        def one(key):
            carry = search.init(key, task.theta_home, SearchParams(0.1), (-1.0, -1.0))
            return search.generation(carry, objective, SearchParams(0.1), task.reward_threshold)

        keys = jax.random.split(jax.random.key(1), n_learners)
        f = jax.jit(jax.vmap(one))
        return lambda: f(keys).best_reward

    def mjx_steps_fn(thetas, disable=0):
        """Only the T MJX steps of a batch (controls precomputed), optionally with
        ``mjtDisableBit`` flags set: (B, T, 7) controls -> final qpos."""
        from mujoco import mjx

        model = reaching.load_model()
        model.opt.disableflags |= disable
        mx = mjx.put_model(model, impl="jax")
        d0 = mjx.forward(mx, mjx.make_data(mx, impl="jax").replace(qpos=home))

        def one(q_des):
            return jax.lax.scan(lambda d, q: (mjx.step(mx, d.replace(ctrl=q)), None),
                                d0, q_des)[0].qpos

        f = jax.jit(jax.vmap(one))
        q = q_des_fn(thetas)
        return lambda: f(q)

    profile_s = {}

    def profile(b):
        """Seconds per call at batch b for the parts of a jaxps rollout."""
        thetas = 0.1 * jax.random.normal(jax.random.key(b), (b, task.num_params))
        flags = mujoco.mjtDisableBit
        parts = {
            "DMP integration": lambda: q_des_fn(thetas),
            "MJX steps": mjx_steps_fn(thetas),
            "MJX steps, contacts off": mjx_steps_fn(thetas, flags.mjDSBL_CONTACT),
            "MJX steps, constraints off": mjx_steps_fn(thetas, flags.mjDSBL_CONSTRAINT),
            "whole rollout (DMP + MJX + reward)": lambda: reward_fn(thetas),
        }
        profile_s[b] = {name: timed(fn, args.repeats)[1] for name, fn in parts.items()}

    rps, sps, compile_s = {}, {}, {}
    impls = ["jaxps", "mujoco.rollout (1 thread)", f"mujoco.rollout ({cpu_threads} threads)",
             "jaxps CMA-ES generation"]
    all_threads = f"mujoco.rollout ({cpu_threads} threads)"
    for impl in impls:
        rps[impl], sps[impl], compile_s[impl] = {}, {}, {}

    def write(done):
        """Write what is measured so far (a run cut short still leaves its numbers)."""
        for impl in impls:
            sps[impl] = {b: v * n_steps for b, v in rps[impl].items()}
        largest = max(done)
        payload = {
            **_common.provenance(args),
            "n_steps": n_steps,
            "pop_size": pop,
            "cpu_threads": cpu_threads,
            "batches": done,
            "rollouts_per_s": rps,
            "steps_per_s": sps,
            "compile_s": compile_s,
            "ratio_jaxps_over_mujoco_rollout_all_threads":
                rps["jaxps"][largest] / rps[all_threads][largest],
            "generation_overhead": {b: 1 - rps["jaxps CMA-ES generation"][b] / rps["jaxps"][b]
                                    for b in done},
            "profile_s": profile_s,
        }
        return _common.write_json(args.out, payload), payload

    done = []
    for b in batches:
        thetas = 0.1 * jax.random.normal(jax.random.key(b), (b, task.num_params))
        first, t = timed(lambda th=thetas: reward_fn(th), args.repeats)
        rps["jaxps"][b], compile_s["jaxps"][b] = b / t, first
        controls = np.asarray(q_des_fn(thetas), np.float64)
        for n_thr in (1, cpu_threads):
            impl = f"mujoco.rollout ({n_thr} thread{'s' if n_thr > 1 else ''})"
            if n_thr == 1 and b > 4096:
                continue  # minutes on one thread; the trend is clear by then

            def mj(controls=controls, n_thr=n_thr):
                return mj_rollout.rollout(mj_model, datas[n_thr], state0, controls,
                                          nstep=n_steps)

            first, t = timed(mj, args.repeats)
            rps[impl][b], compile_s[impl][b] = b / t, first
        n_learners = max(1, b // pop)
        first, t = timed(generation_fn(n_learners), args.repeats)
        rps["jaxps CMA-ES generation"][b] = n_learners * pop / t
        compile_s["jaxps CMA-ES generation"][b] = first
        done.append(b)
        out, payload = write(done)
        print(f"  batch {b}: done", flush=True)
    if args.profile:
        profile(max(batches))
        out, payload = write(done)
        print(_common.table([[k, v] for k, v in profile_s[max(batches)].items()],
                            [f"part of a rollout, batch {max(batches)}", "s per call"]))
    overhead = payload["generation_overhead"]
    ratio = payload["ratio_jaxps_over_mujoco_rollout_all_threads"]
    largest = max(batches)
    rows = [[b, *[rps[i].get(b, float("nan")) for i in impls], overhead[b]] for b in batches]
    print(_common.table(rows, ["batch", *[f"{i} [rollouts/s]" for i in impls],
                               "learner overhead"]))
    print(f"jaxps / {all_threads} at batch {largest}: {ratio:.2f}x "
          f"(T = {n_steps} steps); wrote {out}")


if __name__ == "__main__":
    main()
