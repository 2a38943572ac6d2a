"""``jaxps show``: an animation and a still figure for a planar-arm and for a reaching skill
(tiny skills, MuJoCo's renderer on this CPU), and the pure helpers that choose targets
and frames."""

import numpy as np
import pytest
from _skill_files import write_skill
from _tiny import TASK as ARM
from PIL import Image

from jaxps.app import cli, show
from jaxps.tasks import reaching

REACH = reaching.make_reaching(n_kernels=2, n_steps=20)


def _gif(path):
    with Image.open(path) as im:
        return im.format, im.n_frames, im.size


def test_spread_targets_are_held_out_draws_one_per_opening():
    """Reaching, 4 targets: one behind each opening of the grid, each a held-out draw."""
    taus = show.spread_targets(REACH, 4)
    assert taus.shape == (4, 2)
    centers = np.array([(y, z) for z in reaching.OPENING_CENTERS_Z
                        for y in reaching.OPENING_CENTERS_Y])
    opening = np.argmin(np.linalg.norm(taus[:, None] - centers[None], axis=2), axis=1)
    assert sorted(opening) == [0, 1, 2, 3]
    assert np.all(np.abs(taus - centers[opening]) <= reaching.OPENING_HALF - 0.04 + 1e-6)
    np.testing.assert_array_equal(show.spread_targets(REACH, 4), taus)  # deterministic


def test_targets_from_flags_and_frames(capsys):
    np.testing.assert_array_equal(show.targets_from_flags(ARM, [0.5, 0.2, 0.4, 0.1], 3),
                                  [[0.5, 0.2], [0.4, 0.1]])
    assert show.targets_from_flags(ARM, None, 3).shape == (3, 2)
    assert "outside the task box" not in capsys.readouterr().err
    show.targets_from_flags(ARM, [0.9, 0.9], 3)
    assert "outside the task box" in capsys.readouterr().err
    with pytest.raises(ValueError, match="2 numbers per target"):
        show.targets_from_flags(ARM, [0.5, 0.2, 0.4], 3)
    with pytest.raises(ValueError, match="2 finite numbers"):
        show.targets_from_flags(ARM, [0.5, float("nan")], 3)
    np.testing.assert_array_equal(show.frame_steps(20, 7, 2), [0, 5, 10, 15, 20, 20, 20])
    frames = show.posture_frames(np.zeros(2), np.array([[1.0, 2.0]]), 6, 2)
    np.testing.assert_allclose(frames[0, :, 1], [0, 2 / 3, 4 / 3, 2, 2, 2])


def test_show_animates_a_planar_arm_skill(tmp_path, capsys):
    write_skill(tmp_path / "skill.npz", ARM)
    assert cli.main(["show", str(tmp_path), "--tau", "0.5", "0.2"]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {tmp_path / 'motion.gif'}" in printed and "postures.png" in printed
    fmt, n_frames, size = _gif(tmp_path / "motion.gif")  # the held end frames merge into one
    assert fmt == "GIF" and n_frames == show.FRAMES_PER_TARGET - show.HOLD + 1
    assert size == tuple(round(x * show.DPI) for x in show.ARM_FIGSIZE)
    assert (tmp_path / "motion.gif").stat().st_size < 2e6
    assert Image.open(tmp_path / "postures.png").size[0] > 400


def test_show_renders_a_reaching_skill(tmp_path, capsys):
    write_skill(tmp_path / "skill.npz", REACH)
    paths = show.show(tmp_path, n=2)
    assert paths == [tmp_path / "motion.gif", tmp_path / "paths.png"]
    fmt, n_frames, size = _gif(tmp_path / "motion.gif")
    width, height = show.RENDER_SIZE
    assert fmt == "GIF" and n_frames > 2 * (show.FRAMES_PER_TARGET - show.HOLD)
    assert size == (width, height + show.TITLE_PX)  # a frame and a title line
    assert (tmp_path / "motion.gif").stat().st_size < 2e6
    assert "render skipped" not in capsys.readouterr().out


def test_show_refuses_a_folder_without_a_skill_and_mp4_without_ffmpeg(tmp_path, capsys):
    assert cli.main(["show", str(tmp_path)]) == 2
    assert "no skill file" in capsys.readouterr().err
    import shutil

    if shutil.which("ffmpeg") is None:
        write_skill(tmp_path / "skill.npz", ARM)
        assert cli.main(["show", str(tmp_path), "--n", "1", "--format", "mp4"]) == 2
        assert "needs ffmpeg" in capsys.readouterr().err
        assert not (tmp_path / "motion.mp4").exists()


def _linear_task(name):
    """A task of one's own (the README's): 3 parameters reach a 2-D target linearly."""
    import jax.numpy as jnp

    from jaxps import make_task

    a = jnp.array([[1.0, 0.5, 0.0], [0.0, 1.0, -0.5]])

    def reward(theta, tau):
        error = jnp.linalg.norm(a @ theta - tau)
        return -(error**2), (error, error <= 0.02)

    return make_task(name, task_low=[-1, -1], task_high=[1, 1], theta_home=jnp.zeros(3),
                     reward_threshold=-(0.02**2), sigma0=0.3, reward=reward)


def test_a_skill_of_ones_own_task_says_how_and_is_shown_from_python(tmp_path, capsys):
    """``jaxps show`` on a skill of a task this process does not know: one line naming
    the Python calls; ``show(OUT, task=...)`` and, once registered, ``show(OUT)`` draw
    ``ps_alone.png`` (PS alone's task error over held-out targets)."""
    from PIL import Image

    from jaxps import tasks

    task = _linear_task("linear-show-test")
    write_skill(tmp_path / "skill.npz", task)
    assert cli.main(["show", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "task 'linear-show-test', which is not registered" in err
    assert "jaxps.tasks.register('linear-show-test', make_your_task)" in err
    assert f"jaxps.app.show.show('{tmp_path}', task=your_task)" in err
    assert show.show(tmp_path, taus=[0.2, 0.1], task=task) == [tmp_path / "ps_alone.png"]
    assert Image.open(tmp_path / "ps_alone.png").size[0] > 400
    (tmp_path / "ps_alone.png").unlink()
    tasks.register("linear-show-test", lambda: _linear_task("linear-show-test"))
    assert show.show(tmp_path, n=2) == [tmp_path / "ps_alone.png"]
