"""Policy searches and their registry.

Every search is a ``Search`` (``jaxps.search.base``): evosax's distribution-based
strategies (``es_search``; CMA-ES by default) and a likelihood-ratio policy gradient with
an optax optimizer (``pg_search``). ``make(name, num_dims, **config)`` rebuilds one from
its name and config; ``register(name, factory)`` adds one
(``factory(num_dims, **config) -> Search``). Contextual CMA-ES (``make_contextual_cmaes``,
with its own ask-tell protocol over contexts) is exported here too, outside the registry.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

from jaxps.registry import Registry
from jaxps.search.base import (
    Optimizer,
    Search,
    SearchCarry,
    SearchParams,
    SearchResult,
    make_search,
    run_search,
    search_params,
)
from jaxps.search.contextual import (
    ContextualCMAES,
    ContextualCMAESParams,
    ContextualCMAESState,
    make_contextual_cmaes,
)
from jaxps.search.es import STRATEGIES, default_pop_size, es_search
from jaxps.search.pg import pg_search

_REGISTRY = Registry("search", {
    "pg": pg_search,
    **{name: functools.partial(es_search, strategy=name) for name in STRATEGIES},
})


def register(name: str, factory: Callable[..., Search], replace: bool = False) -> None:
    """Add a search: ``make(name, num_dims, **config)`` calls ``factory(num_dims, **config)``.

    A name already registered (a built-in too) is replaced only with ``replace=True``.
    """
    _REGISTRY.register(name, factory, replace)


def names() -> list[str]:
    """The registered searches."""
    return _REGISTRY.names()


def make(name: str, num_dims: int, **config) -> Search:
    """Build the registered search ``name`` for F = ``num_dims``."""
    if config.get("optimizer") == "custom":
        raise ValueError(f"search {name!r} was built with a custom optimizer; rebuild it "
                         "yourself and pass it in")
    return _REGISTRY.make(name, num_dims, **config)


__all__ = ["ContextualCMAES", "ContextualCMAESParams", "ContextualCMAESState",
           "Optimizer", "STRATEGIES", "Search", "SearchCarry", "SearchParams", "SearchResult",
           "default_pop_size", "es_search", "make", "make_contextual_cmaes", "make_search",
           "names", "pg_search", "register", "run_search", "search_params"]
