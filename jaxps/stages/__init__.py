"""The stages a task's plan is made of, and their registry.

A plan is a tuple of ``Stage`` s run in order for every training task (``jaxps.stages.base``
has the protocol). The thesis's algorithm is ``THESIS = (policy_search(),)``: a search from
θ_PS. The others:

| stage | factory | what it does |
|---|---|---|
| ``home`` | ``home_start()`` | where PS fails, roll out home too; start from the better |
| ``nearest`` | ``nearest_start()`` | ... the θ* of the nearest solved task (a memory) |
| ``alpha_once_learned`` | ``alpha_once_learned()`` | α = 0 where PS knows nothing at τ |
| ``manifold`` | ``manifold_search(...)`` | CMA-ES over the skill's task manifold first |
| ``sigma0`` | ``uncertainty_sigma0(...)`` | σ₀ from the skill's uncertainty at τ |
| ``subspace`` | ``subspace_search(...)`` | from home, the task's subspace of θ first |
| ``search`` | ``policy_search(...)`` | the learner's Search part (may give up) |
| ``fallback`` | ``fallback_from_home(...)`` | where the search gave up, search from home |
| ``retry`` | ``retry_from_home(...)`` | a task still unsolved: one more search from home |
| ``margin`` | ``label_margin(...)`` | a solved task: search on to f tolerances inside |
| ``hindsight`` | ``hindsight_label()`` | consolidate θ* at the task it achieved |

``make(name, **options)`` builds a registered stage (``{"name": ..., **options}`` in a
preset), ``register(name, factory)`` adds one; a stage defined anywhere can also be put
into a plan directly. A stage's rollouts are ask-tell steps (``jaxps.stages.steps``:
``start_step``, ``rollout_step``, ``search_step``), which the plan's loop
(``jaxps.stages.loop``) rolls out for every learner in one call per generation.
"""

from __future__ import annotations

from collections.abc import Callable

from jaxps.registry import Registry
from jaxps.stages.alpha import alpha_once_learned
from jaxps.stages.base import (
    Job,
    Parts,
    Stage,
    TaskContext,
    check_stage,
    regularized_objective,
    start_step,
    try_start,
)
from jaxps.stages.fallback import fallback_from_home
from jaxps.stages.hindsight import hindsight_label
from jaxps.stages.home import home_start
from jaxps.stages.manifold import manifold_search
from jaxps.stages.margin import label_margin
from jaxps.stages.nearest import nearest_start
from jaxps.stages.retry import retry_from_home
from jaxps.stages.search import policy_search
from jaxps.stages.sigma0 import uncertainty_sigma0
from jaxps.stages.steps import SearchSetup, Step, no_rollout_step, rollout_step, search_step
from jaxps.stages.subspace import subspace_search

_REGISTRY = Registry("stage", {
    "home": home_start, "nearest": nearest_start, "alpha_once_learned": alpha_once_learned,
    "manifold": manifold_search, "sigma0": uncertainty_sigma0, "subspace": subspace_search,
    "search": policy_search, "fallback": fallback_from_home, "retry": retry_from_home,
    "margin": label_margin, "hindsight": hindsight_label,
})

THESIS = (policy_search(),)


def register(name: str, factory: Callable[..., Stage], replace: bool = False) -> None:
    """Add a stage: ``make(name, **options)`` calls ``factory(**options)``."""
    _REGISTRY.register(name, factory, replace=replace)


def names() -> list[str]:
    """The registered stages."""
    return _REGISTRY.names()


def make(name: str, **options) -> Stage:
    """Build the registered stage ``name``."""
    return _REGISTRY.make(name, **options)


def stage_spec(stage: Stage) -> dict:
    """``{"name": ..., **options}`` of a stage (JSON-able; ``make`` rebuilds it)."""
    return {"name": stage.name, **stage.options}


def build_plan(specs) -> tuple[Stage, ...]:
    """A plan from stage specs ``[{"name": ..., **options}, ...]``."""
    if isinstance(specs, dict) or not all(isinstance(s, dict) and "name" in s for s in specs):
        raise ValueError(f"a plan spec is a list of {{'name': ..., **options}}, got {specs!r}")
    return tuple(make(**spec) for spec in specs)


__all__ = ["THESIS", "Job", "Parts", "SearchSetup", "Stage", "Step", "TaskContext",
           "alpha_once_learned", "build_plan", "check_stage", "fallback_from_home",
           "hindsight_label", "home_start", "label_margin", "make", "manifold_search",
           "names", "nearest_start", "no_rollout_step", "policy_search", "register",
           "regularized_objective", "retry_from_home", "rollout_step", "search_step",
           "stage_spec", "start_step", "subspace_search", "try_start",
           "uncertainty_sigma0"]
