"""Figures of the reaching task: PS-alone hand paths with the grid (the thesis's Fig. 3.2) and a
rendered frame. Written by ``jaxps run reaching`` next to the standard outputs."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxps import plot
from jaxps.tasks import reaching


def save_reaching_figures(out: Path, learner, state, batch) -> None:
    """``reaching_paths.png`` (front and side views) and ``reaching_frame.png`` (a render of
    the first held-out target; skipped with a message where no OpenGL context exists),
    both for the first learner of the batch."""
    import matplotlib.pyplot as plt

    first = jax.tree.map(lambda x: x[0], state)
    taus = batch.eval_taus[0]
    thetas = jax.vmap(lambda t: learner.predict(first, t))(taus)
    sims = jax.jit(jax.vmap(learner.task.simulate))(thetas)
    _, info = jax.jit(jax.vmap(lambda th, t: learner.task.rollout_reward(th[None], t)))(
        thetas, taus)
    targets = np.concatenate([np.full((len(taus), 1), reaching.TARGET_X), np.asarray(taus)], 1)
    bars = reaching.grid_bars(reaching.load_model())
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    plot.plot_reaching_paths(ax1, ax2, sims.hand, targets, bars, info.success[:, 0])
    fig.tight_layout()
    fig.savefig(Path(out) / "reaching_paths.png", dpi=120)
    plt.close(fig)
    img = reaching.render_frame(sims.qpos[0, -1], targets[0], sims.hand[0])
    if img is not None:
        plt.imsave(Path(out) / "reaching_frame.png", img)
