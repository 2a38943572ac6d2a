"""Humanoid upper-body reaching through a grid (the thesis's Fig. 3.2), in MJX or MuJoCo's C engine.

Model: ``assets/upper_body_grid.xml``: a fixed torso with waist yaw/pitch, a rigid head
and left arm, and a 5-DOF right arm (shoulder pitch/roll/yaw, elbow, wrist): 7 actuated
DOF with joint limits and position servos (kp 120/120/80/80/40/40/10). In front of the
robot, in the plane x = 0.40 m, a grid of 3 vertical and 3 horizontal bars (the thesis's Fig.
3.2) leaves 2 × 2 openings 0.22 m wide and 0.22 m tall. Only the right forearm and hand
collide, and only with the bars: 12 candidate geom pairs (18 contact slots). Gravity is
off (a gravity-compensated robot). The hand starts in front of the grid's middle
crossing, so every target needs a diagonal motion through one of the openings.

Task τ = (y, z) of a target in the plane x = 0.45 m, 5 cm behind the grid, inside one
of the four openings at random (``margin`` from its bars, default 4 cm, in y and in z).

Policy: a joint-space DMP (``jaxps.dmp``, linear canonical system) with K kernels per DOF
and learned goal offsets: goal = home + offsets, θ = (7K weights, 7 offsets). The DMP
trajectory is tracked by the position servos for T steps of 10 ms, on either backend of
``jaxps.tasks.mujoco_sim`` (``backend="mjx"``: MJX's JAX backend, one vmapped call, for
GPUs; ``"c"``: MuJoCo's C engine, one ``mujoco.rollout`` call for all rollouts of a
batch, for CPUs; ``"auto"``: C on a CPU, MJX on an accelerator). The trace and the reward
use the pose after each step.

Reward (the learner adds −α‖θ − θ_PS‖):

    R = −d² − 0.1 · (fraction of steps in contact) − 10 · (max penetration depth [m])
        − 1e-9 · mean_t ‖q̈_des(t)‖²

with d the final hand–target distance. Success: d ≤ 3 cm and no contact at any step;
r_th = −(0.03)², so that reaching r_th implies no contact and d < 3 cm. A simulation that
blows up (non-finite state) gets reward −inf.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.dmp import DMPConfig, make_dmp
from jaxps.tasks import mujoco_sim
from jaxps.tasks.base import Task, finite_or_worst, make_task

ASSET = "upper_body_grid.xml"
HOME = (0.0, 0.0, -0.37, -0.08, 0.03, -2.25, 0.0)  # hand at about (0.25, -0.2, 0.45) m
TARGET_X = 0.45
OPENING_CENTERS_Y = (-0.325, -0.075)
OPENING_CENTERS_Z = (0.325, 0.575)
OPENING_HALF = 0.11  # half-width and half-height of an opening (0.25 m pitch, 0.03 m bars)
CONTACT_FRACTION_WEIGHT = 0.1
PENETRATION_WEIGHT = 10.0
EFFORT_WEIGHT = 1e-9


class ReachingConfig(NamedTuple):
    """Static settings of the reaching task."""

    n_kernels: int = 3
    n_steps: int = 60  # 10 ms each
    tolerance: float = 0.03
    margin: float = 0.04  # targets keep this far from the vertical bars' inner edges
    sigma0: float = 0.1
    backend: str = "auto"  # "mjx" (JAX, for GPUs), "c" (MuJoCo's C engine), "auto"
    threads: int = 0  # C backend: rollout threads (0: all cores); results do not depend on it


class Simulation(NamedTuple):
    """One rollout's trace (for plots and tests)."""

    hand: jax.Array  # (T, 3) hand position
    penetration: jax.Array  # (T,) deepest penetration over contacts (0: no contact)
    qpos: jax.Array  # (T, 7)
    q_des: jax.Array  # (T, 7) DMP trajectory given to the servos


BACKENDS = ("auto", "mjx", "c")


def resolve_backend(backend: str) -> str:
    """"auto" → "mjx" where JAX runs on an accelerator, "c" (MuJoCo's C engine) on a CPU."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "c" if jax.default_backend() == "cpu" else "mjx"
    return backend


def model_path() -> str:
    return str(resources.files("jaxps.assets").joinpath(ASSET))


def load_model():
    """The MuJoCo model (``mujoco.MjModel``)."""
    import mujoco

    return mujoco.MjModel.from_xml_path(model_path())


def grid_bars(mj_model) -> np.ndarray:
    """(n_bars, 2, 3) min/max corners of the grid's boxes, for drawing."""
    import mujoco

    bars = []
    for g in range(mj_model.ngeom):
        name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("bar_"):
            data = mujoco.MjData(mj_model)
            mujoco.mj_kinematics(mj_model, data)
            c, h = data.geom_xpos[g], mj_model.geom_size[g]
            bars.append([c - h, c + h])
    return np.asarray(bars)


def sample_targets(key, n: int, margin: float) -> jax.Array:
    """n targets (y, z): one of the 2 × 2 openings at random, uniform ``margin`` inside it."""
    k_open, k_yz = jax.random.split(key)
    half = OPENING_HALF - margin
    centers = jnp.asarray([(y, z) for z in OPENING_CENTERS_Z for y in OPENING_CENTERS_Y])
    which = jax.random.randint(k_open, (n,), 0, centers.shape[0])
    return centers[which] + jax.random.uniform(k_yz, (n, 2), minval=-half, maxval=half)


def policy_dmp(config: ReachingConfig, mj_model=None):
    """The policy's joint-space DMP: 7 DOF, ``config.n_kernels`` kernels per DOF, linear
    canonical system, learned goal offsets, ``config.n_steps`` steps of the model's
    timestep (10 ms). θ (7K + 7,) rolls out from home to home + offsets.

    Args:
        config: the task's ReachingConfig.
        mj_model: the loaded model (default: ``load_model()``), for its timestep.

    Returns:
        A ``jaxps.dmp.DMP``.
    """
    mj_model = load_model() if mj_model is None else mj_model
    return make_dmp(DMPConfig(n_dof=7, n_kernels=config.n_kernels, n_steps=config.n_steps,
                              duration=config.n_steps * float(mj_model.opt.timestep),
                              canonical="linear", learn_goal=True))


def make_reaching(config: ReachingConfig | None = None, **kwargs) -> Task:
    """Build the reaching task (backend "auto": MuJoCo's C engine on a CPU, MJX on a GPU).

    Args:
        config: a ReachingConfig, or its fields as keyword arguments.

    Returns:
        Task with ``rollout_reward(thetas (N, 7K + 7), tau (2,))``,
        ``simulate(theta (F,)) -> Simulation`` (hand path, penetration, joint angles) and
        ``outcome(theta (F,)) -> (2,)``, the hand's final (y, z) (hindsight labels).
    """
    if config is None:
        config = ReachingConfig(**kwargs)
    elif kwargs:
        raise TypeError("give a ReachingConfig or keyword arguments, not both")
    if config not in _CACHE:  # one Task per config: its functions are jit cache keys
        _CACHE[config] = _build(config)
    return _CACHE[config]


_CACHE: dict = {}


def _check(config: ReachingConfig) -> float:
    """The config's values, validated; returns the target margin."""
    validation.positive_int("n_kernels", config.n_kernels)
    validation.positive_int("n_steps", config.n_steps)
    validation.positive_float("tolerance", config.tolerance)
    validation.positive_float("sigma0", config.sigma0)
    margin = validation.positive_float("margin", config.margin, allow_zero=True)
    if margin >= OPENING_HALF:
        raise ValueError(f"margin must be < {OPENING_HALF} m, got {margin}")
    if CONTACT_FRACTION_WEIGHT / config.n_steps <= config.tolerance**2:
        raise ValueError(f"tolerance {config.tolerance} m with n_steps {config.n_steps}: one "
                         "step in contact must cost more than r_th = -tolerance² allows "
                         f"(need 0.1 / n_steps > tolerance², i.e. tolerance < "
                         f"{(CONTACT_FRACTION_WEIGHT / config.n_steps) ** 0.5:.3f} m)")
    return margin


def _tracker(config: ReachingConfig, mj_model, home):
    """q_des (T, 7) -> (hand, penetration, qpos) on the config's backend."""
    if resolve_backend(config.backend) == "mjx":
        import mujoco

        hand = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "hand")
        return mujoco_sim.mjx_tracker(mj_model, home, hand)
    xml = Path(model_path()).read_text()
    return mujoco_sim.c_tracker(xml, HOME, "hand", validation.positive_int(
        "threads", config.threads, minimum=0))


def _score(config: ReachingConfig, simulate, traj, tau):
    """(reward, hand distance, success) of one tracked DMP trajectory for target τ (2,)."""
    sim = simulate(traj)
    effort = jnp.mean(jnp.sum(traj.acc**2, axis=-1))
    target = jnp.concatenate([jnp.asarray([TARGET_X], tau.dtype), tau])
    dist = jnp.linalg.norm(sim.hand[-1] - target)
    in_contact = sim.penetration > 0
    reward = (-(dist**2) - CONTACT_FRACTION_WEIGHT * jnp.mean(in_contact)
              - PENETRATION_WEIGHT * jnp.max(sim.penetration) - EFFORT_WEIGHT * effort)
    finite = (jnp.all(jnp.isfinite(sim.qpos)) & jnp.all(jnp.isfinite(sim.hand))
              & jnp.all(jnp.isfinite(traj.pos)))
    reward = jnp.where(finite, reward, -jnp.inf)
    dist = jnp.where(finite & jnp.isfinite(dist), dist, jnp.inf)
    success = finite & (dist <= config.tolerance) & ~jnp.any(in_contact)
    return finite_or_worst(reward), dist, success


def _build(config: ReachingConfig) -> Task:
    margin = _check(config)
    mj_model = load_model()
    home = jnp.asarray(HOME, jnp.float32)
    dmp = policy_dmp(config, mj_model)
    tracker = _tracker(config, mj_model, home)

    def track(traj) -> Simulation:
        """Servo-track a DMP trajectory (T, 7) from the home state; poses after each step."""
        hand, pen, qpos = tracker(traj.pos)
        return Simulation(hand, pen, qpos, traj.pos)

    def simulate(theta) -> Simulation:
        return track(dmp.rollout(theta, home, home))

    def reward(theta, tau):
        r, dist, success = _score(config, track, dmp.rollout(theta, home, home), tau)
        return r, (dist, success)

    half = OPENING_HALF - margin
    low = (min(OPENING_CENTERS_Y) - half, min(OPENING_CENTERS_Z) - half)
    high = (max(OPENING_CENTERS_Y) + half, max(OPENING_CENTERS_Z) + half)
    return make_task("reaching", low, high, np.zeros(dmp.num_params),  # goal = home
                     -(config.tolerance**2), config.sigma0, reward=reward,
                     sample_train=lambda key, n: sample_targets(key, n, margin),
                     simulate=simulate, config=config._asdict(),
                     # the target θ reaches best: the hand's final (y, z)
                     outcome=lambda theta: simulate(theta).hand[-1, 1:],
                     # the goal offsets come after the 7K weights
                     subspace=range(dmp.num_params - dmp.config.n_dof, dmp.num_params),
                     # MJX's step compiles for minutes on a GPU: once per chunk
                     one_call_site=resolve_backend(config.backend) == "mjx")


def joint_names(mj_model=None) -> list[str]:
    """Names of the 7 actuated joints, in the order of qpos and of the DMP's DOF."""
    import mujoco

    mj_model = load_model() if mj_model is None else mj_model
    return [mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(mj_model.njnt)]


def _add_path(scene, path) -> None:
    """Grey spheres along a hand path (T, 3), about 40 of them, into a renderer's scene."""
    import mujoco

    for p in np.asarray(path)[:: max(1, len(path) // 40)]:
        if scene.ngeom >= scene.maxgeom:
            break
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                            np.array([0.008, 0, 0]), p, np.eye(3).ravel(),
                            np.array([0.1, 0.1, 0.1, 1.0], np.float32))
        scene.ngeom += 1


def render_frames(qpos, target, path=None, width=640, height=480, distance=1.6):
    """Offscreen renders of the robot at each pose of ``qpos`` (N, 7), with the target
    (3,) and, if given, the hand path (T, 3); one renderer for all N frames, the camera
    ``distance`` metres from the point it looks at (front right, through the grid).

    Returns:
        (N, height, width, 3) uint8 images, or None with a printed reason when no OpenGL
        backend is available (set MUJOCO_GL=egl or osmesa where one is).
    """
    try:
        import mujoco

        mj_model = load_model()
        data = mujoco.MjData(mj_model)
        mj_model.site_pos[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "target")] = (
            np.asarray(target))
        frames = []
        with mujoco.Renderer(mj_model, height, width) as renderer:
            cam = mujoco.MjvCamera()
            cam.lookat[:] = (0.3, -0.15, 0.45)  # from the front right, through the grid
            cam.distance, cam.azimuth, cam.elevation = distance, 125.0, -20.0
            for q in np.asarray(qpos):
                data.qpos[:] = q
                mujoco.mj_forward(mj_model, data)
                renderer.update_scene(data, cam)
                if path is not None:
                    _add_path(renderer.scene, path)
                frames.append(renderer.render())
        return np.stack(frames)
    except Exception as err:  # no GL context on this machine
        print(f"render skipped: no OpenGL backend ({type(err).__name__}: {err})")
        return None


def render_frame(qpos, target, path=None, width=640, height=480):
    """Offscreen render of the robot at ``qpos`` (7,) with the target (and hand path).

    Returns:
        (height, width, 3) uint8 image, or None with a printed reason when no OpenGL
        backend is available (set MUJOCO_GL=egl or osmesa where one is).
    """
    frames = render_frames(np.asarray(qpos)[None], target, path, width, height)
    return None if frames is None else frames[0]
