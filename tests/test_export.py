"""``jaxps export``: the exported trajectory is the DMP rollout of PS(τ) (against the
rollout at its own step times, the task's servo input, and a solve_ivp integration at
1 kHz); the planar arm exports its one posture."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from _skill_files import write_skill
from _tiny import TASK as ARM
from test_dmp import amplitude_error, held_forcing, ode_dmp

from jaxps.app import cli, export
from jaxps.dmp import DMPConfig, make_dmp
from jaxps.tasks import reaching

REACH = reaching.make_reaching(n_kernels=2, n_steps=20)  # 0.2 s, 10 ms steps
TAU = (-0.3, 0.35)


@pytest.fixture(scope="module")
def reach_skill(tmp_path_factory):
    path = tmp_path_factory.mktemp("reach") / "skill.npz"
    learner, state = write_skill(path, REACH)
    return path, learner, state


def test_samples_between_steps_are_the_exact_solution():
    """Against solve_ivp of the same system (forcing linear between steps), a random
    problem with a fast start (0.2 s, 20 steps): positions and velocities at 1 kHz; the
    sample times run from 0 to the duration."""
    cfg = DMPConfig(n_dof=3, n_kernels=4, n_steps=20, duration=0.2, learn_goal=True)
    dmp = make_dmp(cfg)
    rng = np.random.default_rng(0)
    theta, y0, goal = (rng.normal(0, 0.5, n).astype(np.float32) for n in (15, 3, 3))
    times = export.sample_times(0.2, 1000.0)
    np.testing.assert_allclose(times, np.arange(201) / 1000)
    np.testing.assert_allclose(export.sample_times(0.2, 30), np.arange(7) / 30)
    pos, vel = export.sample_rollout(dmp, jnp.asarray(theta), jnp.asarray(y0),
                                     jnp.asarray(goal), times)
    y, v, _ = ode_dmp(cfg, theta, y0, goal, held_forcing(cfg), t_eval=times)
    assert amplitude_error(pos, y) < 1e-5 and amplitude_error(vel, v) < 1e-5
    traj = dmp.rollout(jnp.asarray(theta), jnp.asarray(y0), jnp.asarray(goal))
    np.testing.assert_allclose(pos[10::10], traj.pos, atol=1e-6)  # the rollout's steps


def test_reaching_export_is_the_dmp_rollout_of_ps(reach_skill, tmp_path, capsys):
    path, learner, state = reach_skill
    theta = learner.predict(state, jnp.asarray(TAU, jnp.float32))
    dmp = reaching.policy_dmp(reaching.ReachingConfig(**REACH.config))
    home = np.asarray(reaching.HOME)
    rollout = dmp.rollout(theta, jnp.asarray(home, jnp.float32), jnp.asarray(home, jnp.float32))
    assert np.ptp(np.asarray(rollout.pos), axis=0).max() > 0.1  # it moves
    # at the DMP's own rate (100 Hz): the start state, then the rollout = the servo input
    traj = export.joint_trajectory(learner, state, TAU, 100.0)
    np.testing.assert_allclose(traj.time, np.arange(21) * 0.01, atol=1e-12)
    np.testing.assert_allclose(traj.position[0], home, atol=1e-6)
    np.testing.assert_allclose(traj.velocity[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.position[1:], rollout.pos, atol=1e-5)
    np.testing.assert_allclose(traj.velocity[1:], rollout.vel, atol=1e-4)
    np.testing.assert_allclose(traj.position[1:], REACH.simulate(theta).q_des, atol=1e-5)
    # at 1 kHz through the CLI, read back: solve_ivp of the same DMP (rtol 1e-10)
    assert cli.main(["export", str(path), "--tau", *map(str, TAU), "--rate", "1000",
                     "--out", str(tmp_path / "t.csv")]) == 0
    assert "wrote 201 samples of 7 joints" in capsys.readouterr().err
    table = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "t.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["time", "pos_waist_yaw"] and header[8] == "vel_waist_yaw"
    y, vel, _ = ode_dmp(dmp.config, np.asarray(theta), home, home, held_forcing(dmp.config),
                        t_eval=table[:, 0])
    assert table.shape == (201, 15)
    assert amplitude_error(table[:, 1:8], y) < 1e-5  # of each joint's range of motion
    assert amplitude_error(table[:, 8:], vel) < 1e-5


def test_json_holds_the_same_trajectory(reach_skill, tmp_path):
    path, learner, state = reach_skill
    out = tmp_path / "sub" / "t.json"
    assert cli.main(["export", str(path), "--tau", *map(str, TAU), "--rate", "250",
                     "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    traj = export.joint_trajectory(learner, state, TAU, 250.0)
    assert data["format"] == export.FORMAT and data["kind"] == "dmp"
    assert data["tau"] == list(TAU) and data["rate_hz"] == 250.0 and len(data["joints"]) == 7
    np.testing.assert_allclose(data["time"], traj.time)
    np.testing.assert_allclose(data["position"], traj.position)
    np.testing.assert_allclose(data["velocity"], traj.velocity)


def test_planar_arm_exports_its_one_posture_without_a_rate(tmp_path, capsys):
    """A static posture needs no --rate (none is demanded); one given is said unused."""
    learner, state = write_skill(tmp_path / "arm.npz", ARM)
    tau = (0.5, 0.2)
    assert cli.main(["export", str(tmp_path / "arm.npz"), "--tau", *map(str, tau),
                     "--out", str(tmp_path / "arm.json")]) == 0
    err = capsys.readouterr().err
    assert "static posture (no DMP)" in err and "--rate" not in err
    data = json.loads((tmp_path / "arm.json").read_text())
    assert data["kind"] == "posture" and data["time"] == [0.0] and data["rate_hz"] is None
    np.testing.assert_allclose(data["position"][0], learner.predict(state, jnp.asarray(tau)),
                               atol=1e-7)
    assert data["velocity"] == [[0.0] * ARM.num_params]
    assert cli.main(["export", str(tmp_path / "arm.npz"), "--tau", *map(str, tau), "--rate",
                     "50", "--out", str(tmp_path / "rate.json")]) == 0
    assert "--rate is not used" in capsys.readouterr().err
    assert (tmp_path / "rate.json").read_text() == (tmp_path / "arm.json").read_text()


def test_export_refuses_what_it_cannot_write(reach_skill, tmp_path, capsys):
    path = str(reach_skill[0])
    assert cli.main(["export", path, "--tau", "0.1", "0.2", "--out",
                     str(tmp_path / "t.csv")]) == 2  # a DMP trajectory needs its rate
    assert "moves along a DMP trajectory: give its sample rate, --rate HZ" in (
        capsys.readouterr().err)
    assert not (tmp_path / "t.csv").exists()
    assert cli.main(["export", path, "--tau", "0.1", "--rate", "10"]) == 2
    assert "--tau needs 2 finite numbers" in capsys.readouterr().err
    assert cli.main(["export", path, "--tau", "0.1", "0.2", "--rate", "10", "--out",
                     str(tmp_path / "t.txt")]) == 2
    assert "must end in .csv or .json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["export", path, "--tau", "0.1", "0.2", "--rate", "0"])
    assert exit_info.value.code == 2 and "--rate must be a number" in capsys.readouterr().err
