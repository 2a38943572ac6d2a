"""Figures of the reaching task: PS-alone hand paths with the grid (the thesis's Fig. 3.2) and a
rendered frame. Written by ``jaxps run reaching`` next to the standard outputs."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import io, plot
from jaxps.tasks import reaching


def ps_rollouts(learner, state, taus):
    """PS alone on targets: θ = PS(τ), the rollouts' traces and their scores.

    Args:
        learner, state: a reaching learner and one (unbatched) state.
        taus: (P, 2) targets (y, z).

    Returns:
        (thetas (P, F), Simulation with fields (P, T, ...), RolloutInfo with fields (P, 1),
        targets (P, 3) in the plane x = ``reaching.TARGET_X``).
    """
    taus = jnp.asarray(taus, jnp.float32)
    thetas = jax.vmap(lambda t: learner.predict(state, t))(taus)
    task = on_the_c_engine(learner.task)
    sims = jax.jit(jax.vmap(task.simulate))(thetas)
    _, info = jax.jit(jax.vmap(lambda th, t: task.rollout_reward(th[None], t)))(thetas, taus)
    targets = np.concatenate([np.full((len(taus), 1), reaching.TARGET_X), np.asarray(taus)], 1)
    return thetas, sims, info, targets


def on_the_c_engine(task):
    """The reaching task ``task`` on MuJoCo's C engine (MJX and C agree to µm): a figure's
    few rollouts take milliseconds there, where every new MJX program compiles MJX's step
    again (tens of seconds on a GPU)."""
    return reaching.make_reaching(**{**task.config, "backend": "c"})


def save_reaching_figures(out: Path, learner, state, batch) -> None:
    """``reaching_paths.png`` (front and side views) and ``reaching_frame.png`` (a render of
    the first held-out target; skipped with a message where no OpenGL context exists),
    both for the first learner of the batch."""
    import matplotlib.pyplot as plt

    first = jax.tree.map(lambda x: x[0], state)
    _, sims, info, targets = ps_rollouts(learner, first, batch.eval_taus[0])
    bars = reaching.grid_bars(reaching.load_model())
    io.write_atomically(Path(out) / "reaching_paths.png", lambda f: plot.save_reaching_paths(
        f, sims.hand, targets, bars, info.success[:, 0]))
    img = reaching.render_frame(sims.qpos[0, -1], targets[0], sims.hand[0])
    if img is not None:
        io.write_atomically(Path(out) / "reaching_frame.png",
                            lambda f: plt.imsave(f, img, format="png"))
