"""The reference, CMA-ES from home on the learners' tasks: what it searches on, its keys
in chunks, its program compiled beside the learners, and its cache file checked against
what a search can produce."""

import dataclasses
import threading

import _tiny_cli  # (registers the task "slow-arm")
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS

from jaxps import io, make_batch, make_params, run_scratch
from jaxps.app import presets, workflow
from jaxps.app.reference import InBackground
from jaxps.learner import scratch
from jaxps.runner import compile_scratch_tasks, concat_tasks, run_scratch_tasks

N_SEEDS = 2


@pytest.fixture(scope="module")
def batch():
    return make_batch(LEARNER, 0, N_SEEDS, make_params(LEARNER, alpha=1e-3, ridge=1e-4,
                                                        sigma0=0.1))


def _unregularized(learner, key, taus, params):
    """The reference written out: CMA-ES from home on R alone, its home rollout counted."""
    task, search = learner.task, learner.search
    home = task.theta_home

    def one(k, tau):
        def objective(thetas):
            reward = task.rollout_reward(thetas, tau)[0]
            return reward, reward

        r_home = task.rollout_reward(home[None], tau)[0][0]
        result = search.run(k, objective, home, params.search, params.reward_threshold,
                            (r_home, r_home))
        return result._replace(n_rollouts=result.n_rollouts + 1)

    return jax.vmap(one)(jax.random.split(key, taus.shape[0]), taus)


def test_the_reference_searches_on_the_task_reward_alone_whatever_the_alpha(key):
    """The learners' α does not reach the reference: at α = 0.5 it equals a search on R
    alone, written out here, rollout for rollout (home's start included; θ* up to float
    rounding: the two are different compiled programs)."""
    taus = LEARNER.task.sample_train(key, 3)
    strong = PARAMS._replace(alpha=jnp.float32(0.5))
    got = jax.jit(lambda k: scratch(LEARNER, k, taus, strong))(key)
    want = jax.jit(lambda k: _unregularized(LEARNER, k, taus, strong))(key)
    np.testing.assert_array_equal(got.n_rollouts, want.n_rollouts)
    np.testing.assert_allclose(got.theta, want.theta, rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(got.n_rollouts) == np.asarray(got.n_generations) * 6 + 1)


def test_the_chunked_reference_equals_the_reference_in_one_call(batch):
    """Task i of a seed draws the same key in chunks as in one call (a chunk reusing the
    first chunk's keys differs here)."""
    whole = run_scratch(LEARNER, batch, 1, seed=0)
    parts = [run_scratch_tasks(LEARNER, batch, 1, 0, a, a + 2) for a in (0, 2, 4)]
    chunked = concat_tasks(parts)
    np.testing.assert_array_equal(chunked.n_rollouts, whole.n_rollouts)
    np.testing.assert_array_equal(chunked.theta, whole.theta)
    assert len({tuple(p.n_rollouts.ravel()) for p in parts}) > 1  # the chunks differ


def _compiles_during(fn) -> int:
    """How many compile events JAX reports on this thread (a lowering, an XLA compile, a
    compilation cache request) while ``fn()`` runs. A compile that another thread
    finishes meanwhile is not counted: JAX calls its listeners on the thread that
    compiles."""
    seen, caller = [], threading.get_ident()

    def listen(name, *args, **kwargs):
        if "compil" in name and threading.get_ident() == caller:
            seen.append(name)

    jax.monitoring.register_event_listener(listen)
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        fn()
    finally:
        jax.monitoring.unregister_event_listener(listen)
        jax.monitoring.unregister_event_duration_listener(listen)
    return len(seen)


def test_a_reference_compiled_ahead_in_a_thread_runs_without_compiling(batch):
    """``compile_scratch_tasks`` in a thread (as ``jaxps run`` does beside the learners)
    compiles the program of a chunk: the chunk's run then compiles nothing."""
    compiling = InBackground(lambda: compile_scratch_tasks(LEARNER, batch, 1, 0, 3), "t")
    compiling.wait()
    assert _compiles_during(lambda: run_scratch_tasks(LEARNER, batch, 1, 0, 0, 3)) == 0
    assert _compiles_during(lambda: run_scratch_tasks(LEARNER, batch, 1, 0, 0, 1)) > 0


@pytest.mark.parametrize("n_candidates", [1, 2])
def test_jaxps_run_s_reference_finds_its_program_compiled(tmp_path, monkeypatch, n_candidates):
    """``jaxps run`` builds the reference's learner and compiles its program in a thread
    while the learners run (where they choose among candidates, the first ones stand in
    for the tasks chosen: the shapes are the same): the reference then compiles nothing
    itself, and its results are those of a reference run after the learners. Here the
    thread starts building only once the reference has begun (a slow machine's worst
    case): the reference waits for it."""
    tiny = _tiny_cli.TINY
    monkeypatch.setitem(presets.EXPERIMENTS, "tiny-reference", dataclasses.replace(
        tiny, name="tiny-reference", reference_chunk=6, alphas=(1e-3,),
        config=tiny.config._replace(n_candidates=n_candidates)))
    reference, build, compiles = workflow._Run.reference, presets.Experiment.reference_learner, []
    reference_began = threading.Event()

    def late(exp):
        assert reference_began.wait(timeout=600)
        return build(exp)

    def counted(run, *args):
        result = []
        reference_began.set()
        compiles.append(_compiles_during(lambda: result.append(reference(run, *args))))
        return result[0]

    monkeypatch.setattr(presets.Experiment, "reference_learner", late)
    monkeypatch.setattr(workflow._Run, "reference", counted)
    summary = workflow.run_experiment("tiny-reference", out_dir=tmp_path / "a", progress=False)
    assert compiles == [0]
    monkeypatch.setattr(workflow._Run, "reference_in_background", lambda *args: None)
    after = workflow.run_experiment("tiny-reference", out_dir=tmp_path / "b", progress=False)
    assert compiles[1] > 0  # (without the thread, the reference compiles its program)
    a, b = (np.load(tmp_path / x / "reference.npz") for x in "ab")
    assert sorted(a.files) == sorted(b.files) and "result_n_rollouts" in a.files
    for name in a.files:
        np.testing.assert_array_equal(a[name], b[name])
    assert summary["conditions"] == after["conditions"]
    # the background's seconds, and the reference's wait for them (all of the compile here)
    assert 0 < summary["scratch_waited_s"] <= summary["scratch_wall_s"]
    assert summary["scratch_compile_s"] > 0
    assert after["scratch_compile_s"] is None and after["scratch_waited_s"] is None


def test_what_the_background_raises_is_raised_by_wait():
    def fail():
        raise ValueError("no such chunk")

    in_background = InBackground(fail, "t")
    in_background.join()  # joins, raises nothing
    with pytest.raises(ValueError, match="no such chunk"):
        in_background.wait()


def _tampered(tmp_path, batch, **changes):
    result = run_scratch_tasks(LEARNER, batch, 1, 0, 0, 2)
    fields = {f: np.array(v) for f, v in result._asdict().items()}
    for name, change in changes.items():
        fields[name] = change(fields[name])
    path = tmp_path / "reference.npz"
    io.save_reference(path, 2, type(result)(**fields), {"id": 1})
    return path


@pytest.mark.parametrize("field,change,needle", [
    ("n_rollouts", lambda v: v * 0 - 1000, "n_rollouts are not non-negative integers"),
    ("n_rollouts", lambda v: v.astype(np.float32), "n_rollouts are not non-negative"),
    ("reward", lambda v: v * np.nan, "reward are NaN"),
    ("theta", lambda v: v + np.inf, "theta are not finite"),
    ("n_generations", lambda v: v + 10_000, "n_rollouts are fewer than its generations"),
])
def test_a_reference_file_is_checked_against_what_a_search_makes(tmp_path, batch, field,
                                                                 change, needle):
    path = _tampered(tmp_path, batch, **{field: change})
    with pytest.raises(ValueError, match=needle):
        io.load_reference(path, {"id": 1}, 6)


def test_an_intact_reference_file_loads_as_written(tmp_path, batch):
    path = _tampered(tmp_path, batch)
    done, fields = io.load_reference(path, {"id": 1}, 6)
    assert done == 2 and fields["n_rollouts"].shape == (N_SEEDS, 2)
    assert io.load_reference(path, {"id": 2}, 6) is None  # another reference's: not used
