"""Plots shared by the CLI, the benchmarks and the notebooks (matplotlib, no global state).

Every ``plot_*`` function draws on an ``Axes`` it is given and returns it; ``save_*``
functions build a figure, write it and close it.
"""

from __future__ import annotations

import matplotlib.pyplot as plt  # headless: matplotlib falls back to Agg by itself
import numpy as np


def _band(ax, x, values, label, color=None, log=False, zorder=2):
    values = np.asarray(values, dtype=float)
    med = np.median(values, axis=0)
    q25, q75 = np.percentile(values, [25, 75], axis=0)
    (line,) = ax.plot(x, med, label=label, color=color, lw=1.5, zorder=zorder, alpha=0.9)
    ax.fill_between(x, q25, q75, color=line.get_color(), alpha=0.15, lw=0, zorder=zorder - 1)
    if log:
        ax.set_yscale("log")
    return line


def plot_rollouts_per_task(ax, rollouts, scratch=None, groups=None, group_label="α"):
    """Median and interquartile band of rollouts per task against the task index.

    Args:
        ax: matplotlib Axes.
        rollouts: (B, N) rollouts per learner and task.
        scratch: optional (S, N) rollouts of CMA-ES from scratch on the same tasks.
        groups: optional (B,) condition value per learner; one curve per value.
    """
    rollouts = np.asarray(rollouts)
    x = np.arange(1, rollouts.shape[1] + 1)
    if scratch is not None:
        _band(ax, x, np.atleast_2d(scratch), "search from home, no PS", color="0.45", log=True,
              zorder=2)
    if groups is None:
        _band(ax, x, rollouts, "bootstrapped PS", log=True, zorder=4)
    else:
        groups = np.asarray(groups)
        for i, g in enumerate(np.unique(groups)):  # later conditions on top
            _band(ax, x, rollouts[groups == g], f"PS, {group_label}={g:g}", log=True,
                  zorder=4 + i)
    ax.axhline(1, color="k", ls=":", lw=1, zorder=1)
    ax.text(x[-1], 1.08, "PS alone solves it (1 rollout)", ha="right", va="bottom", fontsize=7)
    ax.set_xlabel("training task")
    ax.set_ylabel("rollouts per task (median, IQR band)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_eval_success(ax, success, groups=None, group_label="α"):
    """Held-out success rate of PS alone (median and IQR) against the task index."""
    success = np.asarray(success)
    x = np.arange(1, success.shape[1] + 1)
    if groups is None:
        _band(ax, x, success, "PS alone")
    else:
        groups = np.asarray(groups)
        for g in np.unique(groups):
            _band(ax, x, success[groups == g], f"{group_label}={g:g}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("training task")
    ax.set_ylabel("held-out success of PS alone (median, IQR)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def save_summary_figure(path, history, scratch_rollouts, groups=None, title=None):
    """Two panels: rollouts per task (log) and held-out success; written to ``path`` (a
    file name or a binary file object)."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    plot_rollouts_per_task(ax1, history.rollouts, scratch_rollouts, groups)
    plot_eval_success(ax2, history.eval_success_rate, groups)
    n = np.asarray(history.rollouts).shape[0]
    fig.suptitle(f"{title + ': ' if title else ''}{n} learners; lines are medians over "
                 "learners, bands their interquartile range", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120, format="png")  # a path or a binary file object
    plt.close(fig)


def plot_heatmap(ax, values, row_labels, col_labels, row_title, col_title, log=False,
                 fmt="{:.2g}", cmap="viridis"):
    """Annotated heatmap of a (R, C) table (e.g. Fig. 3.5 / 3.7 of the thesis)."""
    values = np.asarray(values, dtype=float)
    shown = np.log10(np.maximum(values, 1e-30)) if log else values
    im = ax.imshow(shown, cmap=cmap, aspect="auto")
    ax.set_xticks(range(len(col_labels)), [str(c) for c in col_labels])
    ax.set_yticks(range(len(row_labels)), [str(r) for r in row_labels])
    ax.set_xlabel(col_title)
    ax.set_ylabel(row_title)
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(j, i, fmt.format(values[i, j]), ha="center", va="center", fontsize=7,
                    color="w")
    cbar = ax.figure.colorbar(im, ax=ax)
    if log:
        cbar.set_label("log10")
    return ax


def plot_arm_postures(ax, joint_xy, target=None, color="C0", alpha=0.6, label="posture",
                      legend=True):
    """Planar arm postures: joint_xy (P, n + 1, 2) or (n + 1, 2); the target (2,) as a red
    cross; a legend naming both unless ``legend`` is False."""
    joint_xy = np.asarray(joint_xy)
    if joint_xy.ndim == 2:
        joint_xy = joint_xy[None]
    for i, xy in enumerate(joint_xy):
        ax.plot(xy[:, 0], xy[:, 1], "-o", ms=2, color=color, alpha=alpha,
                label=(label if len(joint_xy) == 1 else f"{label}s") if i == 0 else None)
    if target is not None:
        ax.plot(*np.asarray(target), "rx", ms=8, mew=2, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if legend:
        ax.legend(fontsize=7)
    return ax


def reaching_legend_handles() -> list:
    """Legend entries of ``plot_reaching_paths``: solved and failed paths, their targets,
    the grid."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Line2D([], [], color="k", ls="-", lw=1, label="hand path, solved"),
            Line2D([], [], color="k", ls="--", lw=1, label="hand path, failed"),
            Line2D([], [], color="C3", marker="o", ls="", ms=4, label="target, solved"),
            Line2D([], [], color="C1", marker="o", ls="", ms=4, label="target, missed"),
            Patch(color="saddlebrown", alpha=0.8, label="grid bars")]


def plot_reaching_paths(ax_front, ax_side, paths, targets, bars, success=None, legend=True,
                        title="PS alone, held-out targets (front)"):
    """End-effector paths with the grid (the thesis's Fig. 3.2), in two views.

    Args:
        ax_front: Axes for the y-z view (looking at the grid from the robot).
        ax_side: Axes for the x-z view (from the side), or None.
        paths: (P, T, 3) hand positions; targets: (P, 3); bars: (n, 2, 3) box corners.
        success: optional (P,) bool; failures are drawn dashed, their targets orange.
        legend: add the legend (``reaching_legend_handles``) right of the last view.
        title: title of the front view.
    """
    paths, targets, bars = (np.asarray(a) for a in (paths, targets, bars))
    success = np.ones(len(paths), bool) if success is None else np.asarray(success)
    from matplotlib.patches import Rectangle

    views = [(ax_front, 1, 2, "y [m]")] + ([(ax_side, 0, 2, "x [m]")] if ax_side else [])
    for ax, i, j, xlabel in views:
        for lo, hi in bars:
            ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j],
                                   color="saddlebrown", alpha=0.8))
        for p, t, ok in zip(paths, targets, success, strict=True):
            ax.plot(p[:, i], p[:, j], "k-" if ok else "k--", lw=1)
            ax.plot(t[i], t[j], "o", color="C3" if ok else "C1", ms=4)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("z [m]")
        ax.set_aspect("equal")
    ax_front.invert_xaxis()  # seen from the robot: +y (left) is on the left
    ax_front.set_title(title)
    if ax_side:
        ax_side.set_title("side")
    if legend:
        views[-1][0].legend(handles=reaching_legend_handles(), fontsize=8, loc="upper left",
                            bbox_to_anchor=(1.04, 1.0), borderaxespad=0.0)
    return ax_front


def save_reaching_paths(path, paths, targets, bars, success=None,
                        title="PS alone, held-out targets (front)"):
    """Both views of ``plot_reaching_paths`` side by side, each as wide as its data (equal
    aspect, no blank space), the legend on the right; written to ``path`` (a file name or
    a binary file object) as PNG.

    Args:
        path: output file or binary file object.
        paths: (P, T, 3) hand positions; targets: (P, 3); bars: (n, 2, 3) box corners.
        success: optional (P,) bool.
        title: title of the front view.
    """
    points = np.concatenate([np.asarray(paths).reshape(-1, 3), np.asarray(targets),
                             np.asarray(bars).reshape(-1, 3)])
    span = np.ptp(points, axis=0)  # x, y, z extents
    fig, (ax1, ax2) = plt.subplots(1, 2, width_ratios=[span[1], span[0]],
                                   figsize=(4.2 * (span[1] + span[0]) / span[2] + 2.2, 4.6),
                                   layout="constrained")
    plot_reaching_paths(ax1, ax2, paths, targets, bars, success, title=title)
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)
