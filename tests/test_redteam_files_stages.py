"""Red team, part two: files loaded into what they are not of, a user's stage that breaks
the protocol, entry points handed what nothing sensible follows from, CLI messages that
named the wrong thing. Every case is one call that must raise one specific exception
whose message names the argument (or the file, the stage, the difference); the near
misses after each group are accepted."""

import argparse
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from _redteam import case, raises
from _tiny import CONFIG, LEARNER, PARAMS, SEARCH, SKILL, TASK

from jaxps import (
    LearnerConfig,
    elm_skill,
    es_search,
    io,
    make_learner,
    make_params,
    make_task,
    pg_search,
    sample_tasks,
    stages,
    suggest_hyperparameters,
    tasks,
)
from jaxps.app import cli, environment, workflow
from jaxps.distributed import _from_environment
from jaxps.runner import Batch, make_batch, run_batch, tile_params
from jaxps.search import make_contextual_cmaes
from jaxps.stages import Stage
from jaxps.tasks.planar_arm import make_planar_arm

STATE = LEARNER.init(jax.random.key(0), PARAMS)
STATES = jax.tree.map(lambda x: jnp.stack([x, x, x]), STATE)  # 3 learners, as vmap makes
TAU = jnp.array([0.5, 0.2])
ARM = dict(n_links=4, tolerance=0.03, target_low=(0.4, 0.1), target_high=(0.6, 0.3))


def learner_with(**kw):
    """The tiny learner with ``kw`` replacing its task, skill, search, plan or config."""
    args = {**dict(task=TASK, skill=SKILL, search=SEARCH, config=CONFIG, plan=None), **kw}
    return make_learner(args["task"], args["skill"], args["search"], plan=args["plan"],
                        config=args["config"])


def arm(**kw):
    return make_planar_arm(**{**ARM, **kw})


def user_task(name="user4x2", **kw):
    """A task of a user's with the tiny arm's sizes, bounds, home and threshold."""
    args = {**dict(task_low=TASK.task_low, task_high=TASK.task_high,
                   theta_home=TASK.theta_home, reward_threshold=TASK.reward_threshold,
                   sigma0=TASK.sigma0, reward=lambda th, ta: -jnp.sum((th[:2] - ta) ** 2)),
            **kw}
    return make_task(name, **args)


# --- files: a skill or checkpoint loads only into what it is of ---
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A skill file of the tiny learner, one of a plan with options, a checkpoint of 2
    learners after 3 tasks, and the batch it belongs to."""
    root = tmp_path_factory.mktemp("redteam2")
    io.save_skill(root / "skill.npz", LEARNER, STATE)
    planned = learner_with(plan=(stages.manifold_search(3), stages.policy_search(20)))
    io.save_skill(root / "planned.npz", planned,
                  planned.init(jax.random.key(0), make_params(planned)))
    batch = Batch(jax.random.split(jax.random.key(0), 2), jnp.zeros((2, 6, 2)),
                  jnp.zeros((2, 4, 2)), tile_params(PARAMS, 2))
    state = jax.vmap(LEARNER.init)(batch.keys, batch.params)
    io.save_checkpoint(root / "checkpoint.npz", LEARNER, 3, state, history_of(state, batch, 3),
                       {"run": "rt2"})
    return root, batch, state


def history_of(state, batch, done, learner=LEARNER):
    record = jax.eval_shape(jax.vmap(learner.step), state, batch.taus[:, 0], batch.eval_taus,
                            batch.params)[1]
    return jax.tree.map(lambda s: np.zeros((s.shape[0], done) + s.shape[1:], s.dtype), record)


def rewrite_header(src, dst, key, edit):
    """Copy an .npz with its JSON header ``key`` changed by ``edit(dict) -> dict``."""
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[key] = np.asarray(json.dumps(edit(json.loads(str(arrays[key])))))
    np.savez(dst, **arrays)


class _Impostor:
    """Within ``with``: the registry's 'planar-arm' builds ``factory``'s task."""

    def __init__(self, factory):
        self.factory = factory

    def __enter__(self):
        tasks.register("planar-arm", self.factory, replace=True)

    def __exit__(self, *exc):
        tasks.register("planar-arm", make_planar_arm, replace=True)


SKILL_INTO = [  # (label, task passed to load_skill, what the message names)
    ("another target box", lambda: arm(target_low=(0.2, 0.1)), "task_low"),
    ("another upper bound", lambda: arm(target_high=(0.6, 0.4)), "task_high"),
    ("another home angle", lambda: arm(home_angle=0.3), "theta_home_sha256"),
    ("another tolerance", lambda: arm(tolerance=0.02), "reward_threshold"),
    ("another sigma0", lambda: arm(sigma0=0.05), "sigma0"),
    ("other link lengths", lambda: arm(link_lengths=(0.3, 0.25, 0.25, 0.2)), "config"),
    ("a user's task of the same sizes", lambda: user_task(), "name"),
    ("a user's task named planar-arm", lambda: user_task("planar-arm"), "config"),
    ("the same but for an outcome", lambda: user_task("planar-arm", config=TASK.config),
     "outcome"),
]


@pytest.mark.parametrize("label,make,names", SKILL_INTO, ids=[c[0] for c in SKILL_INTO])
def test_a_skill_file_loads_only_into_its_own_task(files, label, make, names):
    path = files[0] / "skill.npz"
    message = raises(lambda: io.load_skill(path, task=make()), ValueError,
                     (str(path), "another task", names))
    assert "in the file" in message and "here" in message


IMPOSTORS = [("another box", lambda **kw: make_planar_arm(**{**kw, "target_low": (0.3, 0.1)}),
              "task_low"),
             ("another tolerance", lambda **kw: make_planar_arm(**{**kw, "tolerance": 0.05}),
              "reward_threshold"),
             ("another home", lambda **kw: make_planar_arm(**{**kw, "home_angle": 0.2}),
              "theta_home_sha256")]


@pytest.mark.parametrize("label,factory,names", IMPOSTORS, ids=[c[0] for c in IMPOSTORS])
def test_a_skill_file_refuses_what_a_replaced_registry_builds(files, label, factory, names):
    path = files[0] / "skill.npz"
    with _Impostor(factory):
        raises(lambda: io.load_skill(path), ValueError,
               (str(path), "another task", "the registry now builds as 'planar-arm'", names))
    assert io.load_skill(path)[0].task.task_low.tolist() == TASK.task_low.tolist()


PLANS = [  # the file's plan: manifold_search(3), policy_search(20)
    ("another give_up_window", (stages.manifold_search(3), stages.policy_search(30)),
     ("'search'", "give_up_window", "20 in the file, 30 here")),
    ("no give_up_window", (stages.manifold_search(3), stages.policy_search()),
     ("give_up_window", "null here")),
    ("another manifold generations", (stages.manifold_search(4), stages.policy_search(20)),
     ("'manifold'", "generations")),
    ("another manifold sigma", (stages.manifold_search(3, sigma=0.2), stages.policy_search(20)),
     ("'manifold'", "sigma")),
    ("a stage more", (stages.home_start(), stages.manifold_search(3), stages.policy_search(20)),
     ("plan", "home")),
    ("the stages swapped", (stages.policy_search(20), stages.manifold_search(3)),
     ("plan[0]", "name")),
]


@pytest.mark.parametrize("label,plan,names", PLANS, ids=[c[0] for c in PLANS])
def test_a_skill_file_loads_only_with_its_own_plan(files, label, plan, names):
    path = files[0] / "planned.npz"
    raises(lambda: io.load_skill(path, plan=plan), ValueError,
           (str(path), "another plan", *names))


def test_the_same_plan_passed_again_loads(files):
    plan = (stages.manifold_search(3), stages.policy_search(20))
    learner, _, meta = io.load_skill(files[0] / "planned.npz", plan=plan)
    assert learner.plan is not None and meta["plan"][1] == {"name": "search",
                                                            "give_up_window": 20}


def test_a_skill_file_of_the_format_before_identities_is_refused_by_name(files, tmp_path):
    old = tmp_path / "v3.npz"
    rewrite_header(files[0] / "skill.npz", old, "meta", lambda m: {
        **{k: v for k, v in m.items() if k != "task_identity"}, "format": "jaxps-skill-v3"})
    raises(lambda: io.load_skill(old), ValueError, (str(old), "jaxps-skill-v3", "identity"))
    forged = tmp_path / "no-identity.npz"
    rewrite_header(files[0] / "skill.npz", forged, "meta",
                   lambda m: {k: v for k, v in m.items() if k != "task_identity"})
    raises(lambda: io.load_skill(forged), ValueError, (str(forged), "no task identity"))


SAVES = [
    case("save_skill 3 learners' state", ValueError, ("save_skill", "batch of 3"),
         lambda p: io.save_skill(p, LEARNER, STATES)),
    case("save_skill 1 learner in a batch", ValueError, ("batch of 1",),
         lambda p: io.save_skill(p, LEARNER, jax.tree.map(lambda x: x[None], STATE))),
    case("save_skill another learner's state", ValueError, ("does not fit",),
         lambda p: io.save_skill(p, LEARNER, learner_with(skill=elm_skill(TASK, n_hidden=5))
                                 .init(jax.random.key(0), PARAMS))),
    case("save_skill a state partly batched", ValueError, ("does not fit",),
         lambda p: io.save_skill(p, LEARNER, STATE._replace(ps=STATES.ps))),
    case("save_skill a dict", TypeError, "LearnerState",
         lambda p: io.save_skill(p, LEARNER, STATE._asdict())),
    case("save_skill a task for the learner", TypeError, "Learner",
         lambda p: io.save_skill(p, TASK, STATE)),
    case("save_skill extra of an object", TypeError, ("extra", "JSON"),
         lambda p: io.save_skill(p, LEARNER, STATE, extra={"when": object()})),
    case("save_checkpoint one learner's state", ValueError, ("save_checkpoint", "one learner"),
         lambda p: io.save_checkpoint(p, LEARNER, 3, STATE, None, {})),
    case("save_checkpoint history of 2 tasks for 3", ValueError, ("history", "(3, 3, ...)"),
         lambda p: io.save_checkpoint(p, LEARNER, 3, STATES, jax.tree.map(
             lambda x: x[:, :2], history_of(STATES, make_batch(LEARNER, 0, 3, PARAMS), 3)), {})),
    case("save_checkpoint no learner", TypeError, "learner",
         lambda p: io.save_checkpoint(p, 3, 3, STATES, None, {})),
    case("save_checkpoint tasks_done 0", ValueError, "tasks_done",
         lambda p: io.save_checkpoint(p, LEARNER, 0, STATES, None, {})),
]


@pytest.mark.parametrize("call,exc,names", SAVES)
def test_what_is_not_one_learners_state_is_not_saved(tmp_path, call, exc, names):
    raises(lambda: call(tmp_path / "x.npz"), exc, names)
    assert not os.listdir(tmp_path)  # refused before anything is written


@pytest.mark.parametrize("ints", [(np.int64(3), np.int32(4)), (np.int8(3), np.uint16(4))])
def test_numpy_integer_sizes_save_and_load_as_ints(tmp_path, ints):
    learner = learner_with(config=LearnerConfig(*ints))
    io.save_skill(tmp_path / "s.npz", learner, learner.init(jax.random.key(0), PARAMS),
                  extra={"n": np.int64(7), "alpha": np.float32(0.5)})
    loaded, _, meta = io.load_skill(tmp_path / "s.npz")
    sizes = (loaded.config.n_train_tasks, loaded.config.n_eval_tasks)
    assert sizes == (3, 4) and all(type(v) is int for v in sizes)
    assert meta["extra"] == {"n": 7, "alpha": 0.5}


LOAD_ARGUMENTS = [
    case("task 'planar-arm'", TypeError, ("task", "str", "jaxps.tasks.make('planar-arm')"),
         lambda p: io.load_skill(p, task="planar-arm")),
    case("task 5", TypeError, ("task", "int"), lambda p: io.load_skill(p, task=5)),
    case("task a dict", TypeError, "task", lambda p: io.load_skill(p, task={"name": "x"})),
    case("plan one Stage", TypeError, "plan",
         lambda p: io.load_skill(p, plan=stages.policy_search())),
    case("plan of names", TypeError, "plan", lambda p: io.load_skill(p, plan=("search",))),
    case("plan a spec", TypeError, "plan", lambda p: io.load_skill(p, plan={"name": "search"})),
]


@pytest.mark.parametrize("call,exc,names", LOAD_ARGUMENTS)
def test_load_skill_arguments_of_the_wrong_type(files, call, exc, names):
    raises(lambda: call(files[0] / "skill.npz"), exc, names)


CHECKPOINT_INTO = [  # (label, learner, what the message names)
    ("another plan", lambda: learner_with(plan=(stages.home_start(), stages.policy_search())),
     ("plan", "home")),
    ("another stage option", lambda: learner_with(plan=(stages.policy_search(20),)),
     ("give_up_window",)),
    ("another N_H", lambda: learner_with(skill=elm_skill(TASK, n_hidden=5)),
     ("skill.n_hidden", "8 in the file, 5 here")),
    ("another ridge default", lambda: learner_with(skill=elm_skill(TASK, n_hidden=8,
                                                                   ridge=1e-3)), ("ridge",)),
    ("another pop_size", lambda: learner_with(search=es_search(4, pop_size=8, max_generations=40,
                                                               sigma0=0.1)),
     ("search.pop_size",)),
    ("another strategy", lambda: learner_with(search=es_search(4, "snes", pop_size=6,
                                                               max_generations=40, sigma0=0.1)),
     ("search.name",)),
    ("another target box", lambda: learner_with(task=arm(target_high=(0.7, 0.3))),
     ("task.task_high",)),
    ("another held-out count", lambda: learner_with(config=LearnerConfig(6, 5)),
     ("learner_config.n_eval_tasks",)),
]


@pytest.mark.parametrize("label,make,names", CHECKPOINT_INTO, ids=[c[0] for c in CHECKPOINT_INTO])
def test_a_checkpoint_loads_only_into_its_own_learner(files, label, make, names):
    root, batch, _ = files
    path = root / "checkpoint.npz"
    raises(lambda: io.load_checkpoint(path, make(), batch, {"run": "rt2"}), ValueError,
           (str(path), "another learner", *names))


HEADERS = [  # (label, edit of the header, what the message names)
    ("written under x64", lambda h: {**h, "x64": True}, ("x64", "on", "off now")),
    ("x64 missing", lambda h: {k: v for k, v in h.items() if k != "x64"}, ("x64",)),
    ("format v3", lambda h: {**h, "format": "jaxps-checkpoint-v3"},
     ("jaxps-checkpoint-v3", "identity")),
    ("no learner record", lambda h: {k: v for k, v in h.items() if k != "learner"},
     ("learner",)),
    ("a run key more", lambda h: {**h, "meta": {**h["meta"], "note": "x"}},
     ("another run", "note")),
    ("a run key less", lambda h: {**h, "meta": {}}, ("another run", "run")),
]


@pytest.mark.parametrize("label,edit,names", HEADERS, ids=[c[0] for c in HEADERS])
def test_a_checkpoint_header_that_is_not_this_runs_is_named(files, tmp_path, label, edit, names):
    root, batch, _ = files
    bad = tmp_path / "c.npz"
    rewrite_header(root / "checkpoint.npz", bad, "header", edit)
    raises(lambda: io.load_checkpoint(bad, LEARNER, batch, {"run": "rt2"}), ValueError,
           (str(bad), *names))


def test_a_checkpoint_written_under_x64_says_x64_when_resumed_without(tmp_path):
    batch = make_batch(LEARNER, 0, 2, PARAMS)
    with jax.enable_x64(True):
        state = jax.vmap(LEARNER.init)(batch.keys, batch.params)
        io.save_checkpoint(tmp_path / "c.npz", LEARNER, 3, state, history_of(state, batch, 3),
                           {"run": "x"})
        assert io.load_checkpoint(tmp_path / "c.npz", LEARNER, batch, {"run": "x"})[0] == 3
    raises(lambda: io.load_checkpoint(tmp_path / "c.npz", LEARNER, batch, {"run": "x"}),
           ValueError, ("64-bit JAX (x64) on", "JAX_ENABLE_X64"))


def test_the_checkpoints_own_learner_and_run_load_it(files):
    root, batch, state = files
    done, loaded, history = io.load_checkpoint(root / "checkpoint.npz", LEARNER, batch,
                                               {"run": "rt2"})
    assert done == 3 and history.rollouts.shape == (2, 3)
    np.testing.assert_array_equal(loaded.ps.w_out, state.ps.w_out)


def test_resume_names_every_difference_of_the_run_and_no_empty_reason(files, tmp_path):
    """A header with a key the run does not have (or lacks one) names that key; the CLI's
    flag names do not garble a key that holds one (n_seeds)."""
    root, _, _ = files
    (tmp_path / "checkpoint.npz").write_bytes((root / "checkpoint.npz").read_bytes())
    folder = workflow.OutputFolder(tmp_path, resume=True)
    run_id = {"run": "rt2", "n_seeds": 2}
    message = raises(lambda: folder.check_resume(run_id, 6), ValueError,
                     ("is of another run: n_seeds: absent in the file, 2 here",))
    assert ": ;" not in message and "n_--seeds" not in cli._flags(message)
    assert folder.check_resume({"run": "rt2"}, 6) is None  # the same run: resumable


# --- a user's stage: checked when it is made and when the learner is made ---
def returning(out):
    """A stage whose run returns ``out(job)``."""
    return lambda key, job, ctx, state: out(job)


STAGE_FIELDS = [
    case("name 5", TypeError, ("Stage name", "non-empty str", "int"),
         lambda: Stage(5, returning(lambda j: (j, 0)))),
    case("name None", TypeError, "Stage name", lambda: Stage(None, returning(lambda j: (j, 0)))),
    case("name ''", ValueError, "Stage name", lambda: Stage("", returning(lambda j: (j, 0)))),
    case("name bytes", TypeError, "Stage name", lambda: Stage(b"x", returning(lambda j: (j, 0)))),
    case("name= keyword 5", TypeError, "Stage name",
         lambda: Stage(name=5, run=returning(lambda j: (j, 0)))),
    case("run None", TypeError, ("'mine'", "run", "callable"), lambda: Stage("mine", None)),
    case("run a string", TypeError, ("'mine'", "run"), lambda: Stage("mine", "search")),
    case("options a list", TypeError, ("'mine'", "options"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), options=[1])),
    case("options int keys", TypeError, ("'mine'", "options"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), options={1: 2})),
    case("options an array", TypeError, ("'mine'", "options", "JSON"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), options={"w": np.zeros(2)})),
    case("init 5", TypeError, ("'mine'", "init"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), init=5)),
    case("learn a dict", TypeError, ("'mine'", "learn"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), learn={})),
    case("remembers 'yes'", TypeError, ("'mine'", "remembers"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), remembers="yes")),
    case("task_key 1", TypeError, ("'mine'", "task_key"),
         lambda: Stage("mine", returning(lambda j: (j, 0)), task_key=1)),
]


def planned(stage):
    """make_learner of the tiny learner with ``stage`` before the search."""
    return lambda: learner_with(plan=(stage, stages.policy_search()))


PROTOCOL = [
    ("two arguments", Stage("mine", lambda key, job: (job, 0)), TypeError,
     ("run must take 4 arguments", "(key, job, ctx, state)")),
    ("five arguments", Stage("mine", lambda key, job, ctx, state, extra: (job, 0)), TypeError,
     ("run must take 4 arguments",)),
    ("the Job alone", Stage("mine", returning(lambda j: j)), TypeError, ("a Job alone",)),
    ("(job,)", Stage("mine", returning(lambda j: (j,))), TypeError, ("a tuple of 1",)),
    ("(job, 1, 2)", Stage("mine", returning(lambda j: (j, 1, 2))), TypeError, ("a tuple of 3",)),
    ("None", Stage("mine", returning(lambda j: None)), TypeError, ("NoneType",)),
    ("a dict for the job", Stage("mine", returning(lambda j: (j._asdict(), 0))), TypeError,
     ("its job is a dict",)),
    ("rollouts 2.5", Stage("mine", returning(lambda j: (j, 2.5))), TypeError,
     ("rollouts are 2.5", "integer")),
    ("rollouts float32", Stage("mine", returning(lambda j: (j, jnp.float32(2)))), TypeError,
     ("float32", "integer")),
    ("rollouts True", Stage("mine", returning(lambda j: (j, True))), TypeError, ("True",)),
    ("rollouts bool array", Stage("mine", returning(lambda j: (j, j.reward > 0))), TypeError,
     ("bool",)),
    ("rollouts (2,)", Stage("mine", returning(lambda j: (j, jnp.ones(2, jnp.int32)))),
     TypeError, ("(2,) int32",)),
    ("rollouts None", Stage("mine", returning(lambda j: (j, None))), TypeError,
     ("rollouts are None",)),
    ("theta (2,)", Stage("mine", returning(lambda j: (j._replace(theta=j.theta[:2]), 0))),
     ValueError, ("job.theta", "(2,)")),
    ("reward (1,)", Stage("mine", returning(lambda j: (j._replace(reward=j.reward[None]), 0))),
     ValueError, ("job.reward", "(1,)")),
    ("source float", Stage("mine", returning(
        lambda j: (j._replace(source=jnp.float32(1)), 0))), ValueError, ("job.source",)),
    ("ps_learns int", Stage("mine", returning(
        lambda j: (j._replace(ps_learns=jnp.int32(1)), 0))), ValueError, ("job.ps_learns",)),
    ("label of F", Stage("mine", returning(lambda j: (j._replace(label=j.theta), 0))),
     ValueError, ("job.label",)),
    ("raises inside", Stage("mine", lambda key, job, ctx, state: (job, ctx.tau.reshape(3))),
     TypeError, ("fails when traced",)),
    ("learn of another structure", Stage("mine", returning(lambda j: (j, 0)),
                                         init=lambda key, parts: jnp.zeros(2),
                                         learn=lambda st, job, ctx, into: (st, st)),
     ValueError, ("learn must return a state like its init's",)),
    ("learn of another shape", Stage("mine", returning(lambda j: (j, 0)),
                                     init=lambda key, parts: jnp.zeros(2),
                                     learn=lambda st, job, ctx, into: job.theta), ValueError,
     ("learn must return",)),
    ("learn of three arguments", Stage("mine", returning(lambda j: (j, 0)),
                                       learn=lambda st, job, ctx: st), TypeError,
     ("learn must take 4 arguments",)),
]
STAGE_RUNS = [case(f"run: {label}", exc, ("'mine' (position 1)", *names), planned(stage))
              for label, stage, exc, names in PROTOCOL]


@pytest.mark.parametrize("call,exc,names", STAGE_FIELDS + STAGE_RUNS)
def test_a_stage_that_breaks_the_protocol_is_refused_naming_it(call, exc, names):
    raises(call, exc, names)


def test_a_stage_changed_by_replace_is_checked_at_make_learner():
    good = Stage("mine", returning(lambda j: (j, 0)))
    raises(lambda: learner_with(plan=(good._replace(name=7),)), TypeError, ("Stage name",))


def test_stages_that_keep_the_protocol_are_accepted():
    """Near misses: a Python int, an int32, a uint8 count; a stage of state whose learn
    keeps it; every registered stage, inside and outside jax.enable_x64."""
    for count in (0, jnp.int32(1), jnp.uint8(1), np.int64(2)):
        learner_with(plan=(Stage("mine", returning(lambda j, c=count: (j, c))),))
    learner_with(plan=(Stage("mine", returning(lambda j: (j, 0)), init=lambda k, p: jnp.zeros(2),
                             learn=lambda st, job, ctx, into: st + into),))
    every = (stages.nearest_start(), stages.home_start(), stages.alpha_once_learned(),
             stages.manifold_search(2), stages.uncertainty_sigma0(), stages.policy_search(10),
             stages.fallback_from_home(), stages.retry_from_home(), stages.label_margin(),
             stages.hindsight_label())
    assert len(learner_with(plan=every).plan) == 10
    with jax.enable_x64(True):
        assert len(learner_with(plan=every).plan) == 10


def solved(job, **fields):
    """``job`` with reward 0 (≥ r_th: counted as solved) and ``fields`` replaced."""
    return job._replace(**{"reward": jnp.zeros_like(job.reward), **fields})


NON_FINITE = {  # what a user's stage leaves as the task's result
    "theta NaN": lambda j: solved(j, theta=jnp.full_like(j.theta, jnp.nan)),
    "theta +inf": lambda j: solved(j, theta=j.theta.at[0].set(jnp.inf)),
    "theta -inf in one": lambda j: solved(j, theta=j.theta.at[-1].set(-jnp.inf)),
    "reward +inf": lambda j: solved(j, reward=jnp.full_like(j.reward, jnp.inf)),
    "reward NaN": lambda j: solved(j, reward=jnp.full_like(j.reward, jnp.nan)),
    "label NaN": lambda j: solved(j, label=jnp.full_like(j.label, jnp.nan)),
}


@pytest.mark.slow
@pytest.mark.parametrize("what", list(NON_FINITE))
def test_a_non_finite_result_of_a_users_stage_never_reaches_ps(what):
    learner = learner_with(plan=(Stage("mine", returning(lambda j: (NON_FINITE[what](j), 0))),))
    state0 = learner.init(jax.random.key(0), PARAMS)
    taus, eval_taus = sample_tasks(learner, jax.random.key(1))
    state, history = jax.jit(learner.run_tasks)(state0, taus, eval_taus, PARAMS)
    assert not history.consolidated.any() and int(state.n_consolidated) == 0
    for a, b in zip(jax.tree.leaves(state.ps), jax.tree.leaves(state0.ps), strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(np.asarray(jax.vmap(lambda t: learner.predict(state, t))(
        history.tau))))


@pytest.mark.slow
def test_a_finite_result_of_the_same_stage_is_consolidated():
    """The near miss: reward 0 ≥ r_th with a finite θ is consolidated on every task."""
    learner = learner_with(plan=(Stage("mine", returning(lambda j: (solved(j), 0))),))
    _, history = jax.jit(learner.run)(jax.random.key(0), PARAMS)
    assert history.consolidated.all()


# --- entry points: validated before JAX sees the values ---
P3 = make_params(LEARNER, alpha=jnp.array([0.0, 1e-3, 1e-2]))
CCMAES = make_contextual_cmaes(2, 1)
L5 = learner_with(skill=elm_skill(TASK, n_hidden=5))
BATCH = make_batch(LEARNER, 0, 2, PARAMS)
BATCH_STATE = jax.vmap(LEARNER.init)(BATCH.keys, BATCH.params)


def nan_reward_task(value):
    return make_task("nan-reward", [0.0, 0.0], [1.0, 1.0], jnp.zeros(3), -1e-4, 0.1,
                     reward=lambda th, ta: (value + 0.0 * jnp.sum(th),
                                            (jnp.linalg.norm(th[:2] - ta), jnp.bool_(False))))


ENTRY = [
    case("make_task reward 5", TypeError, ("reward", "function", "int"),
         lambda: user_task(reward=5)),
    case("make_task reward a string", TypeError, "reward", lambda: user_task(reward="-x**2")),
    case("make_task batch_reward a list", TypeError, "batch_reward",
         lambda: make_task("u", [0.0], [1.0], [0.0], -1.0, 0.1, batch_reward=[1])),
    case("make_task simulate 3", TypeError, "simulate", lambda: user_task(simulate=3)),
    case("predict 3 learners' state", ValueError, ("state", "batch of 3", "jax.vmap"),
         lambda: LEARNER.predict(STATES, TAU)),
    case("predict under jit, batched", ValueError, "batch of 3",
         lambda: jax.jit(LEARNER.predict)(STATES, TAU)),
    case("predict N_H 5 state", ValueError, ("state", "not one of this learner's"),
         lambda: LEARNER.predict(L5.init(jax.random.key(0), PARAMS), TAU)),
    case("predict a skill state", TypeError, ("state", "LearnerState"),
         lambda: LEARNER.predict(STATE.ps, TAU)),
    case("jit run 3 alphas", ValueError, ("params are a batch", "alpha", "(3,)", "jax.vmap"),
         lambda: jax.jit(LEARNER.run)(jax.random.key(0), P3)),
    case("jit run 2 ridges", ValueError, ("params are a batch", "(2,)"),
         lambda: jax.jit(LEARNER.run)(jax.random.key(0), make_params(LEARNER, ridge=[1e-4, 1e-3]))),
    case("jit run None", TypeError, ("params", "LearnerParams", "NoneType"),
         lambda: jax.jit(LEARNER.run)(jax.random.key(0), None)),
    case("run a dict", TypeError, ("params", "dict"),
         lambda: LEARNER.run(jax.random.key(0), PARAMS._asdict())),
    case("init batched", ValueError, "params are a batch",
         lambda: LEARNER.init(jax.random.key(0), P3)),
    case("make_params in jit", TypeError, ("make_params", "alpha", "traced"),
         lambda: jax.jit(lambda a: make_params(LEARNER, alpha=a))(0.1)),
    case("make_params in vmap", TypeError, ("make_params", "sigma0", "traced"),
         lambda: jax.vmap(lambda s: make_params(LEARNER, sigma0=s))(jnp.ones(2))),
    case("make_params ridge in grad", TypeError, ("ridge", "traced"),
         lambda: jax.grad(lambda r: make_params(LEARNER, ridge=r).alpha)(1e-3)),
    case("make_params alpha []", ValueError, ("alpha", "at least one"),
         lambda: make_params(LEARNER, alpha=[])),
    case("make_params ridge empty array", ValueError, "ridge",
         lambda: make_params(LEARNER, ridge=np.zeros(0))),
    case("make_params sigma0 (0, 2)", ValueError, "sigma0",
         lambda: make_params(LEARNER, sigma0=np.zeros((0, 2)))),
    case("make_batch no condition", ValueError, ("params", "conditions"),
         lambda: make_batch(LEARNER, 0, 2, PARAMS._replace(alpha=jnp.zeros(0)))),
    case("make_batch a dict", TypeError, "params",
         lambda: make_batch(LEARNER, 0, 2, PARAMS._asdict())),
    case("run_batch start past the end", ValueError, ("start's tasks done", "<= 6", "9"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(9, BATCH_STATE, None))),
    case("run_batch start negative", ValueError, "start's tasks done",
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(-3, BATCH_STATE, None))),
    case("run_batch start between chunks", ValueError, ("multiple of chunk_size 3", "2"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(2, BATCH_STATE, None))),
    case("run_batch start 3.0", TypeError, "start's tasks done",
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(3.0, BATCH_STATE, None))),
    case("run_batch start without history", ValueError, ("history is None", "3 tasks"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(3, BATCH_STATE, None))),
    case("run_batch start of N_H 5", ValueError, ("start's state", "(2, 8, 2)", "(2, 5, 2)"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(
             0, jax.vmap(L5.init)(BATCH.keys, BATCH.params), None))),
    case("run_batch start of 3 learners for 2", ValueError, "start's state",
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(
             0, jax.tree.map(lambda x: jnp.concatenate([x, x[:1]]), BATCH_STATE), None))),
    case("run_batch start of one learner", ValueError, "start's state",
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(0, STATE, None))),
    case("run_batch start a pair", TypeError, ("start", "(tasks done, state, history)"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(0, BATCH_STATE))),
    case("run_batch start history of 2 tasks", ValueError, ("start's history", "(2, 3, ...)"),
         lambda: run_batch(LEARNER, BATCH, 3, progress=None, start=(
             3, BATCH_STATE, history_of(BATCH_STATE, BATCH, 2)))),
    case("pg optimizer 'adam'", TypeError, ("optimizer", "GradientTransformation", "'adam'"),
         lambda: pg_search(4, optimizer="adam")),
    case("pg optimizer optax.adam uncalled", TypeError, "optimizer",
         lambda: pg_search(4, optimizer=optax.adam)),
    case("pg optimizer 0.1", TypeError, "optimizer", lambda: pg_search(4, optimizer=0.1)),
    case("ccmaes init NaN mean (JAX)", ValueError, ("mean", "finite"),
         lambda: CCMAES.init(jax.random.key(0), jnp.array([jnp.nan, 0.0]), 0.1)),
    case("ccmaes init inf A0 (JAX)", ValueError, ("mean", "finite"),
         lambda: CCMAES.init(jax.random.key(0), jnp.array([[0.0, 1.0], [-jnp.inf, 0.0]]), 0.1)),
    case("suggest NaN reward", ValueError, ("nan-reward", "reward is not finite"),
         lambda: suggest_hyperparameters(nan_reward_task(jnp.nan), jax.random.key(1))),
    case("suggest +inf reward", ValueError, "reward is not finite",
         lambda: suggest_hyperparameters(nan_reward_task(jnp.inf), jax.random.key(1))),
]


@pytest.mark.parametrize("call,exc,names", ENTRY)
def test_an_entry_point_refuses_what_nothing_sensible_follows_from(call, exc, names):
    raises(call, exc, names)


def test_what_the_entry_points_refuse_above_is_accepted_where_it_is_right():
    assert jax.vmap(LEARNER.predict, (0, None))(STATES, TAU).shape == (3, 4)
    assert jax.jit(LEARNER.predict)(STATE, TAU).shape == (4,)
    assert make_params(LEARNER, alpha=[0.0]).alpha.shape == (1,)
    assert pg_search(4, optimizer=optax.sgd(0.1)).config["optimizer"] == "custom"
    state = CCMAES.init(jax.random.key(0), jnp.zeros(2), 0.1)
    assert jax.jit(lambda m: CCMAES.init(jax.random.key(0), m, 0.1).a)(jnp.zeros(2)).shape == \
        state.a.shape  # a traced mean: its values are not known, only its shape is checked
    suggestion = suggest_hyperparameters(nan_reward_task(-1.0), jax.random.key(1))
    assert suggestion.sigma0 > 0  # a finite, constant reward: the error's slope decides


@pytest.mark.slow
def test_run_batch_resumes_from_a_start_that_fits():
    _, whole, _ = run_batch(LEARNER, BATCH, 3, progress=None)
    kept = {}
    run_batch(LEARNER, BATCH, 3, progress=None,
              on_chunk=lambda done, s, h: kept.setdefault(done, (done, s, h)))
    _, resumed, _ = run_batch(LEARNER, BATCH, 3, progress=None, start=kept[3])
    np.testing.assert_array_equal(resumed.rollouts, whole.rollouts)
    _, done, _ = run_batch(LEARNER, BATCH, 3, progress=None, start=kept[6])  # nothing left
    np.testing.assert_array_equal(done.rollouts, whole.rollouts)


# --- the CLI's messages name the flag or variable at fault ---
@pytest.mark.parametrize("text", ["---5", "--5", "-5", "5-", "1e3", " 5", "٣", "2147483648"])
def test_a_bad_seed_names_seed(text):
    with pytest.raises(argparse.ArgumentTypeError, match="--seed must be an integer"):
        cli._seed(text)


def test_a_bad_seed_on_the_command_line_is_one_line_naming_seed(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["run", "planar-arm", "--seed=---5"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--seed must be an integer" in err and "_seed" not in err


@pytest.mark.parametrize("message,shown", [
    ("seeds must be >= 1, got 0", "--seeds must be >= 1, got 0"),
    ("is of another run: n_seeds: 1 in the file, 2 here", "n_seeds: 1 in the file, 2 here"),
    ("parts.seeds x; n_learners", "parts.seeds x; n_learners"),
    ("checkpoint_every must divide", "--checkpoint-every must divide"),
    ("n_checkpoint_every_x", "n_checkpoint_every_x"),
])
def test_flag_names_replace_whole_names_only(message, shown):
    assert cli._flags(message).endswith(shown)


@pytest.mark.parametrize("n,i,names", [("0", "0", "JAX_NUM_PROCESSES"),
                                        ("-2", "0", "JAX_NUM_PROCESSES"),
                                        ("-2", "-1", "JAX_NUM_PROCESSES"),
                                        ("2", "2", "JAX_PROCESS_ID"),
                                        ("3", "-1", "JAX_PROCESS_ID")])
def test_a_bad_process_count_or_index_names_its_variable(n, i, names):
    env = {"JAX_COORDINATOR_ADDRESS": "host:1234", "JAX_NUM_PROCESSES": n, "JAX_PROCESS_ID": i}
    message = raises(lambda: _from_environment(env), ValueError, (names, f"got {n}"
                     if names == "JAX_NUM_PROCESSES" else f"got {i} of {n}"))
    if names == "JAX_NUM_PROCESSES":
        assert "JAX_PROCESS_ID" not in message
    assert _from_environment({**env, "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"})[1:] == (4, 3)


def test_what_was_kept_is_said_only_of_what_is_still_there(tmp_path):
    out = tmp_path / "run"
    kept = workflow._Kept(out, 60, True)
    kept.learners = 1
    assert kept.describe() == (f"nothing kept (the checkpoint of task 1 of 60 is no longer in "
                               f"{out})", False)
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"")
    assert kept.describe() == ("checkpoint of task 1 of 60 kept", True)
    kept.learners, kept.ref_done = 60, 20
    assert kept.describe()[0] == ("the learners' checkpoint of all 60 tasks and the "
                                  "reference's of task 0 kept")  # reference.npz is gone
    (out / "reference.npz").write_bytes(b"")
    assert kept.describe()[0].endswith("the reference's of task 20 kept")


def test_a_killed_runs_temporaries_go_when_the_next_run_opens_the_folder(tmp_path):
    import fcntl

    fresh = tmp_path / ".checkpoint.npz.abcd1234.tmp"  # a killed writer's, seconds old
    live = tmp_path / ".reference.npz.wxyz5678.tmp"  # held by a writer of another process
    for path in (fresh, live, tmp_path / "notes.tmp"):
        path.write_bytes(b"x")
    with open(live, "rb") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with workflow.OutputFolder(tmp_path, resume=False):
            pass
    assert not fresh.exists() and live.exists() and (tmp_path / "notes.tmp").exists()


def test_mujoco_gl_is_read_only_for_a_task_on_mujoco(tmp_path, monkeypatch, capsys):
    """MUJOCO_GL=bogus refuses reaching (MuJoCo) at once and lets the planar arm run."""
    ran = []
    monkeypatch.setenv("MUJOCO_GL", "bogus")
    monkeypatch.setattr(workflow, "run_experiment", lambda name, **kw: ran.append(name))
    for name in ("JAX_PLATFORMS", "XLA_FLAGS"):
        monkeypatch.delenv(name, raising=False)
    assert cli.main(["run", "planar-arm", "--quick", "--out", str(tmp_path / "a")]) == 0
    assert cli.main(["run", "reaching", "--quick", "--out", str(tmp_path / "b")]) == 2
    assert ran == ["planar-arm"] and "MUJOCO_GL='bogus'" in capsys.readouterr().err
    assert environment.MUJOCO_TASKS == ("reaching",)
