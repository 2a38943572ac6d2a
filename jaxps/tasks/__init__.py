"""Task families and their registry.

``make(name, **config)`` builds a registered family; ``register(name, factory)`` adds one
(a factory is any callable ``(**config) -> Task``). ``make_task`` turns the reward of one
θ into a Task (see ``jaxps.tasks.base``).
"""

from __future__ import annotations

from collections.abc import Callable

from jaxps.registry import Registry
from jaxps.tasks.base import (
    RolloutInfo,
    Task,
    finite_or_worst,
    make_task,
    uniform_box_sampler,
)
from jaxps.tasks.callback import from_callback, host_map
from jaxps.tasks.planar_arm import joint_positions, make_planar_arm


def _sine_tube(**config) -> Task:
    from jaxps.tasks.sine_tube import make_sine_tube

    return make_sine_tube(**config)


def _reaching(**config) -> Task:
    from jaxps.tasks.reaching import make_reaching

    return make_reaching(**config)


_REGISTRY = Registry("task", {
    "planar-arm": make_planar_arm,
    "reaching": _reaching,
    "sine-tube": _sine_tube,
})


def register(name: str, factory: Callable[..., Task], replace: bool = False) -> None:
    """Add a task family: ``make(name, **config)`` then calls ``factory(**config)``.

    A name already registered (a built-in too) is replaced only with ``replace=True``.
    """
    _REGISTRY.register(name, factory, replace)


def names() -> list[str]:
    """The registered task families."""
    return _REGISTRY.names()


def make(name: str, **config) -> Task:
    """Build the registered task family ``name`` with ``config``."""
    return _REGISTRY.make(name, **config)


__all__ = [
    "RolloutInfo", "Task", "finite_or_worst", "from_callback", "host_map", "joint_positions",
    "make", "make_planar_arm", "make_task", "names", "register", "uniform_box_sampler",
]
