"""Nearest-neighbour skill (the baseline): PS(τ) = the θ* of the nearest task solved before.

The state is a fixed-size memory of consolidated pairs; when it is full the last slot is
overwritten. An empty memory predicts offset 0 (home). Uncertainty is the distance from τ
to the nearest remembered task (+inf when empty).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxps import validation
from jaxps.elm import as_task
from jaxps.skills.base import Skill
from jaxps.tasks.base import Task


class NearestState(NamedTuple):
    """Memory of solved tasks."""

    taus: jax.Array  # (C, E) solved tasks (first ``count`` rows valid)
    offsets: jax.Array  # (C, F) their θ* − θ_home
    count: jax.Array  # () int32, pairs consolidated so far


class NearestParams(NamedTuple):
    """The nearest-neighbour skill has no hyperparameters."""


def nearest_skill(task: Task, capacity: int = 100) -> Skill:
    """Nearest-neighbour memory of up to ``capacity`` solved tasks of ``task``."""
    capacity = validation.positive_int("capacity", capacity)
    e, f = task.task_dim, task.num_params

    def init(key, params) -> NearestState:
        del key, params
        return NearestState(jnp.zeros((capacity, e)), jnp.zeros((capacity, f)), jnp.int32(0))

    def distances(state: NearestState, tau):
        dist = jnp.linalg.norm(state.taus - as_task(tau), axis=-1)
        return jnp.where(jnp.arange(capacity) < state.count, dist, jnp.inf)

    def predict(state: NearestState, tau):
        nearest = state.offsets[jnp.argmin(distances(state, tau))]
        return jnp.where(state.count > 0, nearest, 0.0)

    def update(state: NearestState, tau, offset, params) -> NearestState:
        del params
        i = jnp.minimum(state.count, capacity - 1)
        return NearestState(state.taus.at[i].set(tau), state.offsets.at[i].set(offset),
                            state.count + 1)

    def uncertainty(state: NearestState, tau):
        return jnp.min(distances(state, tau))

    def complexity(state: NearestState):
        return jnp.float32(0.0)  # no readout

    return Skill("nearest", dict(capacity=capacity), NearestParams(), init, predict, update,
                 uncertainty, complexity, count=lambda state, tau: state.count)
