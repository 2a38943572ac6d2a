"""``jaxps show OUT``: what a learned skill does, as an animation and a still figure.

Reads ``OUT/skill.npz``, takes a few targets τ (given, or spread over the task's held-out
targets), computes θ = PS(τ) (PS alone, no search) and writes into OUT:

* ``motion.gif`` (``motion.mp4`` with ``fmt="mp4"``, where ffmpeg exists), one target
  after the other. Reaching: MuJoCo's offscreen renders (``mujoco.Renderer``) of the
  rollout of θ, 320 × 240 pixels, with the target (red) and the hand path (grey dots).
  Planar arm (a static posture per target): the arm moving from home to PS(τ), its joint
  angles interpolated linearly, with the target and the hand's trail.
* ``paths.png`` (reaching: the hand paths, front and side, with the grid) or
  ``postures.png`` (planar arm: the postures PS(τ) and their targets), with legends.

Any other task (one's own, registered with ``jaxps.tasks.register`` or passed as
``task``) gets ``ps_alone.png`` alone: the task error of PS(τ) over ``FIELD_TARGETS``
held-out targets, over τ's first two coordinates (τ and the error for E = 1), with the
targets shown marked. From Python: ``jaxps.app.show.show(OUT, task=my_task)``.

An animation holds ``FRAMES_PER_TARGET`` frames per target (the last ``HOLD`` of them the
end pose) at ``FPS`` frames per second: a few hundred kB for four targets.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

FRAMES_PER_TARGET = 12
HOLD = 3  # of them, the end pose
FPS = 6
ARM_FIGSIZE = (3.6, 3.6)  # inches at DPI: 288 x 288 pixels
DPI = 80
RENDER_SIZE = (320, 240)  # reaching frames, pixels (width, height)
TITLE_PX = 24  # a line of text above each reaching frame
CAMERA_DISTANCE = 1.15  # metres: the robot and the grid fill a reaching frame
CANDIDATES = 64  # held-out targets drawn per target shown, to spread them
FIELD_TARGETS = 256  # held-out targets of ``ps_alone.png``


def spread_targets(task, n: int, seed: int = 0, iterations: int = 10) -> np.ndarray:
    """n held-out targets that represent the task's held-out distribution: ``CANDIDATES *
    n`` draws of ``task.sample_eval`` in n clusters (k-means in box-normalised
    coordinates, started from draws spread farthest apart), and of each cluster the draw
    nearest its centre (reaching, n = 4: one target in the middle part of each opening).

    Returns:
        (n, E) targets, each one of the draws.
    """
    import jax

    low, high = np.asarray(task.task_low), np.asarray(task.task_high)
    pool = np.asarray(task.sample_eval(jax.random.key(seed), CANDIDATES * n), np.float64)
    unit = (pool - low) / (high - low)
    taken = [int(np.argmin(np.linalg.norm(unit - 0.5, axis=1)))]
    dist = np.linalg.norm(unit - unit[taken[0]], axis=1)
    while len(taken) < n:
        taken.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(unit - unit[taken[-1]], axis=1))
    centers = unit[taken]
    for _ in range(iterations):
        nearest = np.argmin(np.linalg.norm(unit[:, None] - centers[None], axis=2), axis=1)
        centers = np.stack([unit[nearest == c].mean(0) if np.any(nearest == c) else centers[c]
                            for c in range(n)])
    picked = [int(np.argmin(np.linalg.norm(unit - c, axis=1))) for c in centers]
    return pool[picked]


def targets_from_flags(task, values, n: int) -> np.ndarray:
    """``--tau`` values (a flat list, E numbers per target) as (P, E), or ``spread_targets``
    without them; a warning on stderr for a target outside the task box.

    Raises:
        ValueError: a count that is not a multiple of E, or a non-finite value.
    """
    from jaxps.app.export import check_tau

    if not values:
        return spread_targets(task, n)
    values = np.asarray(values, np.float64)
    if values.size % task.task_dim:
        raise ValueError(f"--tau needs {task.task_dim} numbers per target for task "
                         f"{task.name}, got {values.tolist()}")
    return np.stack([check_tau(task, tau) for tau in values.reshape(-1, task.task_dim)])


def frame_steps(n_steps: int, n_frames: int = FRAMES_PER_TARGET, hold: int = HOLD
                ) -> np.ndarray:
    """Indices into the poses 0..n_steps (0: home) of one rollout: ``n_frames - hold``
    evenly spaced from home to the end, then the end ``hold`` times, (n_frames,)."""
    moving = np.round(np.linspace(0, n_steps, n_frames - hold)).astype(int)
    return np.concatenate([moving, np.full(hold, n_steps)])


def posture_frames(home, thetas, n_frames: int = FRAMES_PER_TARGET, hold: int = HOLD
                   ) -> np.ndarray:
    """Joint angles moving linearly from ``home`` (F,) to each posture of ``thetas`` (P, F),
    then holding it: (P, n_frames, F)."""
    weight = frame_steps(n_frames - hold - 1, n_frames, hold) / (n_frames - hold - 1)
    home, thetas = np.asarray(home, np.float64), np.asarray(thetas, np.float64)
    return home + weight[None, :, None] * (thetas - home)[:, None, :]


def animation_writer(fmt: str):
    """matplotlib's PillowWriter for "gif", its FFMpegWriter for "mp4", at ``FPS``.

    Raises:
        ValueError: mp4 without ffmpeg on the PATH, or another format.
    """
    from matplotlib import animation

    if fmt not in ("gif", "mp4"):
        raise ValueError(f"format must be gif or mp4, got {fmt!r}")
    if fmt == "mp4" and not animation.writers.is_available("ffmpeg"):
        raise ValueError("--format mp4 needs ffmpeg on the PATH; use --format gif")
    return animation.PillowWriter(fps=FPS) if fmt == "gif" else animation.FFMpegWriter(fps=FPS)


def save_animation(path, fig, draw, n_frames: int, fmt: str = "gif") -> Path:
    """Write the frames ``draw(i)`` of ``fig``, i = 0..n_frames - 1, as a GIF (matplotlib's
    PillowWriter) or an MP4 (ffmpeg), atomically; the figure is laid out once and closed.

    Raises:
        ValueError: ``fmt`` is mp4 and ffmpeg is not installed, or an unknown ``fmt``.
    """
    import matplotlib.pyplot as plt

    from jaxps import io

    try:
        writer = animation_writer(fmt)
    except ValueError:
        plt.close(fig)
        raise
    draw(0)
    fig.canvas.draw()  # lay the figure out once, for all frames
    fig.set_layout_engine("none")
    path = Path(path)
    with tempfile.TemporaryDirectory() as tmp:
        with writer.saving(fig, Path(tmp) / path.name, DPI):
            for i in range(n_frames):
                draw(i)
                writer.grab_frame()
        data = (Path(tmp) / path.name).read_bytes()
    plt.close(fig)
    io.write_atomically(path, lambda f: f.write(data))
    return path


def _label(tau, error, success) -> str:
    coords = ", ".join(f"{x:.2f}" for x in tau)
    return f"τ = ({coords}): {'solved' if success else 'failed'}, hand {100 * error:.1f} cm off"


def _scores(learner, state, taus):
    """θ = PS(τ) (P, F) and each rollout's (error (P,), success (P,))."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def scores(state, taus):
        thetas = jax.vmap(lambda t: learner.predict(state, t))(taus)
        _, info = jax.vmap(lambda th, t: learner.task.rollout_reward(th[None], t))(thetas, taus)
        return thetas, info.error[:, 0], info.success[:, 0]

    return tuple(np.asarray(x) for x in scores(state, jnp.asarray(taus, jnp.float32)))


def _arm_chains(task, angles) -> np.ndarray:
    """Joint positions (..., n + 1, 2) of joint angles (..., n) of a planar-arm task."""
    import jax
    import jax.numpy as jnp

    from jaxps.tasks.planar_arm import joint_positions

    lengths = jnp.asarray(task.config["link_lengths"], jnp.float32)
    flat = jnp.asarray(angles, jnp.float32).reshape(-1, task.num_params)
    chains = jax.jit(jax.vmap(lambda th: joint_positions(th, lengths)))(flat)
    return np.asarray(chains).reshape(*np.shape(angles)[:-1], task.num_params + 1, 2)


def _arm_postures_figure(path, task, taus, chains, home, labels) -> Path:
    """``postures.png``: home (grey) and each posture PS(τ) with its target, one colour
    per target, labelled by its error."""
    import matplotlib.pyplot as plt

    from jaxps import io, plot

    fig, ax = plt.subplots(figsize=(4.6, 4.6))
    plot.plot_arm_postures(ax, home, color="0.6", alpha=0.8, label="home", legend=False)
    for i, (tau, chain, label) in enumerate(zip(taus, chains, labels, strict=True)):
        plot.plot_arm_postures(ax, chain, color=f"C{i}", alpha=0.9, label=f"PS, {label}",
                               legend=False)
        ax.plot(*tau, "x", color=f"C{i}", ms=9, mew=2)
    ax.plot([], [], "kx", ms=9, mew=2, label="target (its posture's colour)")
    ax.set_title(f"{task.name}: PS alone, no search")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.03, 1.0), borderaxespad=0.0)
    io.write_atomically(path, lambda f: fig.savefig(f, dpi=110, format="png",
                                                    bbox_inches="tight"))
    plt.close(fig)
    return Path(path)


def show_planar_arm(out, learner, state, taus, fmt: str = "gif") -> list[Path]:
    """``motion.<fmt>`` (home to PS(τ), target after target) and ``postures.png``."""
    import matplotlib.pyplot as plt

    task = learner.task
    thetas, errors, success = _scores(learner, state, taus)
    labels = [_label(*z) for z in zip(taus, errors, success, strict=True)]
    chains = _arm_chains(task, posture_frames(task.theta_home, thetas))  # (P, N, n + 1, 2)
    flat = np.concatenate([chains.reshape(-1, 2), taus])
    low, high = flat.min(0) - 0.05, flat.max(0) + 0.05
    fig, ax = plt.subplots(figsize=ARM_FIGSIZE, layout="constrained")
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), aspect="equal",
           xlabel="x [m]", ylabel="y [m]")
    (arm,) = ax.plot([], [], "-o", ms=3, lw=2, color="C0", label="arm")
    (trail,) = ax.plot([], [], ":", lw=1, color="C2", label="hand")
    (target,) = ax.plot([], [], "rx", ms=9, mew=2, label="target")
    ax.legend(fontsize=7, loc="lower left")
    title = ax.set_title("", fontsize=7)
    n = chains.shape[1]

    def draw(i):
        p, f = divmod(i, n)
        arm.set_data(chains[p, f, :, 0], chains[p, f, :, 1])
        trail.set_data(chains[p, : f + 1, -1, 0], chains[p, : f + 1, -1, 1])
        target.set_data([taus[p][0]], [taus[p][1]])
        title.set_text(f"target {p + 1}/{len(taus)}: "
                       + (labels[p] if f >= n - HOLD else "moving from home"))
        return arm, trail, target, title

    motion = save_animation(Path(out) / f"motion.{fmt}", fig, draw, len(taus) * n, fmt)
    still = _arm_postures_figure(Path(out) / "postures.png", task, taus, chains[:, -1],
                                 chains[0, 0], labels)
    return [motion, still]


def show_reaching(out, learner, state, taus, fmt: str = "gif") -> list[Path]:
    """``motion.<fmt>`` (MuJoCo renders of each rollout; skipped with a message where no
    OpenGL backend exists) and ``paths.png``."""
    import matplotlib.pyplot as plt

    from jaxps import io, plot
    from jaxps.app.reaching_figures import ps_rollouts
    from jaxps.tasks import reaching

    _, sims, info, targets = ps_rollouts(learner, state, taus)
    errors, success = np.asarray(info.error[:, 0]), np.asarray(info.success[:, 0])
    labels = [_label(*z) for z in zip(taus, errors, success, strict=True)]
    model, still = reaching.load_model(), Path(out) / "paths.png"
    io.write_atomically(still, lambda f: plot.save_reaching_paths(
        f, sims.hand, targets, reaching.grid_bars(model), success, title="PS alone (front)"))
    step_ms = 1000.0 * float(model.opt.timestep)
    home = np.asarray(reaching.HOME)[None]
    steps = frame_steps(sims.qpos.shape[1])
    frames = []
    for qpos, target, hand in zip(np.asarray(sims.qpos), targets, np.asarray(sims.hand),
                                  strict=True):
        images = reaching.render_frames(np.concatenate([home, qpos])[steps], target, hand,
                                        *RENDER_SIZE, distance=CAMERA_DISTANCE)
        if images is None:
            return [still]
        frames.append(images)
    width, height = RENDER_SIZE
    fig = plt.figure(figsize=(width / DPI, (height + TITLE_PX) / DPI))
    ax = fig.add_axes((0.0, 0.0, 1.0, height / (height + TITLE_PX)))
    ax.set_axis_off()
    image = ax.imshow(frames[0][0])
    title = fig.suptitle("", fontsize=7, y=0.99)
    n = len(steps)

    def draw(i):
        p, f = divmod(i, n)
        image.set_data(frames[p][f])
        title.set_text(f"target {p + 1}/{len(taus)} (red): "
                       + (labels[p] if f >= n - HOLD else f"t = {steps[f] * step_ms:.0f} ms"))
        return image, title

    return [save_animation(Path(out) / f"motion.{fmt}", fig, draw, len(taus) * n, fmt),
            still]


def show_task(out, learner, state, taus, fmt: str = "gif") -> list[Path]:
    """``ps_alone.png`` for any task: PS alone's task error at ``FIELD_TARGETS`` held-out
    targets (colour; a ring: solved), over τ's first two coordinates (E = 1: τ and the
    error), and ``taus`` marked and labelled. No animation (``fmt`` is not used)."""
    import jax
    import matplotlib.pyplot as plt

    from jaxps import io

    task = learner.task
    field = np.asarray(task.sample_eval(jax.random.key(0), FIELD_TARGETS), np.float64)
    _, errors, success = _scores(learner, state, field)
    _, shown_errors, shown_success = _scores(learner, state, taus)
    fig, ax = plt.subplots(figsize=(5.2, 4.2), layout="constrained")
    x, y = (field[:, 0], errors) if task.task_dim == 1 else (field[:, 0], field[:, 1])
    dots = ax.scatter(x, y, c=errors, s=14, cmap="viridis", label="held-out target")
    ax.scatter(x[success], y[success], s=40, facecolors="none", edgecolors="k", lw=0.6,
               label="solved by PS alone")
    sx, sy = (taus[:, 0], shown_errors) if task.task_dim == 1 else (taus[:, 0], taus[:, 1])
    for i, (tx, ty) in enumerate(zip(sx, sy, strict=True)):
        ax.plot(tx, ty, "x", color=f"C{i + 1}", ms=9, mew=2, label=(
            f"τ = ({', '.join(f'{v:.2f}' for v in taus[i])}): error {shown_errors[i]:.3g}, "
            f"{'solved' if shown_success[i] else 'failed'}"))
    fig.colorbar(dots, ax=ax, label="task error of PS(τ)")
    ax.set(xlabel="τ₁", ylabel="task error" if task.task_dim == 1 else "τ₂",
           title=f"{task.name}: PS alone, no search ({100 * np.mean(success):.0f} % solved)")
    ax.legend(fontsize=6, loc="best")
    path = Path(out) / "ps_alone.png"
    io.write_atomically(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    plt.close(fig)
    return [path]


SHOWS = {"planar-arm": show_planar_arm, "reaching": show_reaching}


def _unregistered_task(path: Path) -> str | None:
    """The name of the skill file's task where no task of that name is registered."""
    from jaxps import io, tasks

    try:
        meta, _ = io.read_archive(path, "meta", "skill file")
        name = meta["task"]["name"]
    except (KeyError, TypeError, ValueError):
        return None  # load_skill names what is wrong with the file
    return name if isinstance(name, str) and name not in tasks.names() else None


def show(out, taus=None, n: int = 4, fmt: str = "gif", task=None) -> list[Path]:
    """Animate and plot what the skill in ``OUT/skill.npz`` does; files into ``out``.

    Args:
        out: folder of a run (holds ``skill.npz``).
        taus: optional flat list of targets (E numbers each); default ``n`` targets from
            ``spread_targets``.
        n: number of targets without ``taus``.
        fmt: "gif" or "mp4".
        task: the Task to load the skill with (``jaxps.load_skill``); default the
            registered task named in the file. A planar arm and reaching are animated,
            any other task gets ``show_task``'s figure.

    Returns:
        The files written.

    Raises:
        ValueError: no or a damaged skill file, bad targets, a task neither registered
            nor given.
    """
    from jaxps import load_skill

    out = Path(out)
    path = out / "skill.npz"
    if not path.is_file():
        raise ValueError(f"no skill file at {path} (jaxps run NAME --out {out} writes one)")
    animation_writer(fmt)  # refuse a format before any work
    name = None if task is not None else _unregistered_task(path)
    if name is not None:
        raise ValueError(
            f"{path} is a skill of the task {name!r}, which is not registered here; a task of "
            f"your own is shown from Python: jaxps.tasks.register({name!r}, make_your_task) "
            f"then jaxps.app.show.show({str(out)!r}), or "
            f"jaxps.app.show.show({str(out)!r}, task=your_task)")
    learner, state, _ = load_skill(path, task=task)
    targets = targets_from_flags(learner.task, taus, n)
    return SHOWS.get(learner.task.name, show_task)(out, learner, state, targets, fmt)


def main(args) -> int:
    """``jaxps show OUT [--tau X Y ...] [--n N] [--format gif|mp4]`` (CLI args)."""
    for path in show(args.out, args.tau, args.n, args.format):
        print(f"wrote {path} ({path.stat().st_size / 1024:,.0f} kB)")
    return 0
