"""The reference of ``jaxps run``: the thesis's search from home (CMA-ES) on the tasks the
learners trained on, with its own σ₀, run in chunks of tasks, its program compiled in a
thread while the learners run, its results cached under an identity that hashes its
inputs (``OUT/reference.npz``)."""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps.app.presets import Experiment
from jaxps.learner import part_spec
from jaxps.runner import compile_scratch_tasks, run_scratch_tasks, tile_params
from jaxps.search import SearchResult


def reference_params(reference, exp: Experiment, params):
    """``params`` (the learners', from ``make_batch``: fields (S·C,), C = the experiment's
    alphas) with the search params ``reference`` gets from the experiment
    (``Experiment.learner_params``), tiled as ``make_batch`` tiles them: the reference
    searches with its own σ₀ (the reference search's, i.e. the task's), not with one the
    learners' search sets."""
    n_seeds = params.alpha.shape[0] // len(exp.alphas)
    return params._replace(search=tile_params(exp.learner_params(reference).search, n_seeds))


def reference_parts(exp: Experiment, batch, learner=None):
    """(the reference's learner, ``batch`` with its params): the thesis's search from home
    with the reference search's own σ₀; ``learner``: ``exp.reference_learner()`` built
    before (its compiled programs are reused), else built here."""
    reference = exp.reference_learner() if learner is None else learner
    return reference, batch._replace(params=reference_params(reference, exp, batch.params))


class Reference(NamedTuple):
    """How ``jaxps run`` gets its reference, in chunks of tasks.

    Attributes:
        run: ``run(start, stop)``: the reference on the tasks [start, stop) of every seed,
            a NamedTuple of NumPy arrays with fields (S, stop - start, ...), among them
            ``n_rollouts`` and ``solved`` (per task).
        identity: JSON data, equal for equal results: a run reuses ``OUT/reference.npz``
            where its identity is this one.
        result_type: the NamedTuple ``run`` returns (to rebuild a cached result).
        compile: ``compile()``: compiles the program ``run`` runs for a chunk (``run``'s
            first call finds it compiled), e.g. in a thread while the learners run.
    """

    run: Callable[[int, int], Any]
    identity: dict
    result_type: type
    compile: Callable[[], None]


def make_reference(exp: Experiment, batch, seed: int, chunk: int, learner=None) -> Reference:
    """The thesis's search from home on the batch's tasks (``reference_parts``, with
    ``learner``), in chunks of ``chunk`` tasks (``run_scratch_tasks``); its identity hashes
    the tasks and the search's params and names the task, the search, the seed and the
    chunk."""
    reference, ref_batch = reference_parts(exp, batch, learner)
    n_conditions = len(exp.alphas)

    def run(start: int, stop: int):
        return run_scratch_tasks(reference, ref_batch, n_conditions, seed, start, stop)

    def compile():
        compile_scratch_tasks(reference, ref_batch, n_conditions, seed, chunk)

    per_seed = jax.tree.map(lambda x: np.asarray(x)[::n_conditions],
                            (ref_batch.taus, ref_batch.params))
    identity = {"task": {"name": reference.task.name, **reference.task.config},
                "search": part_spec(reference.search), "seed": int(seed), "chunk": int(chunk),
                "inputs_sha256": _digest(per_seed)}
    return Reference(run, json.loads(json.dumps(identity)), SearchResult, compile)


class InBackground:
    """``fn()`` in a daemon thread, started at once; ``wait()`` joins it and returns what
    ``fn`` returned or raises what it raised; ``seconds``: how long ``fn`` ran (None until
    it has returned or raised)."""

    def __init__(self, fn: Callable[[], Any], name: str):
        self._result = self._error = self.seconds = None

        def target():
            t0 = time.perf_counter()
            try:
                self._result = fn()
            except BaseException as err:  # raised by wait(), in the caller's thread
                self._error = err
            self.seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def join(self) -> None:
        self._thread.join()

    def wait(self) -> Any:
        self.join()
        if self._error is not None:
            raise self._error
        return self._result


def trained_on(batch, history):
    """The batch with the tasks its learners trained on: a learner that chooses among K
    candidates (``LearnerConfig.n_candidates``) trained on ``history.tau``, so the
    reference runs on those."""
    if batch.taus.ndim == 3:
        return batch
    return batch._replace(taus=jnp.asarray(history.tau))


def _digest(tree) -> str:
    """SHA-256 over the shapes, dtypes and bytes of a pytree's arrays."""
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        leaf = np.ascontiguousarray(leaf)
        digest.update(f"{leaf.shape}{leaf.dtype}".encode())
        digest.update(leaf.tobytes())
    return digest.hexdigest()
