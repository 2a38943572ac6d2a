"""A last search from home, with a larger population, for a task still unsolved.

Whether a search from home fails depends more on its key than on the target (reaching: of
22 two-stage searches from home that capped on 800 targets, 18 had targets that CMA-ES
from home solved with another key), so a fresh search mostly solves what one run missed.
Where the task is still unsolved after the stages before, this stage rolls out home (1
rollout) and runs one more full-space search from there on the task reward R alone, with
the search's σ₀, a cap of its own and Nλ = ``pop_size``: by default the population of an
IPOP-CMA-ES restart (evosax's ``IPOPRestartParams.population_size_multiplier`` × the
search's Nλ; Auger & Hansen 2005). θ* is the retry's best if it solves τ or reaches at
least the earlier best's task reward. Where every search solves, no generation runs.

After a search from PS's side its θ* goes into the stages' memories and not into PS
(``Job.ps_learns``), as the fallback's does.
"""

from __future__ import annotations

from evosax.core.restart import IPOPRestartParams

from jaxps import search as searches
from jaxps import validation
from jaxps.search import Search
from jaxps.stages.base import Job, Parts, Stage, TaskContext, unsolved
from jaxps.stages.fallback import from_home_steps, take_better


def retry_search(search: Search, pop_size: int | None) -> Search:
    """``search`` rebuilt from its spec with Nλ = ``pop_size`` (None: IPOP's multiplier ×
    its own)."""
    if pop_size is None:
        pop_size = IPOPRestartParams().population_size_multiplier * search.pop_size
    try:
        return searches.make(search.name, search.num_dims,
                             **{**search.config, "pop_size": pop_size})
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"retry pop_size={pop_size}: the search {search.name!r} cannot be "
                         f"rebuilt with that population: {err}") from err


def retry_from_home(pop_size: int | None = None) -> Stage:
    """The stage ``retry`` (see the module doc).

    Args:
        pop_size: Nλ of the retry's search (None: twice the search's, IPOP's default).
    """
    if pop_size is not None:
        pop_size = validation.positive_int("retry pop_size", pop_size, minimum=2,
                                           maximum=100_000)

    def check(parts: Parts):
        if "pop_size" not in parts.search.config:
            raise ValueError(f"the retry needs a search with a pop_size option; "
                             f"{parts.search.name!r} has none")
        retry_search(parts.search, pop_size)

    def due(job: Job, ctx: TaskContext):
        return unsolved(job, ctx)

    def finish(result, on, job: Job, ctx: TaskContext):
        job = take_better(job, result, on)
        return job._replace(ps_learns=job.ps_learns & ~(on & ~job.from_home))

    def steps(parts: Parts):
        return from_home_steps(parts, retry_search(parts.search, pop_size), due, None, None,
                               finish)

    return Stage("retry", options={"pop_size": pop_size}, check=check, steps=steps)
