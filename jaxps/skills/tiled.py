"""A tiled skill: the task box cut into a grid of cells, one sub-skill per cell.

Where the solutions of neighbouring tasks are not one smooth function of τ — reaching
through different openings of a grid, grasping from different sides — a single
regression blends the solutions of two regimes near their border and predicts a policy
that belongs to neither. A tiled skill keeps one sub-skill (an ELM, a GCV ridge ELM,
local regression, nearest neighbours or a polynomial) per cell of a regular grid over the
task box; a task is predicted and consolidated only by its own cell's sub-skill:

    c(τ) = (⌊u_e n_e⌋)_e with u = (τ − low) / (high − low),   PS(τ) = PS_c(τ)(τ̃),
    τ̃ = low + (u n − c(τ)) (high − low)   (the cell stretched to the whole box).

Every sub-skill has the base skill's settings and params; their states are stacked with
a leading axis C = Π n_e. Uncertainty and count are the cell's; complexity is
√(Σ_c complexity_c²) (for ELMs the Frobenius norm of all readouts).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.elm import as_task
from jaxps.skills.base import Skill
from jaxps.skills.elm import elm_skill
from jaxps.skills.gcv import gcv_skill
from jaxps.skills.local import local_skill
from jaxps.skills.nearest import nearest_skill
from jaxps.skills.polynomial import polynomial_skill
from jaxps.tasks.base import Task

BASES = {"elm": elm_skill, "gcv": gcv_skill, "local": local_skill, "nearest": nearest_skill,
         "polynomial": polynomial_skill}
MAX_CELLS = 4096


def _checked_cells(task: Task, cells, base: str) -> tuple[int, ...]:
    """``cells`` (one positive count per task dimension, at most ``MAX_CELLS`` in all) and
    ``base``, validated."""
    cells = tuple(validation.positive_int("cells", c) for c in
                  (cells if isinstance(cells, (list, tuple)) else np.atleast_1d(cells)))
    if len(cells) != task.task_dim:
        raise ValueError(f"cells needs one count per task dimension ({task.task_dim}), "
                         f"got {cells}")
    validation.positive_int("number of cells", math.prod(cells), maximum=MAX_CELLS)
    if base not in BASES:
        raise ValueError(f"base must be one of {sorted(BASES)}, got {base!r}")
    return cells


def _cell(state, c):
    """Cell ``c``'s sub-skill state of the stacked states."""
    return jax.tree.map(lambda x: x[c], state)


def tiled_skill(task: Task, cells=(2, 2), base: str = "elm", **base_config) -> Skill:
    """One ``base`` skill per cell of a ``cells`` grid over ``task``'s box.

    Args:
        task: the Task.
        cells: (E,) cells per task dimension, e.g. (2, 2) for a 2-D task.
        base: a name of ``BASES``; ``base_config`` goes to its factory.

    Returns: Skill ``tiled`` whose state is the base's state stacked to (C, ...).
    """
    cells = _checked_cells(task, cells, base)
    n_cells = math.prod(cells)
    sub = BASES[base](task, **base_config)
    low, high = jnp.asarray(task.task_low), jnp.asarray(task.task_high)
    counts = jnp.asarray(cells)

    def locate(tau):
        """(cell index (), τ̃ (E,)): the cell of τ and τ in the cell stretched to the box."""
        u = (jnp.asarray(as_task(tau), low.dtype) - low) / (high - low)
        idx = jnp.clip(jnp.floor(u * counts), 0, counts - 1).astype(jnp.int32)
        flat = jnp.ravel_multi_index(tuple(idx), cells, mode="clip")
        return flat, low + (u * counts - idx) * (high - low)

    def init(key, params):
        return jax.vmap(sub.init, in_axes=(0, None))(jax.random.split(key, n_cells), params)

    def predict(state, tau):
        c, local = locate(tau)
        return sub.predict(_cell(state, c), local)

    def update(state, tau, offset, params):
        c, local = locate(tau)
        new = sub.update(_cell(state, c), local, offset, params)
        return jax.tree.map(lambda all_, one: all_.at[c].set(one), state, new)

    def uncertainty(state, tau):
        c, local = locate(tau)
        return sub.uncertainty(_cell(state, c), local)

    def complexity(state):
        return jnp.sqrt(jnp.sum(jax.vmap(sub.complexity)(state) ** 2))

    def count(state, tau):
        c, local = locate(tau)
        return sub.count(_cell(state, c), local)

    config = dict(cells=list(cells), base=base, **sub.config)
    return Skill("tiled", config, sub.default_params, init, predict, update, uncertainty,
                 complexity, param_ranges=sub.param_ranges,
                 count=None if sub.count is None else count)
