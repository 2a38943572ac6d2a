"""Figures carry legends and fill their width (synthetic data, no simulation)."""

import matplotlib.pyplot as plt
import numpy as np
from PIL import Image

from jaxps import plot


def _reaching_data():
    t = np.linspace(0.0, 1.0, 10)[:, None]
    start, ends = np.array([0.25, -0.2, 0.45]), np.array([[0.45, -0.3, 0.3], [0.45, -0.1, 0.6]])
    paths = start + t[None] * (ends - start)[:, None]  # (2, 10, 3)
    bars = np.array([[[0.38, -0.47, 0.18], [0.42, 0.07, 0.21]],
                     [[0.38, -0.21, 0.18], [0.42, -0.19, 0.72]]])
    return paths, ends, bars


def test_reaching_paths_have_a_legend_of_every_mark():
    paths, targets, bars = _reaching_data()
    fig, (ax1, ax2) = plt.subplots(1, 2)
    plot.plot_reaching_paths(ax1, ax2, paths, targets, bars, np.array([True, False]))
    texts = [t.get_text() for t in ax2.get_legend().get_texts()]
    plt.close(fig)
    assert texts == ["hand path, solved", "hand path, failed", "target, solved",
                     "target, missed", "grid bars"]
    assert ax1.get_legend() is None  # one legend, beside the side view


def test_saved_reaching_paths_leave_no_blank_half(tmp_path):
    """Each view is as wide as its data: the side view (x span 0.2 m) gets a narrow
    column, so the right half of the image is not blank (no column of white pixels
    wider than 15 % of the width)."""
    paths, targets, bars = _reaching_data()
    plot.save_reaching_paths(tmp_path / "p.png", paths, targets, bars, np.array([True, False]))
    img = np.asarray(Image.open(tmp_path / "p.png").convert("L"))
    blank = np.all(img > 250, axis=0)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, blank.astype(int), 0])))[::2]
    assert runs.max() < 0.15 * img.shape[1]


def test_arm_postures_have_a_legend_unless_asked_not_to():
    xy = np.cumsum(np.full((3, 5, 2), 0.1), axis=1)
    fig, (ax1, ax2) = plt.subplots(1, 2)
    plot.plot_arm_postures(ax1, xy, target=(0.5, 0.5))
    plot.plot_arm_postures(ax2, xy[0], target=(0.5, 0.5), legend=False)
    texts = [t.get_text() for t in ax1.get_legend().get_texts()]
    plt.close(fig)
    assert texts == ["postures", "target"] and ax2.get_legend() is None
