"""``jaxps export``: the joint trajectory of PS(τ) for a robot controller, as CSV or JSON.

For a DMP task (reaching) the trajectory is the DMP rollout of θ = PS(τ), the desired
joint positions that the task's servos track, sampled at a fixed rate from t = 0 (home, at
rest) to the DMP's duration: the exact solution of the system ``jaxps.dmp`` integrates,
so that at the DMP's own step times it is the rollout; it needs a rate. For the planar
arm the policy is a static posture (no DMP): the export is that one posture at t = 0 with
zero velocities, and no rate.

Units: seconds, radians, radians per second. CSV columns: ``time``, ``pos_<joint>`` for
every joint, then ``vel_<joint>``; JSON: an object with ``time`` (S,), ``position`` and
``velocity`` (S, D) and what they belong to (task, τ, rate, joint names).
"""

from __future__ import annotations

import csv
import io as _io
import json
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

FORMAT = "jaxps-trajectory-v1"
SUFFIXES = (".csv", ".json")


class JointTrajectory(NamedTuple):
    """A joint trajectory to hand to a controller.

    Attributes:
        kind: "dmp" (a movement) or "posture" (one static posture).
        task: the task family's name.
        tau: (E,) the task τ.
        rate: samples per second (None for a posture).
        joints: (D,) joint names.
        time: (S,) sample times [s], from 0.
        position: (S, D) joint positions [rad].
        velocity: (S, D) joint velocities [rad/s].
    """

    kind: str
    task: str
    tau: tuple[float, ...]
    rate: float | None
    joints: tuple[str, ...]
    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def sample_times(duration: float, rate: float) -> np.ndarray:
    """Times k / rate for k = 0, 1, ... up to ``duration`` (included when on the grid), (S,)."""
    count = int(np.floor(duration * rate * (1 + 1e-12))) + 1
    return np.arange(count) / rate


def sample_rollout(dmp, theta, y0, goal, times) -> tuple[np.ndarray, np.ndarray]:
    """The DMP rollout of θ at any times: its state after the step before each time,
    carried the rest of the way by the exact map of the same system (forcing linear
    between steps, ``jaxps.dmp.step_matrices`` over the fraction of a step).

    Args:
        dmp: a ``jaxps.dmp.DMP``.
        theta: (F,) its parameters; y0, goal: (D,) start and goal.
        times: (S,) sample times [s] in [0, duration].

    Returns:
        positions (S, D) and velocities (S, D); at a step's end time, the rollout's.
    """
    from jaxps import dmp as dmp_lib

    cfg, traj = dmp.config, dmp.rollout(theta, y0, goal)
    n, tau = cfg.n_steps, cfg.duration
    weights, offsets = dmp_lib.split_theta(cfg, np.asarray(theta, np.float64))
    g = np.asarray(goal, np.float64) + (0.0 if offsets is None else offsets)
    u = g + dmp_lib.basis_matrix(cfg, with_start=True) @ weights  # (T + 1, D) at steps 0..T
    y = np.concatenate([np.asarray(y0, np.float64)[None], np.asarray(traj.pos, np.float64)])
    z = np.concatenate([np.zeros((1, cfg.n_dof)), tau * np.asarray(traj.vel, np.float64)])
    steps = np.clip(np.asarray(times, np.float64) * n / tau, 0.0, n)
    pos, vel = [], []
    for t in steps:
        k = min(int(np.floor(t)), n - 1)
        e_ss, e_su, e_sd = dmp_lib.step_matrices(cfg, t - k)
        state = (e_ss @ np.stack([y[k], z[k]]) + np.outer(e_su, u[k])
                 + np.outer(e_sd, u[k + 1] - u[k]))
        pos.append(state[0])
        vel.append(state[1] / tau)
    return np.asarray(pos), np.asarray(vel)


def check_tau(task, tau) -> np.ndarray:
    """τ as (E,) float64; a warning on stderr where it lies outside the task box.

    Raises:
        ValueError: not E finite numbers.
    """
    tau = np.asarray(tau, np.float64)
    if tau.shape != (task.task_dim,) or not np.all(np.isfinite(tau)):
        raise ValueError(f"--tau needs {task.task_dim} finite numbers for task {task.name}, "
                         f"got {tau.tolist()}")
    low, high = np.asarray(task.task_low), np.asarray(task.task_high)  # float32
    if np.any(tau.astype(low.dtype) < low) or np.any(tau.astype(high.dtype) > high):
        box = " × ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(low, high, strict=True))
        print(f"jaxps: warning: τ = {tau.tolist()} lies outside the task box {box}: PS "
              "extrapolates", file=sys.stderr)
    return tau


def joint_trajectory(learner, state, tau, rate: float | None = None) -> JointTrajectory:
    """The trajectory of θ = PS(τ): the DMP rollout at ``rate`` Hz, or the posture.

    Args:
        learner, state: a loaded skill (``jaxps.load_skill``).
        tau: (E,) task.
        rate: samples per second (> 0) of a DMP task's trajectory; a posture takes none
            (a rate given is not used).

    Returns:
        JointTrajectory.

    Raises:
        ValueError: τ of the wrong shape, a DMP task without a rate, or a task without
            joints (e.g. the sine tube).
    """
    import jax.numpy as jnp

    task = learner.task
    tau = check_tau(task, tau)
    theta = learner.predict(state, jnp.asarray(tau, jnp.float32))
    if task.name == "planar-arm":
        n = task.num_params
        return JointTrajectory("posture", task.name, tuple(tau.tolist()), None,
                               tuple(f"joint_{i + 1}" for i in range(n)), np.zeros(1),
                               np.asarray(theta, np.float64)[None], np.zeros((1, n)))
    if task.name != "reaching":
        raise ValueError(f"task {task.name} has no joint trajectory to export (planar-arm "
                         "and reaching have)")
    if rate is None:
        raise ValueError(f"task {task.name} moves along a DMP trajectory: give its sample "
                         "rate, --rate HZ")
    from jaxps.tasks import reaching

    model = reaching.load_model()
    dmp = reaching.policy_dmp(reaching.ReachingConfig(**task.config), model)
    home = jnp.asarray(reaching.HOME, jnp.float32)
    times = sample_times(dmp.config.duration, rate)
    pos, vel = sample_rollout(dmp, theta, home, home, times)
    return JointTrajectory("dmp", task.name, tuple(tau.tolist()), float(rate),
                           tuple(reaching.joint_names(model)), times, pos, vel)


def to_csv(traj: JointTrajectory) -> str:
    """CSV text: a header (time, pos_<joint>..., vel_<joint>...) and one row per sample."""
    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["time", *(f"pos_{j}" for j in traj.joints),
                     *(f"vel_{j}" for j in traj.joints)])
    for row in np.concatenate([traj.time[:, None], traj.position, traj.velocity], axis=1):
        writer.writerow([f"{x:.9g}" for x in row])
    return buf.getvalue()


def to_json(traj: JointTrajectory) -> str:
    """JSON text of the trajectory and what it belongs to (format ``FORMAT``)."""
    note = ("static posture: the policy has no DMP, the posture is the whole trajectory"
            if traj.kind == "posture" else "DMP rollout of PS(tau), resampled")
    return json.dumps({
        "format": FORMAT, "kind": traj.kind, "task": traj.task, "tau": list(traj.tau),
        "rate_hz": traj.rate, "note": note, "joints": list(traj.joints),
        "units": {"time": "s", "position": "rad", "velocity": "rad/s"},
        "time": traj.time.tolist(), "position": traj.position.tolist(),
        "velocity": traj.velocity.tolist()}, indent=1) + "\n"


def write_trajectory(traj: JointTrajectory, out=None) -> Path | None:
    """Write CSV or JSON by the suffix of ``out``; CSV on stdout without ``out``.

    Returns:
        The file written, or None for stdout.
    """
    from jaxps import io

    if out is None:
        sys.stdout.write(to_csv(traj))
        return None
    out = Path(out)
    if out.suffix.lower() not in SUFFIXES:
        raise ValueError(f"--out must end in .csv or .json, got {out.name!r}")
    text = to_json(traj) if out.suffix.lower() == ".json" else to_csv(traj)
    out.parent.mkdir(parents=True, exist_ok=True)
    io.write_atomically(out, lambda f: f.write(text.encode()))
    return out


def main(args) -> int:
    """``jaxps export SKILL --tau X Y [--rate HZ] [--out FILE]`` (args from the CLI parser;
    ``--rate`` for a DMP trajectory)."""
    from jaxps import load_skill

    learner, state, _ = load_skill(args.skill)
    traj = joint_trajectory(learner, state, args.tau, args.rate)
    out = write_trajectory(traj, args.out)
    if traj.kind == "posture":
        unused = "" if args.rate is None else "; --rate is not used"
        print(f"jaxps: {traj.task} holds a static posture (no DMP): exported the one posture "
              f"PS(τ) at t = 0{unused}", file=sys.stderr)
    where = "stdout" if out is None else f"{out} ({out.stat().st_size:,} bytes)"
    count = len(traj.time)
    print(f"jaxps: wrote {count} sample{'s' * (count != 1)} of {len(traj.joints)} joints to "
          f"{where}", file=sys.stderr)
    return 0
