"""Task families and their registry.

``make(name, **config)`` builds a registered family; ``register(name, factory)`` adds one
(a factory is any callable ``(**config) -> Task``). ``make_task`` turns the reward of one
θ into a Task (see ``jaxps.tasks.base``).
"""

from __future__ import annotations

from collections.abc import Callable

from jaxps.tasks.base import (
    RolloutInfo,
    Task,
    finite_or_worst,
    make_task,
    uniform_box_sampler,
)


def _planar_arm(**config) -> Task:
    from jaxps.tasks.planar_arm import make_planar_arm

    return make_planar_arm(**config)


def _sine_tube(**config) -> Task:
    from jaxps.tasks.sine_tube import make_sine_tube

    return make_sine_tube(**config)


def _reaching(**config) -> Task:
    from jaxps.tasks.reaching import make_reaching

    return make_reaching(**config)


_REGISTRY: dict[str, Callable[..., Task]] = {
    "planar-arm": _planar_arm,
    "reaching": _reaching,
    "sine-tube": _sine_tube,
}


def register(name: str, factory: Callable[..., Task]) -> None:
    """Add a task family: ``make(name, **config)`` then calls ``factory(**config)``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"task name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"factory for task {name!r} must be callable")
    _REGISTRY[name] = factory


def names() -> list[str]:
    """The registered task families."""
    return sorted(_REGISTRY)


def make(name: str, **config) -> Task:
    """Build the registered task family ``name`` with ``config``."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(names())}")
    return _REGISTRY[name](**config)


__all__ = [
    "RolloutInfo", "Task", "finite_or_worst", "make", "make_task", "names", "register",
    "uniform_box_sampler",
]
