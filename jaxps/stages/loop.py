"""The plan of one task as ONE loop with ONE rollout call: a state machine over steps.

The stages' steps (``jaxps.stages.steps``) are laid out in plan order, 0 … n−1. A task's
loop keeps the index p of the step it is at and, per generation,

    thetas (P_max, F), tau = ask_p(mem_p)          step p's rows, NaN-padded to P_max
    reward = R(thetas; tau)                       the only call of the task's rollout
    mem_p, done = tell_p(mem_p, thetas, reward)

and between generations ``settle`` finishes a step that is done and starts the next ones
until one is due (or p = n): a step that is not due costs no generation. Where the
learner asks (``Task.one_call_site``), the held-out rollouts of the task before
(``HeldOut``: M rows, each on its own task) ride in the PS check's generation, rows
1 … M of the same call, so that a chunk of tasks holds one copy of the rollout, not two.
Under ``vmap`` every learner moves through the plan at its own pace, the loop runs until
the last learner has finished, and a learner that has finished asks NaN rows, which a simulator
behind a host callback does not roll out (``jaxps.tasks.callback.host_map``). However
many stages a plan has, the compiled program holds one copy of the task's rollout (XLA
compiles MJX's step once per call site), and on a GPU one call per generation serves
every learner at every stage.

A step's functions see what they would see if the steps ran one after the other, with
the same keys: counts and results are those of the stages run in order (up to float
rounding, which differs between any two compiled programs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps.stages.steps import Step
from jaxps.tasks.base import RolloutInfo

# (the Job and the TaskContext of ``jaxps.stages.base``, which builds on this module)
Job = TaskContext = Any


class Entry(NamedTuple):
    """One step of the loop with what its functions get."""

    step: Step
    key: jax.Array  # the key its start draws from
    state: Any  # its stage's state across tasks (None: stateless)
    position: int  # its stage's position (``TaskContext.position``)
    chained: bool  # its start gets the previous entry's mem (same stage); else None


class HeldOut(NamedTuple):
    """Rows that ride in the PS check's generation: θ_m on τ_m (the held-out evaluation
    of the previous task's PS; rows of NaN are not rolled out by a host simulator)."""

    thetas: jax.Array  # (M, F)
    taus: jax.Array  # (M, E)


class Ran(NamedTuple):
    """What ``run_steps`` returns."""

    job: Any  # the Job after the last step
    spent: jax.Array  # (n,) int32, rollouts per entry
    r_ps: jax.Array  # () the PS check's reward (``ctx.r_ps`` without a PS check)
    mems: tuple  # every step's mem as it finished
    held_out: Any  # RolloutInfo (M,) of the ``HeldOut`` rows (None without them)


class _Carry(NamedTuple):
    p: jax.Array  # () int32, the step at hand (n: all done)
    started: jax.Array  # () bool, step p has started
    active: jax.Array  # () bool, step p asks rows this generation
    job: Any  # the Job
    r_ps: jax.Array  # () the PS check's reward (``TaskContext.r_ps``)
    mems: tuple  # every step's mem
    spent: jax.Array  # (n,) int32, rollouts per step
    held: Any  # RolloutInfo (M,) of the held-out rows (None without them)


def run_steps(entries: Sequence[Entry], job: Job, ctx: TaskContext,
              ps_check: bool = False, held_out: HeldOut | None = None,
              held_out_only=False) -> Ran:
    """Run ``entries`` in order on one task (see the module doc).

    Args:
        entries: the steps; job: the job before the first; ctx: the task's context.
        ps_check: entry 0 is the PS check: after it, ``ctx.r_ps`` is its job's reward.
        held_out: rows rolled out in entry 0's first generation, after its own (needs
            ``ps_check``); the call is then one rollout per row, each on its own τ.
        held_out_only: () bool, roll out the held-out rows alone: entry 0's own rows are not
            rolled out (NaN) and no step after it is due (how a chunk rolls out the
            held-out rows of its last task).

    Returns: ``Ran`` (job, spent, r_ps, mems, held_out).
    """
    n = len(entries)
    task = ctx.parts.task
    if held_out is not None and not ps_check:
        raise ValueError("run_steps: held-out rows ride in the PS check's generation")
    first_rows = entries[0].step.rows
    m = 0 if held_out is None else held_out.thetas.shape[0]
    width = max(max(e.step.rows for e in entries), first_rows + m)
    later_due = ~jnp.asarray(held_out_only, bool)  # steps after entry 0 may be due

    def context(c: _Carry, i: int) -> TaskContext:
        return ctx._replace(r_ps=c.r_ps, position=entries[i].position)

    def start(c: _Carry, i: int, after=None):
        e = entries[i]
        prev = c.mems[i - 1] if e.chained else None
        job, ctx_i, state, prev = tie(i, (c.job, context(c, i), e.state, prev), after)
        mem, due = e.step.start(e.key, job, ctx_i, state, prev)
        return _like(mem, c.mems[i]), jnp.asarray(due, bool)

    def tie(i: int, x, after):
        """``x`` for step i's function: after ``after`` where step i calls LAPACK."""
        return _after(x, after) if lapack[i] else x

    def last(i: int, out, after):
        """What the next LAPACK-calling step waits for."""
        return out if lapack[i] else after

    def move(c: _Carry) -> _Carry:
        """Step p finishes (if it has started) or starts: every step's functions are
        computed and each learner keeps those of its own step (no branch: under vmap a
        switch would select among copies of the whole carry)."""
        mems, job, due, spent, r_ps = list(c.mems), c.job, jnp.bool_(False), c.spent, c.r_ps
        after = None
        for i, e in enumerate(entries):
            here = c.p == i
            mem, due_i = start(c, i, after)
            mems[i] = _where(here & ~c.started, mem, c.mems[i])
            due = jnp.where(here, due_i & (later_due if i else True), due)
            after = last(i, mem, after)
            done_job, rollouts = e.step.finish(tie(i, c.mems[i], after), c.job,
                                               context(c, i))
            after = last(i, done_job, after)
            finishing = here & c.started
            job = _where(finishing, _like(done_job, c.job), job)
            spent = spent.at[i].set(jnp.where(finishing, rollouts, spent[i]))
            if ps_check and i == 0:
                r_ps = jnp.where(finishing, done_job.reward, r_ps).astype(c.r_ps.dtype)
        return c._replace(p=c.p + c.started, started=~c.started, active=~c.started & due,
                          job=job, r_ps=r_ps, mems=tuple(mems), spent=spent)

    def settle(c: _Carry) -> _Carry:
        """Finish what is done and start the next steps until one is due (or p = n)."""
        return jax.lax.while_loop(lambda c: (c.p < n) & ~c.active, move, c)

    def generation(c: _Carry) -> _Carry:
        """Every learner's rows in one rollout call; the step at hand learns its rewards."""
        mems = list(c.mems)
        thetas = jnp.full((width, ctx.theta_ps.shape[-1]), jnp.nan, ctx.theta_ps.dtype)
        tau, asking, after = ctx.tau, [], None
        for i, e in enumerate(entries):
            here = c.active & (c.p == i)
            mem, rows, tau_i = e.step.ask(tie(i, c.mems[i], after), c.job, context(c, i))
            after = last(i, mem, after)
            mems[i] = _where(here, _like(mem, c.mems[i]), c.mems[i])
            thetas = jnp.where(here, _pad(rows.astype(thetas.dtype), width), thetas)
            tau = jnp.where(here, jnp.asarray(tau_i, tau.dtype), tau)
            asking.append(here)
        reward, held = rollouts(c, thetas, tau)
        reward = reward.astype(c.job.reward.dtype)
        done, after = jnp.bool_(True), None
        for i, e in enumerate(entries):
            rows = e.step.rows
            mem, done_i = e.step.tell(tie(i, mems[i], after), c.job, context(c, i),
                                      thetas[:rows], reward[:rows])
            after = last(i, mem, after)
            mems[i] = _where(asking[i], _like(mem, mems[i]), mems[i])
            done = jnp.where(asking[i], done_i, done)
        return settle(c._replace(mems=tuple(mems), active=c.active & ~done, held=held))

    def rollouts(c: _Carry, thetas, tau):
        """(rewards (width,), held-out RolloutInfo): ONE call of the task's rollout; with
        held-out rows, one rollout per row on its own τ, rows first_rows … + M the held-out
        ones in the PS check's generation."""
        if held_out is None:
            return task.rollout_reward(thetas, tau)[0], None
        now = c.active & (c.p == 0)
        own = jnp.where(now & held_out_only, jnp.nan, thetas[:first_rows])
        thetas = thetas.at[:first_rows].set(own)
        rows = slice(first_rows, first_rows + m)
        thetas = thetas.at[rows].set(jnp.where(now, held_out.thetas.astype(thetas.dtype),
                                               thetas[rows]))
        taus = jnp.broadcast_to(tau, (width, tau.shape[-1]))
        taus = taus.at[rows].set(jnp.where(now, held_out.taus.astype(tau.dtype), taus[rows]))
        reward, info = jax.vmap(lambda th, t: task.rollout_reward(th[None], t))(thetas, taus)
        info = jax.tree.map(lambda x: x[rows, 0], info)
        return reward[:, 0], _where(now, _like(info, c.held), c.held)

    job = _widened(job)
    first = _Carry(jnp.int32(0), jnp.bool_(False), jnp.bool_(False), job,
                   jnp.asarray(ctx.r_ps, job.reward.dtype), _placeholders(entries, job, ctx),
                   jnp.zeros((n,), jnp.int32), _no_rollouts(m, job) if m else None)
    lapack = [_calls_lapack(e, first.mems[i], first.mems[i - 1] if e.chained else None, job,
                            context(first, i)) for i, e in enumerate(entries)]
    mem, due = start(first, 0)  # entry 0 starts here, so that settle is compiled once
    first = first._replace(started=jnp.bool_(True), active=due, mems=_put(first.mems, 0, mem))
    if width == 0:  # steps without rollouts: settle alone
        return _finish(settle(first))
    return _finish(jax.lax.while_loop(lambda c: c.p < n, generation, first))


def _finish(c: _Carry) -> Ran:
    return Ran(c.job, c.spent, c.r_ps, c.mems, c.held)


def _no_rollouts(m: int, job) -> RolloutInfo:
    """The RolloutInfo of M held-out rows before the PS check's generation: error +inf (in
    the job's float, the widest of the run), no success."""
    return RolloutInfo(jnp.full((m,), jnp.inf, job.reward.dtype), jnp.zeros((m,), bool))


# Linear algebra that XLA's CPU runtime runs as LAPACK kernels, which split a batch over
# its thread pool and wait for the parts
LAPACK = frozenset({"eigh", "cholesky", "lu", "qr", "svd", "eig", "schur", "hessenberg",
                    "tridiagonal", "tridiagonal_solve", "householder_product",
                    "triangular_solve"})


def _calls_lapack(e: Entry, mem, prev, job, ctx) -> bool:
    """Whether any of the step's four functions calls one of ``LAPACK`` (traced on
    abstract values; every nested jaxpr searched)."""
    step = e.step
    rows = jnp.zeros((step.rows, job.theta.shape[-1]), job.theta.dtype)
    reward = jnp.zeros((step.rows,), job.reward.dtype)
    fns = (lambda: step.start(e.key, job, ctx, e.state, prev), lambda: step.ask(mem, job, ctx),
           lambda: step.tell(mem, job, ctx, rows, reward),
           lambda: step.finish(mem, job, ctx))
    return any(_names(jax.make_jaxpr(fn)().jaxpr) & LAPACK for fn in fns)


def _names(jaxpr) -> set:
    """The primitives of a jaxpr and of every jaxpr nested in its equations."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (list, tuple)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    names |= _names(inner)
    return names


def _after(x, before):
    """``x`` unchanged, but computed only once ``before`` is (None: at once).

    The loop computes every step's functions; with nothing between them XLA's CPU runtime
    runs independent ones side by side, and two batched LAPACK kernels (CMA-ES's ``eigh``
    under ``vmap``) side by side can each hold a worker of its thread pool while waiting
    for the other's work (a deadlock on 2 cores). So the functions of the steps that call
    LAPACK (``_calls_lapack``) run one after another: a float leaf of ``x`` gets a select
    on ``before`` that XLA cannot fold away (s ≠ s, with s the count of finite values
    among the first entries of ``before``'s float leaves, is never true). The runtime
    orders work by the buffers it reads: the first entry of a leaf that a LAPACK call
    computed is read only once that call has run (CMA-ES's eigenvalues and eigenvectors
    are leaves of its state), in one small reduction for all leaves (one per leaf gives
    reaching-elm's chunk 3.6 × the HLO, benchmarks/README.md). The reaching-elm chunk
    that deadlocks without ordering finishes with it (tests/test_loop.py).
    """
    if before is None:
        return x
    firsts = [leaf.ravel()[:1].astype(jnp.float32) for leaf in jax.tree.leaves(before)
              if _floating(leaf)]
    if not firsts:
        return x
    s = jnp.isfinite(jnp.concatenate(firsts)).sum().astype(jnp.float32)
    never = s != s
    return jax.tree.map(lambda a: jnp.where(never, jnp.nan, a) if _floating(a) else a, x)


def _floating(leaf) -> bool:
    """An array of floats (not a function, a key or an integer array)."""
    return isinstance(leaf, jax.Array | np.ndarray) and jnp.issubdtype(leaf.dtype, jnp.inexact)


def _where(cond, new, old):
    """``new`` where ``cond`` (() bool), else ``old``, leaf by leaf."""
    return jax.tree.map(lambda a, b: jnp.where(cond, a, b), new, old)


def steps_run(steps: Callable) -> Callable:
    """A stage's ``run`` (key, job, ctx, state) -> (job, rollouts) from its ``steps``
    (parts -> tuple of Step): its steps alone in the loop, one rollout call."""

    def run(key, job, ctx, state):
        entries = [Entry(step, key, state, ctx.position, i > 0)
                   for i, step in enumerate(steps(ctx.parts))]
        if not entries:
            return job, jnp.int32(0)
        ran = run_steps(entries, job, ctx)
        return ran.job, ran.spent.sum()

    return run


def _put(mems: tuple, i: int, mem) -> tuple:
    """``mems`` with entry i replaced by ``mem`` (cast to the dtypes of the one it
    replaces: the loop's carry keeps its types)."""
    return (*mems[:i], _like(mem, mems[i]), *mems[i + 1:])


def _like(new, old):
    """``new`` with the (strong) dtypes of ``old``, leaf by leaf (keys as they are)."""

    def cast(a, b):
        if jax.dtypes.issubdtype(jnp.result_type(b), jax.dtypes.prng_key):
            return a
        return jnp.asarray(a, jnp.result_type(b))

    return jax.tree.map(cast, new, old)


def _widened(job):
    """The job with its floats in the widest float of the run (float64 under
    ``jax.enable_x64``, as a search's θ* is there) and strong dtypes: the loop's carry
    keeps them."""
    wide = jax.dtypes.canonicalize_dtype(jnp.float64)

    def widen(x):
        dtype = jnp.result_type(x)
        return jnp.asarray(x, jnp.promote_types(dtype, wide)
                           if jnp.issubdtype(dtype, jnp.floating) else dtype)

    return jax.tree.map(widen, job)


def _pad(thetas, width: int):
    """(P, F) -> (width, F), the rows below P NaN (not rolled out)."""
    extra = width - thetas.shape[0]
    return thetas if extra == 0 else jnp.concatenate(
        [thetas, jnp.full((extra, thetas.shape[1]), jnp.nan, thetas.dtype)])


def _placeholders(entries: Sequence[Entry], job: Job, ctx: TaskContext) -> tuple:
    """Zeros of every step's mem structure, for the loop's carry (each mem is set by its
    step's start before it is read)."""
    mems = []
    for e in entries:
        prev = mems[-1] if e.chained else None
        shape = jax.eval_shape(
            lambda e=e, prev=prev: e.step.start(e.key, job, ctx, e.state, prev)[0])
        mems.append(jax.tree.map(_zeros, shape))
    return tuple(mems)


def _zeros(s: jax.ShapeDtypeStruct):
    """An array of zeros (a key of zeros) of the shape and dtype ``s``."""
    if jax.dtypes.issubdtype(s.dtype, jax.dtypes.prng_key):
        data = jax.random.key_data(jax.random.key(0))
        return jax.random.wrap_key_data(jnp.zeros(s.shape + data.shape, data.dtype))
    return jnp.zeros(s.shape, s.dtype)
