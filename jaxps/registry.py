"""A name → factory table; the task, skill and search registries are each one of these."""

from __future__ import annotations

from collections.abc import Callable

from jaxps import validation


class Registry:
    """Factories by name, for one kind of part (``"task"``, ``"skill"``, ``"search"``)."""

    def __init__(self, kind: str, factories: dict[str, Callable]):
        self.kind = kind
        self._factories = dict(factories)

    def register(self, name: str, factory: Callable, replace: bool = False) -> None:
        """Add the factory called by ``make(name, ...)``; a name already registered (a
        built-in included) is replaced only with ``replace=True``."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.kind} name must be a non-empty string, got {name!r}")
        if not callable(factory):
            raise TypeError(f"factory for {self.kind} {name!r} must be callable")
        if not validation.switch("replace", replace, allow_none=False) and (
                name in self._factories):
            raise ValueError(f"{self.kind} {name!r} is already registered; pass replace=True "
                             "to replace it")
        self._factories[name] = factory

    def names(self) -> list[str]:
        """The registered names."""
        return sorted(self._factories)

    def make(self, name: str, *args, **config):
        """``factory(*args, **config)`` of the part registered as ``name``."""
        if name not in self._factories:
            raise ValueError(f"unknown {self.kind} {name!r}; known: {', '.join(self.names())}")
        return self._factories[name](*args, **config)
