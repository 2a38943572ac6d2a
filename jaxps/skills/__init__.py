"""Parameterized skills PS(τ) and their registry.

``make(name, task, **config)`` builds a registered skill for ``task``;
``register(name, factory)`` adds one (``factory(task, **config) -> Skill``).
"""

from __future__ import annotations

from collections.abc import Callable

from jaxps.registry import Registry
from jaxps.skills.base import Skill
from jaxps.skills.elm import ELMParams, elm_skill
from jaxps.skills.gcv import GCVState, gcv_skill
from jaxps.skills.local import LocalState, local_skill
from jaxps.skills.nearest import NearestState, nearest_skill
from jaxps.skills.polynomial import PolynomialState, polynomial_skill
from jaxps.skills.select import SelectState, select_skill
from jaxps.skills.tiled import tiled_skill

_REGISTRY = Registry("skill", {"elm": elm_skill, "gcv": gcv_skill, "local": local_skill,
                                "nearest": nearest_skill, "polynomial": polynomial_skill,
                                "select": select_skill, "tiled": tiled_skill})


def register(name: str, factory: Callable[..., Skill], replace: bool = False) -> None:
    """Add a skill: ``make(name, task, **config)`` then calls ``factory(task, **config)``.

    A name already registered (a built-in too) is replaced only with ``replace=True``.
    """
    _REGISTRY.register(name, factory, replace)


def names() -> list[str]:
    """The registered skills."""
    return _REGISTRY.names()


def make(name: str, task, **config) -> Skill:
    """Build the registered skill ``name`` for ``task``."""
    return _REGISTRY.make(name, task, **config)


__all__ = ["ELMParams", "GCVState", "LocalState", "NearestState", "PolynomialState",
           "SelectState", "Skill", "elm_skill", "gcv_skill", "local_skill", "make", "names",
           "nearest_skill", "polynomial_skill", "register", "select_skill", "tiled_skill"]
