"""Distribution-based evolution strategies from evosax 0.3, maximizing a reward.

``es_search(num_dims, "cma_es")`` (the default: CMA-ES, Hansen 2016) and the other
distribution-based strategies of evosax share one ask-tell core. evosax minimizes, so the
core tells it −objective (and a huge fitness for the worst, −inf). Their differences are
handled here:

* σ₀ is ``params.std_init`` for most; xNES samples with std_init² (it scales both its
  step size and its shape matrix by std_init), so it gets √σ₀; Open_ES has no such field
  and takes σ through a schedule, so its strategy object is built inside the traced
  functions with a schedule that closes over the (traced) σ₀.
* Open_ES, PGPE and CR_FM_NES need an even population (mirrored sampling): the default
  population is rounded up to even for them; an odd one given explicitly is an error.
* Open_ES and PGPE follow a gradient with adam; its learning rate defaults to a fixed
  fraction of the default σ₀ (steps in units of the exploration scale). The others
  ignore ``learning_rate``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax
from evosax import algorithms

from jaxps import validation
from jaxps.search.base import Optimizer, Search, make_search

# Fitness given to evosax for the worst objective (−inf); evosax minimizes.
WORST_FITNESS = 1e30

STRATEGIES = {
    "cma_es": "CMA_ES",
    "sep_cma_es": "Sep_CMA_ES",
    "snes": "SNES",
    "xnes": "xNES",
    "open_es": "Open_ES",
    "pgpe": "PGPE",
    "cr_fm_nes": "CR_FM_NES",
}
EVEN_POPULATION = ("open_es", "pgpe", "cr_fm_nes")
OPEN_ES_DECAY = 0.985  # σ_t = σ₀ · decay^t, floored at 1e-3 σ₀
LEARNING_RATE_PER_SIGMA = 0.3  # open_es / pgpe: adam steps of 0.3 σ₀


def default_pop_size(num_dims: int) -> int:
    """Hansen's default population size 4 + floor(3 ln F)."""
    return 4 + int(math.floor(3 * math.log(num_dims)))


def _strategy_builder(strategy: str, pop_size: int, num_dims: int, learning_rate):
    """(build(sigma0) -> evosax strategy, params(strategy, sigma0) -> evosax params).

    Strategies whose σ or learning rate depends on a traced σ₀ are built inside the traced
    functions (evosax takes the schedule and the optimizer in the constructor)."""
    cls = getattr(algorithms, STRATEGIES[strategy])
    solution = jnp.zeros((num_dims,))

    def adam(sig):
        return optax.adam(LEARNING_RATE_PER_SIGMA * sig if learning_rate is None
                          else learning_rate)

    if strategy == "open_es":
        def build(sig):
            schedule = optax.exponential_decay(sig, 1, OPEN_ES_DECAY, end_value=1e-3 * sig)
            return cls(population_size=pop_size, solution=solution, optimizer=adam(sig),
                       std_schedule=schedule)

        return build, lambda es, sig: es.default_params
    if strategy == "pgpe":
        def build_pgpe(sig):
            return cls(population_size=pop_size, solution=solution, optimizer=adam(sig))

        return build_pgpe, lambda es, sig: es.default_params.replace(std_init=sig)
    fixed = cls(population_size=pop_size, solution=solution)
    base = fixed.default_params  # computed once: constants of the compiled program

    def params(es, sig):
        sig = jnp.asarray(sig, jax.dtypes.canonicalize_dtype(jnp.float64))  # x64: float64
        return base.replace(std_init=jnp.sqrt(sig) if strategy == "xnes" else sig)

    return (lambda sig: fixed), params


def evosax_optimizer(strategy: str, pop_size: int, num_dims: int,
                     learning_rate: float | None = None) -> Optimizer:
    """The ask-tell core for an evosax strategy (its state is the evosax state)."""
    build, es_params = _strategy_builder(strategy, pop_size, num_dims, learning_rate)

    def init(key, mean, params):
        es = build(params.sigma0)
        return es.init(key, mean, es_params(es, params.sigma0))

    def ask(key, state, params):
        es = build(params.sigma0)
        return es.ask(key, state, es_params(es, params.sigma0))

    def tell(key, thetas, objective, state, params):
        es = build(params.sigma0)
        fitness = jnp.where(jnp.isfinite(objective), -objective, WORST_FITNESS)
        return es.tell(key, thetas, fitness, state, es_params(es, params.sigma0))[0]

    return Optimizer(init, ask, tell)


def es_search(num_dims: int, strategy: str = "cma_es", pop_size: int | None = None,
              max_generations: int = 100, sigma0: float | None = None,
              learning_rate: float | None = None, polish_generations: int = 0,
              solved_first: bool = False) -> Search:
    """An evosax evolution strategy as a Search.

    Args:
        num_dims: F.
        strategy: one of ``STRATEGIES`` (default "cma_es").
        pop_size: Nλ; default 4 + floor(3 ln F) (rounded up to even where required).
        max_generations: generation cap G.
        sigma0: the search's σ₀ (``SearchParams.sigma0``); None: the task's
            (``jaxps.search.search_params``).
        learning_rate: adam's step of the gradient-following strategies (open_es, pgpe);
            default ``LEARNING_RATE_PER_SIGMA`` × the σ₀ of the search's params.
        polish_generations, solved_first: see ``jaxps.search.base.make_search``.

    Returns:
        Search named ``strategy``.
    """
    validation.switch("solved_first", solved_first, allow_none=False)
    if sigma0 is not None:  # before evosax builds anything (make_search checks it too)
        validation.positive_float("sigma0", sigma0)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {sorted(STRATEGIES)}, got {strategy!r}")
    num_dims = validation.positive_int("search num_dims", num_dims)
    even = strategy in EVEN_POPULATION
    if pop_size is None:
        pop_size = default_pop_size(num_dims)
        pop_size += pop_size % 2 if even else 0
    pop_size = validation.positive_int("search pop_size", pop_size, minimum=2, maximum=100_000)
    if even and pop_size % 2:
        raise ValueError(f"pop_size must be even for {strategy}, got {pop_size}")
    if learning_rate is not None:
        learning_rate = validation.positive_float("learning_rate", learning_rate)
    config = dict(pop_size=pop_size, max_generations=max_generations, sigma0=sigma0,
                  learning_rate=learning_rate,
                  polish_generations=polish_generations)  # make_search adds solved_first
    core = evosax_optimizer(strategy, pop_size, num_dims, learning_rate)
    return make_search(strategy, config, core, num_dims, pop_size, max_generations, sigma0,
                       polish_generations, solved_first)
