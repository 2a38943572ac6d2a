"""A stage's rollouts as steps: ask for rows, get their rewards, until done.

A stage that rolls out the task writes what it does as a tuple of ``Step`` s (its
``steps(parts)``), so that the plan's loop (``jaxps.stages.loop``) can roll out every
learner's rows, whatever step each learner is at, in ONE call of the task's rollout per
generation: one call site in the compiled program however many stages the plan has. A
step is four pure functions over a memory of its own (``mem``, any pytree):

    mem, due = start(key, job, ctx, state, prev)      prev: the stage's previous step's mem
    while due and not done:                              (None for its first step)
        mem, thetas (P, F), tau (E,) = ask(mem, job, ctx)
        reward (P,) = R(thetas; tau)                     the loop's one rollout call
        mem, done = tell(mem, job, ctx, thetas, reward)
    job, rollouts = finish(mem, job, ctx)                also where the step was not due

``rows`` is P, the rows ``ask`` returns. Two makers cover the stages here: ``rollout_step``
(one θ, once: a start candidate, a check) and ``search_step`` (a ``Search``, one
generation per ask-tell, over θ or a space lifted to θ). None of the four functions may
call the rollout itself: under ``vmap`` the loop computes every step's functions for
every learner and keeps each learner's own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxps.search import Search, SearchCarry, SearchParams
from jaxps.search.base import search_result, searching


class Step(NamedTuple):
    """One rollout loop of a stage (see the module doc)."""

    start: Callable[..., tuple[Any, jax.Array]]
    ask: Callable[..., tuple[Any, jax.Array, jax.Array]]
    tell: Callable[..., tuple[Any, jax.Array]]
    finish: Callable[..., tuple[Any, jax.Array]]
    rows: int


class _Once(NamedTuple):
    """The memory of a ``rollout_step``."""

    aux: Any
    theta: jax.Array  # (F,)
    tau: jax.Array  # (E,)
    due: jax.Array  # () bool
    reward: jax.Array  # () its task reward, NaN until rolled out (and where not due)


def rollout_step(prepare: Callable, finish: Callable) -> Step:
    """One rollout of one θ where it is due.

    Args:
        prepare: (key, job, ctx, state, prev) -> (aux, θ (F,), τ (E,), due () bool).
        finish: (aux, reward (), due, job, ctx) -> (job, rollouts () int32); the reward is
            NaN where the step was not due.
    """

    def start(key, job, ctx, state, prev):
        aux, theta, tau, due = prepare(key, job, ctx, state, prev)
        reward = jnp.full((), jnp.nan, job.reward.dtype)
        return _Once(aux, theta, jnp.asarray(tau, ctx.tau.dtype), jnp.asarray(due), reward), due

    def ask(mem: _Once, job, ctx):
        return mem, mem.theta[None], mem.tau

    def tell(mem: _Once, job, ctx, thetas, reward):
        return mem._replace(reward=reward[0].astype(mem.reward.dtype)), jnp.bool_(True)

    def end(mem: _Once, job, ctx):
        return finish(mem.aux, mem.reward, mem.due, job, ctx)

    return Step(start, ask, tell, end, 1)


def no_rollout_step(update: Callable) -> Step:
    """A step that only changes the job: ``update(key, job, ctx, state) -> job``."""

    def start(key, job, ctx, state, prev):
        return update(key, job, ctx, state), jnp.bool_(False)

    def ask(mem, job, ctx):  # never due: traced, never asked
        return mem, jnp.zeros((0, job.theta.shape[-1]), job.theta.dtype), ctx.tau

    def tell(mem, job, ctx, thetas, reward):
        return mem, jnp.bool_(True)

    return Step(start, ask, tell, lambda mem, job, ctx: (mem, jnp.int32(0)), 0)


class SearchSetup(NamedTuple):
    """Where a ``search_step``'s search starts, and the objective it maximizes:

    R_α(θ) = R(θ; τ) − α‖θ − anchor‖,  θ = lift(z) for the candidates z of the search.
    """

    key: jax.Array
    mean: jax.Array  # (D,) the search's initial mean (in its own space)
    params: SearchParams
    threshold: jax.Array  # () stop once the best's task reward reaches it
    start: tuple  # (objective (), task reward ()) of the mean, the initial best
    skip: jax.Array  # () bool, no search (0 generations, 0 rollouts)
    anchor: jax.Array  # (F,)
    alpha: jax.Array  # ()
    tau: jax.Array  # (E,) the task the candidates are rolled out for


class _Searching(NamedTuple):
    """The memory of a ``search_step``."""

    carry: SearchCarry
    z: jax.Array  # (N, D) the candidates asked, in the search's space
    setup: SearchSetup
    aux: Any


def search_step(search: Search, setup: Callable, finish: Callable,
                lift: Callable | None = None, stop: Callable | None = None) -> Step:
    """A search, one generation per ask-tell, where it is due.

    Args:
        search: the Search (its space: D dimensions).
        setup: (key, job, ctx, state, prev) -> (SearchSetup, aux).
        finish: (SearchResult, aux, job, ctx) -> (job, rollouts () int32); its θ is in
            the search's space (``lift`` it).
        lift: (z (N, D), aux, ctx) -> θ (N, F) (None: the search is over θ itself).
        stop: (SearchCarry, aux, ctx) -> () bool, the caller's stop after a generation
            (checked before the first too, as ``run_search`` does).
    """
    lift = (lambda z, aux, ctx: z) if lift is None else lift

    def going(mem: _Searching, ctx):
        return searching(mem.carry, search.max_generations,
                         None if stop is None else (lambda c: stop(c, mem.aux, ctx)))

    def start(key, job, ctx, state, prev):
        s, aux = setup(key, job, ctx, state, prev)
        carry = search.init(s.key, s.mean, s.params, s.start, s.skip)
        asked = jax.eval_shape(search.ask, carry, s.params)[1]
        mem = _Searching(carry, jnp.zeros(asked.shape, asked.dtype), s, aux)
        return mem, going(mem, ctx)

    def ask(mem: _Searching, job, ctx):
        carry, z = search.ask(mem.carry, mem.setup.params)
        return mem._replace(carry=carry, z=z), lift(z, mem.aux, ctx), mem.setup.tau

    def tell(mem: _Searching, job, ctx, thetas, reward):
        s = mem.setup
        objective = reward - s.alpha * jnp.linalg.norm(thetas - s.anchor, axis=-1)
        carry = search.tell(mem.carry, mem.z, objective, reward, s.params, s.threshold)
        mem = mem._replace(carry=carry)
        return mem, ~going(mem, ctx)

    def end(mem: _Searching, job, ctx):
        return finish(search_result(mem.carry, search.pop_size, mem.setup.threshold),
                      mem.aux, job, ctx)

    return Step(start, ask, tell, end, search.pop_size)
