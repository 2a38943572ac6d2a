"""Red team: inputs that used to be accepted and then went silently wrong. Every case is
one call that must raise one specific exception whose message names the argument (or the
file); the stale-temporary cases say what the next write leaves in the folder."""

import contextlib
import fcntl
import os
import shutil
import socket
import stat
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _redteam import case, raises
from _tiny import LEARNER, PARAMS, TASK

from jaxps import (
    elm_skill,
    es_search,
    io,
    make_elm,
    make_params,
    make_task,
    nearest_skill,
    pg_search,
    skills,
    stages,
    tasks,
    tiled_skill,
    validation,
)
from jaxps import search as searches
from jaxps.runner import Batch, tile_params
from jaxps.search import make_contextual_cmaes
from jaxps.tasks import from_callback
from jaxps.tasks.base import RolloutInfo
from jaxps.tasks.planar_arm import make_planar_arm
from jaxps.tasks.sine_tube import make_sine_tube

KW = dict(task_low=[-1.0, -1.0], task_high=[1.0, 1.0], theta_home=np.zeros(3),
          reward_threshold=-1e-3, sigma0=0.3)
CCMAES = make_contextual_cmaes(2, 1)
STATE = LEARNER.init(jax.random.key(0), PARAMS)
NAN_TAU, INF_TAU = jnp.array([jnp.nan, 0.2]), jnp.array([0.5, -jnp.inf])
BOOL_SWITCHES = ["no", "yes", "", "False", 1, 0, 1.0, None, np.True_]
UNDER_OR_OVERFLOW = [1e-300, 1e-39, 1e-45, 5e-324, 3.5e38, 1e300]
WIDE = [((-3e38,), (3e38,)), ((-1.8e38,), (1.8e38,)), ((1.0,), (1.0 + 1e-9,)),
        ((0.0,), (1e-46,)), ((-3.4e38,), (0.1e38,))]


def x64(call):
    """``call`` run inside ``jax.enable_x64``."""
    def run():
        with jax.enable_x64(True):
            return call()
    return run


def task_with(**kw):
    """``make_task`` of the 3-parameter, 2-D test task with ``kw`` replacing its arguments."""
    args = {**KW, "reward": lambda th, ta: -jnp.sum((th[:2] - ta) ** 2), **kw}
    if "batch_reward" in kw:
        del args["reward"]
    return make_task("rt", **args)


def batch_of(make):
    """A batch reward returning ``make(n)`` for N rollouts."""
    return lambda thetas, tau: make(thetas.shape[0])


def host(out):
    """A ``from_callback`` task whose fn returns ``out(R)`` for R rows."""
    return lambda: from_callback("rt", lambda th, ta: out(th.shape[0]), **KW)


# --- non-representable numbers: underflow to 0, overflow, a box whose width overflows ---
SIGMA0 = {"es_search": lambda v: es_search(4, sigma0=v),
          "pg_search": lambda v: pg_search(4, sigma0=v),
          "make_task": lambda v: task_with(sigma0=v),
          "planar_arm": lambda v: make_planar_arm(sigma0=v),
          "sine_tube": lambda v: make_sine_tube(sigma0=v),
          "ccmaes.init": lambda v: CCMAES.init(jax.random.key(0), np.zeros(2), v),
          "x64 es_search": lambda v: x64(lambda: es_search(4, sigma0=v))()}
BOXES = {"make_task": lambda lo, hi: task_with(task_low=lo * 2, task_high=hi * 2),
         "validation.bounds": lambda lo, hi: validation.bounds("box bounds", lo, hi),
         "make_elm": lambda lo, hi: make_elm(lo, hi, 4, 2),
         "planar_arm": lambda lo, hi: make_planar_arm(target_low=lo * 2, target_high=hi * 2)}
BOX_NAMES = {"make_task": "rt task bounds", "validation.bounds": "box bounds",
             "make_elm": "task bounds", "planar_arm": "target bounds"}
NUMBERS = [case(f"{entry} sigma0={v!r}", ValueError, "sigma0", lambda f=f, v=v: f(v))
           for entry, f in SIGMA0.items() for v in UNDER_OR_OVERFLOW]
NUMBERS += [case(f"{entry} box {lo}-{hi}", ValueError, BOX_NAMES[entry],
                 lambda f=f, lo=lo, hi=hi: f(lo, hi)) for entry, f in BOXES.items()
            for lo, hi in WIDE]
NUMBERS += [
    case("pg learning_rate 1e-300", ValueError, "learning_rate",
         lambda: pg_search(4, learning_rate=1e-300)),
    case("pg std_learning_rate 1e-40", ValueError, "std_learning_rate",
         lambda: pg_search(4, std_learning_rate=1e-40)),
    case("pgpe learning_rate 1e-300", ValueError, "learning_rate",
         lambda: es_search(4, "pgpe", learning_rate=1e-300)),
    case("manifold sigma 1e-300", ValueError, "manifold sigma",
         lambda: stages.manifold_search(sigma=1e-300)),
    case("sigma0 min_fraction 1e-300", ValueError, "min_fraction",
         lambda: stages.uncertainty_sigma0(1e-300)),
    case("make_params sigma0 1e-300", ValueError, "sigma0",
         lambda: make_params(LEARNER, sigma0=1e-300)),
    case("make_params sigma0 [0.1, 1e-40]", ValueError, "sigma0",
         lambda: make_params(LEARNER, sigma0=[0.1, 1e-40])),
    case("make_params alpha 1e39", ValueError, "alpha", lambda: make_params(LEARNER, alpha=1e39)),
    case("planar tolerance 1e-300", ValueError, "tolerance",
         lambda: make_planar_arm(tolerance=1e-300)),
    case("planar home_angle 1e39", ValueError, "home_angle",
         lambda: make_planar_arm(home_angle=1e39)),
    case("sine omega 1e-300", ValueError, "omega", lambda: make_sine_tube(omega=1e-300)),
    case("elm input_scale 1e-300", ValueError, "input_scale",
         lambda: elm_skill(TASK, input_scale=1e-300)),
    case("make_task theta_home 1e39", ValueError, "theta_home",
         lambda: task_with(theta_home=[0.0, 1e39, 0.0])),
    case("make_task reward_threshold -1e39", ValueError, "reward_threshold",
         lambda: task_with(reward_threshold=-1e39)),
    case("ccmaes ridge 1e-300", ValueError, "ridge",
         lambda: make_contextual_cmaes(2, 1, ridge=1e-300)),
    case("ccmaes init sigma0 -1e-300", ValueError, "sigma0",
         lambda: CCMAES.init(jax.random.key(0), np.zeros(2), -1e-300)),
    case("x64 ccmaes init sigma0 1e-320", ValueError, ("sigma0", "float64"),
         x64(lambda: make_contextual_cmaes(2, 1).init(jax.random.key(0), np.zeros(2), 1e-320))),
    case("x64 make_task sigma0 1e-300", ValueError, "sigma0",
         x64(lambda: task_with(sigma0=1e-300))),
    case("x64 bounds +-3e38", ValueError, "rt task bounds",
         x64(lambda: task_with(task_low=[-3e38, 0.0], task_high=[3e38, 1.0]))),
    case("ccmaes n_params 200000", ValueError, ("n_params", "GiB", "200,000"),
         lambda: make_contextual_cmaes(200_000, 1)),
    case("ccmaes n_params 20000", ValueError, ("n_params", "GiB"),
         lambda: make_contextual_cmaes(20_000, 1)),
    case("ccmaes pop_size 100000", ValueError, ("n_params", "pop_size = 100,000"),
         lambda: make_contextual_cmaes(5000, 1, pop_size=100_000)),
    case("x64 ccmaes n_params 12000", ValueError, ("n_params", "GiB"),
         x64(lambda: make_contextual_cmaes(12_000, 1))),
]

# --- a bool is not a number, a string is not a switch ---
SWITCHES = [case(f"{entry} {arg}={v!r}", TypeError, arg, lambda f=f, arg=arg, v=v: f(**{arg: v}))
            for entry, f, arg in (("es", lambda **k: es_search(4, **k), "solved_first"),
                                  ("pg", lambda **k: pg_search(4, **k), "solved_first"),
                                  ("pg", lambda **k: pg_search(4, **k), "antithetic"))
            for v in BOOL_SWITCHES]
SWITCHES += [case(f"register replace={v!r}", TypeError, "replace",
                  lambda v=v: tasks.register("rt-new", make_planar_arm, replace=v))
             for v in ("yes", 1, None)]
SWITCHES += [
    case("es num_dims True", TypeError, "num_dims", lambda: es_search(True)),
    case("es pop_size True", TypeError, "pop_size", lambda: es_search(4, pop_size=True)),
    case("es max_generations True", TypeError, "max_generations",
         lambda: es_search(4, max_generations=True)),
    case("es sigma0 True", TypeError, "sigma0", lambda: es_search(4, sigma0=True)),
    case("es sigma0 '0.1'", TypeError, "sigma0", lambda: es_search(4, sigma0="0.1")),
    case("pg learning_rate True", TypeError, "learning_rate",
         lambda: pg_search(4, learning_rate=True)),
    case("tiled cells (True, 2)", TypeError, "cells", lambda: tiled_skill(TASK, cells=(True, 2))),
    case("tiled cells (2, False)", TypeError, "cells", lambda: tiled_skill(TASK, cells=(2, False))),
    case("tiled cells [True, True]", TypeError, "cells",
         lambda: tiled_skill(TASK, cells=[True, True])),
    case("tiled cells bool array", TypeError, "cells",
         lambda: tiled_skill(TASK, cells=np.array([True, True]))),
    case("tiled cells ('2', 2)", TypeError, "cells", lambda: tiled_skill(TASK, cells=("2", 2))),
    case("tiled cells (2.0, 2)", TypeError, "cells", lambda: tiled_skill(TASK, cells=(2.0, 2))),
    case("elm dtype float64 without x64", ValueError, ("dtype", "jax.enable_x64"),
         lambda: elm_skill(TASK, dtype="float64")),
    case("make_elm dtype float64 without x64", ValueError, ("dtype", "jax.enable_x64"),
         lambda: make_elm([0.0], [1.0], 4, 2, dtype=jnp.float64)),
    case("make_elm dtype None", TypeError, "dtype",
         lambda: make_elm([0.0], [1.0], 4, 2, dtype=None)),
    case("make_elm dtype int32", TypeError, "dtype",
         lambda: make_elm([0.0], [1.0], 4, 2, dtype=jnp.int32)),
    case("make_elm dtype 'x'", TypeError, "dtype", lambda: make_elm([0.0], [1.0], 4, 2, dtype="x")),
    case("elm n_hidden True", TypeError, "n_hidden", lambda: elm_skill(TASK, n_hidden=True)),
    case("make_task theta_home bools", TypeError, "theta_home",
         lambda: task_with(theta_home=[True, False, True])),
    case("make_task theta_home bool array", TypeError, "theta_home",
         lambda: task_with(theta_home=np.zeros(3, bool))),
    case("make_task low bools", TypeError, "low", lambda: task_with(task_low=[False, False])),
    case("make_task high mixed", TypeError, "high", lambda: task_with(task_high=[True, 2.0])),
    case("make_task reward_threshold True", TypeError, "reward_threshold",
         lambda: task_with(reward_threshold=True)),
    case("make_task sigma0 True", TypeError, "sigma0", lambda: task_with(sigma0=True)),
    case("make_task subspace [True, 1]", TypeError, "subspace",
         lambda: task_with(subspace=[True, 2])),
    case("make_params alpha True", TypeError, "alpha", lambda: make_params(LEARNER, alpha=True)),
    case("make_params sigma0 [True]", TypeError, "sigma0",
         lambda: make_params(LEARNER, sigma0=[True])),
    case("make_params ridge bool array", TypeError, "ridge",
         lambda: make_params(LEARNER, ridge=np.array([True]))),
    case("planar n_links True", TypeError, "n_links", lambda: make_planar_arm(n_links=True)),
    case("planar tolerance True", TypeError, "tolerance", lambda: make_planar_arm(tolerance=True)),
    case("planar link_lengths bools", TypeError, "link_lengths",
         lambda: make_planar_arm(n_links=2, link_lengths=[True, True])),
    case("ccmaes n_params True", TypeError, "n_params", lambda: make_contextual_cmaes(True, 1)),
    case("ccmaes n_context True", TypeError, "n_context", lambda: make_contextual_cmaes(2, True)),
    case("ccmaes pop_size True", TypeError, "pop_size",
         lambda: make_contextual_cmaes(2, 1, pop_size=True)),
    case("ccmaes ridge True", TypeError, "ridge", lambda: make_contextual_cmaes(2, 1, ridge=True)),
    case("ccmaes init sigma0 True", TypeError, "sigma0",
         lambda: CCMAES.init(jax.random.key(0), np.zeros(2), True)),
    case("ccmaes init mean bools", TypeError, "mean",
         lambda: CCMAES.init(jax.random.key(0), [True, False], 0.1)),
    case("nearest capacity True", TypeError, "capacity",
         lambda: nearest_skill(TASK, capacity=True)),
    case("predict tau bools", TypeError, "tau", lambda: LEARNER.predict(STATE, [True, False])),
    case("predict tau bool array", TypeError, "tau",
         lambda: LEARNER.predict(STATE, jnp.array([True, False]))),
    case("predict tau '0.5'", TypeError, "tau", lambda: LEARNER.predict(STATE, ["0.5", "0.2"])),
]

# --- registries: a name that exists is replaced only with replace=True ---
REGISTRY = [case(f"tasks.register({n!r})", ValueError, (repr(n), "replace=True"),
                 lambda n=n: tasks.register(n, make_planar_arm)) for n in tasks.names()]
REGISTRY += [case(f"skills.register({n!r})", ValueError, (repr(n), "replace=True"),
                  lambda n=n: skills.register(n, elm_skill)) for n in skills.names()]
REGISTRY += [case(f"search.register({n!r})", ValueError, (repr(n), "replace=True"),
                  lambda n=n: searches.register(n, es_search)) for n in searches.names()]

# --- user rewards, batch rewards, host callbacks, samplers and outcomes that return junk ---
R2 = jnp.float32(0.0)
REWARDS = {  # what a reward of one θ returns -> (exception, the field named)
    "vector": (lambda th, ta: th, ValueError, "reward has shape (3,)"),
    "(1,)": (lambda th, ta: jnp.sum(th, keepdims=True), ValueError, "reward has shape (1,)"),
    "flat tuple": (lambda th, ta: (R2, R2, R2 > 0), TypeError, "tuple"),
    "list": (lambda th, ta: [jnp.sum(th)], TypeError, "list"),
    "list pair": (lambda th, ta: [R2, (R2, R2 > 0)], TypeError, "list"),
    "bool": (lambda th, ta: jnp.sum(th) > 0, TypeError, "dtype bool"),
    "complex": (lambda th, ta: jnp.sum(th) + 1j, TypeError, "dtype complex"),
    "None": (lambda th, ta: None, TypeError, "None"),
    "str": (lambda th, ta: "good", TypeError, "str"),
    "dict": (lambda th, ta: {"reward": R2}, TypeError, "dict"),
    "info not a tuple": (lambda th, ta: (R2, R2), TypeError, "tuple"),
    "info of 1": (lambda th, ta: (R2, (R2,)), TypeError, "tuple"),
    "info of 3": (lambda th, ta: (R2, (R2, R2 > 0, R2)), TypeError, "tuple"),
    "error (5,)": (lambda th, ta: (R2, (jnp.zeros(5), R2 > 0)), ValueError, "error has shape"),
    "error complex": (lambda th, ta: (R2, (R2 + 1j, R2 > 0)), TypeError, "error is of dtype"),
    "error bool": (lambda th, ta: (R2, (R2 > 0, R2 > 0)), TypeError, "error is of dtype"),
    "success float": (lambda th, ta: (R2, (R2, R2)), TypeError, "success is of dtype"),
    "success int": (lambda th, ta: (R2, (R2, jnp.int32(1))), TypeError, "success is of dtype"),
    "success (2,)": (lambda th, ta: (R2, (R2, jnp.zeros(2, bool))), ValueError, "success has"),
    "reward (1,) in pair": (lambda th, ta: (jnp.zeros(1), (R2, R2 > 0)), ValueError, "reward has"),
}
GOOD_INFO = lambda n: RolloutInfo(jnp.zeros(n), jnp.zeros(n, bool))
BATCHES = {  # what a batch reward of N rollouts returns
    "reward (N, 1)": (lambda n: (jnp.zeros((n, 1)), GOOD_INFO(n)), ValueError, "reward has"),
    "plain tuple info": (lambda n: (jnp.zeros(n), (jnp.zeros(n), jnp.zeros(n, bool))),
                         TypeError, "RolloutInfo"),
    "error (N, 5)": (lambda n: (jnp.zeros(n), RolloutInfo(jnp.zeros((n, 5)), jnp.zeros(n, bool))),
                     ValueError, "error has shape"),
    "success float": (lambda n: (jnp.zeros(n), RolloutInfo(jnp.zeros(n), jnp.zeros(n))),
                      TypeError, "success is of dtype"),
    "reward complex": (lambda n: (jnp.zeros(n) + 1j, GOOD_INFO(n)), TypeError, "dtype complex"),
    "reward bool": (lambda n: (jnp.zeros(n, bool), GOOD_INFO(n)), TypeError, "dtype bool"),
    "reward only": (lambda n: jnp.zeros(n), TypeError, "it returned a"),
    "list": (lambda n: [jnp.zeros(n), GOOD_INFO(n)], TypeError, "list"),
    "None": (lambda n: None, TypeError, "NoneType"),
    "triple": (lambda n: (jnp.zeros(n), jnp.zeros(n), jnp.zeros(n, bool)), TypeError, "tuple"),
    "reward ()": (lambda n: (jnp.float32(0.0), GOOD_INFO(n)), ValueError, "reward has shape ()"),
}
HOSTS = {  # what a from_callback fn returns for R rows
    "complex": (lambda r: np.zeros(r) + 1j, TypeError, "rewards is of dtype complex"),
    "(R, 2)": (lambda r: np.zeros((r, 2)), ValueError, "rewards has shape"),
    "scalar": (lambda r: 0.0, ValueError, "rewards has shape ()"),
    "None": (lambda r: None, TypeError, "None"),
    "list": (lambda r: [0.0] * r, TypeError, "list"),
    "str": (lambda r: "x", TypeError, "str"),
    "dict": (lambda r: {"r": np.zeros(r)}, TypeError, "dict"),
    "bool rewards": (lambda r: np.zeros(r, bool), TypeError, "rewards is of dtype bool"),
    "pair": (lambda r: (np.zeros(r), np.zeros(r)), TypeError, "tuple of 2"),
    "four": (lambda r: (np.zeros(r),) * 4, TypeError, "tuple of 4"),
    "errors (R, 1)": (lambda r: (np.zeros(r), np.zeros((r, 1)), np.zeros(r, bool)), ValueError,
                      "errors has shape"),
    "successes float": (lambda r: (np.zeros(r), np.zeros(r), np.zeros(r)), TypeError,
                        "successes is of dtype"),
    "successes (R + 1,)": (lambda r: (np.zeros(r), np.zeros(r), np.zeros(r + 1, bool)),
                           ValueError, "successes has shape"),
    "object rewards": (lambda r: np.array([object()] * r), TypeError, "rewards is of dtype"),
}
SAMPLERS = {  # what a sampler (key, n) returns
    "NaN": (lambda k, n: jnp.full((n, 2), jnp.nan), ValueError, "finite"),
    "inf": (lambda k, n: jnp.full((n, 2), jnp.inf), ValueError, "finite"),
    "(n,)": (lambda k, n: jnp.zeros(n), ValueError, "output has shape"),
    "(n, 3)": (lambda k, n: jnp.zeros((n, 3)), ValueError, "output has shape"),
    "list": (lambda k, n: [[0.0, 0.0]] * n, TypeError, "list"),
    "None": (lambda k, n: None, TypeError, "None"),
    "complex": (lambda k, n: jnp.zeros((n, 2)) + 1j, TypeError, "dtype complex"),
    "not callable": (None, TypeError, "callable"),
}
USER = [case(f"reward {k}", exc, ("reward", "must return", part),
             lambda fn=fn: task_with(reward=fn)) for k, (fn, exc, part) in REWARDS.items()]
USER += [case(f"batch_reward {k}", exc, ("batch_reward", "must return", part),
              lambda make=make: task_with(batch_reward=batch_of(make)))
         for k, (make, exc, part) in BATCHES.items()]
USER += [case(f"fn {k}", exc, ("fn", "must return", part), host(out))
         for k, (out, exc, part) in HOSTS.items()]
USER += [case(f"{which} {k}", exc, (which, part),
              lambda which=which, fn=fn: task_with(**{which: fn if fn else 3}))
         for which in ("sample_train", "sample_eval") for k, (fn, exc, part) in SAMPLERS.items()]
NEAREST, TILED = nearest_skill(TASK, 4), tiled_skill(TASK, (2, 1), n_hidden=4)
USER += [
    case("outcome (3,)", ValueError, ("outcome", "shape (3,)"),
         lambda: task_with(outcome=lambda th: th)),
    case("outcome tuple", TypeError, "outcome",
         lambda: task_with(outcome=lambda th: (th[0], th[1]))),
    case("outcome complex", TypeError, "outcome",
         lambda: task_with(outcome=lambda th: th[:2] + 1j)),
    case("learner.predict NaN", ValueError, ("tau", "finite"),
         lambda: LEARNER.predict(STATE, NAN_TAU)),
    case("learner.predict inf", ValueError, ("tau", "finite"),
         lambda: LEARNER.predict(STATE, INF_TAU)),
    case("elm predict NaN", ValueError, "tau", lambda: LEARNER.skill.predict(STATE.ps, NAN_TAU)),
    case("nearest predict NaN", ValueError, "tau",
         lambda: NEAREST.predict(NEAREST.init(None, None), NAN_TAU)),
    case("tiled predict inf", ValueError, "tau", lambda: TILED.predict(jax.tree.map(
        lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(TILED.init, jax.random.key(0),
                                                              PARAMS.skill)), INF_TAU)),
    case("predict NumPy NaN", ValueError, "tau",
         lambda: LEARNER.predict(STATE, np.array([np.nan, 0]))),
]


@pytest.mark.parametrize("call,exc,names", NUMBERS + SWITCHES + REGISTRY + USER)
def test_refused_with_a_message_naming_the_argument(call, exc, names):
    raises(call, exc, names)


def test_what_is_refused_above_is_accepted_where_it_is_right():
    """The near misses of the cases above still work (so the refusals are not blanket)."""
    assert es_search(4, pop_size=6, max_generations=40, sigma0=1e-30,
                     solved_first=True).config["solved_first"] is True
    assert tiled_skill(TASK, cells=np.array([2, 1])).config["cells"] == [2, 1]
    with jax.enable_x64(True):
        state = make_contextual_cmaes(2, 1).init(jax.random.key(0), np.zeros(2), 1e-300)
        assert float(state.sigma) == 1e-300
    task = task_with(reward=lambda th, ta: (jnp.int32(1), (jnp.int32(0), True)))
    assert task.rollout_reward(jnp.zeros((2, 3)), jnp.zeros(2))[1].success.tolist() == [1, 1]
    tasks.register("planar-arm", make_planar_arm, replace=True)  # the built-in itself
    assert tasks.make("planar-arm").num_params == 10
    assert validation.bounds("b", [-1e38], [1e38])[1][0] == 1e38


# --- files: damaged values, foreign formats, special files to read or write over ---
RUN = {"run": "redteam"}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A skill file, a checkpoint (2 learners, 3 tasks done) and a history file."""
    root = tmp_path_factory.mktemp("redteam")
    batch = Batch(jax.random.split(jax.random.key(0), 2), jnp.zeros((2, 6, 2)),
                  jnp.zeros((2, 4, 2)), tile_params(PARAMS, 2))  # CONFIG's 6 and 4 tasks
    state = jax.tree.map(lambda x: jnp.stack([x, x]), STATE)
    record = jax.eval_shape(jax.vmap(LEARNER.step), state, batch.taus[:, 0], batch.eval_taus,
                            batch.params)[1]
    history = jax.tree.map(lambda s: np.zeros((s.shape[0], 3) + s.shape[1:], s.dtype), record)
    io.save_skill(root / "skill.npz", LEARNER, STATE)
    io.save_checkpoint(root / "checkpoint.npz", LEARNER, 3, state, history, RUN)
    io.save_history(root / "history.npz", history, batch.params)
    return root, batch, state, history


@pytest.fixture
def short_dir():
    """A folder with a short path (a Unix socket's path has at most ~100 characters)."""
    path = tempfile.mkdtemp(prefix="rt")
    yield path
    shutil.rmtree(path)


def rewrite(src, dst, change):
    """Copy an .npz with ``change(name, array) -> array | None`` (None drops it)."""
    with np.load(src) as data:
        arrays = {k: change(k, data[k]) for k in data.files}
    np.savez(dst, **{k: v for k, v in arrays.items() if v is not None})


def filled(key, value):
    return lambda k, a: np.full_like(a, value) if k == key else a


def special(kind, path):
    """Make a ``kind`` of file at ``path`` (a device only where mknod is allowed)."""
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        os.mkdir(path)
    elif kind == "socket":
        socket.socket(socket.AF_UNIX).bind(path)
    elif kind == "symlink":
        open(path + ".target", "wb").close()
        os.symlink(path + ".target", path)
    else:
        try:
            os.mknod(path, stat.S_IFCHR | 0o600, os.makedev(1, 3))  # a /dev/null of its own
        except PermissionError:
            pytest.skip("mknod needs privileges here")


def loaders(files):
    root, batch, _, _ = files
    return {"load_skill": io.load_skill, "load_history": io.load_history,
            "load_checkpoint": lambda p: io.load_checkpoint(p, LEARNER, batch, RUN)}


def writers(files):
    root, batch, state, history = files
    return {"save_skill": lambda p: io.save_skill(p, LEARNER, STATE),
            "save_history": lambda p: io.save_history(p, history, batch.params),
            "save_checkpoint": lambda p: io.save_checkpoint(p, LEARNER, 3, state, history, RUN),
            "write_atomically": lambda p: io.write_atomically(p, lambda f: f.write(b"x"))}


SKILL_ARRAYS = [(f"state_{i}", v) for i in range(4) for v in (np.nan, np.inf, -np.inf)]
STATE_ARRAYS = [(f"state_{i}", v) for i in (0, 1, 2, 3) for v in (np.nan, np.inf, -np.inf)]


@pytest.mark.parametrize("key,value", SKILL_ARRAYS, ids=[f"{k}={v}" for k, v in SKILL_ARRAYS])
def test_a_skill_file_with_nan_or_inf_values_is_refused(files, tmp_path, key, value):
    bad = tmp_path / "bad.npz"
    rewrite(files[0] / "skill.npz", bad, filled(key, value))
    with pytest.raises(ValueError) as info:
        io.load_skill(bad)
    assert type(info.value) is ValueError and str(bad) in str(info.value)
    assert key in str(info.value) and ("NaN" if np.isnan(value) else "inf") in str(info.value)


@pytest.mark.parametrize("key,value", STATE_ARRAYS, ids=[f"{k}={v}" for k, v in STATE_ARRAYS])
def test_a_checkpoint_with_inf_in_the_state_is_refused(files, tmp_path, key, value):
    bad = tmp_path / "bad.npz"
    with np.load(files[0] / "checkpoint.npz") as data:
        if not np.issubdtype(data[key].dtype, np.floating):
            pytest.skip(f"{key} is not a float array")
    rewrite(files[0] / "checkpoint.npz", bad, filled(key, value))
    with pytest.raises(ValueError) as info:
        io.load_checkpoint(bad, LEARNER, files[1], RUN)
    assert type(info.value) is ValueError and str(bad) in str(info.value)
    assert key in str(info.value) and ("NaN" if np.isnan(value) else "inf") in str(info.value)


FOREIGN = [("skill.npz", "skill file"), ("checkpoint.npz", "checkpoint"),
           ("other", "not a history file"), ("tag", "jaxps-history-v1"),
           ("tag array", "jaxps-history-v1"), ("untagged+meta", "skill file")]


@pytest.mark.parametrize("what,says", FOREIGN, ids=[w for w, _ in FOREIGN])
def test_load_history_refuses_what_is_not_a_history_file(files, tmp_path, what, says):
    root = files[0]
    bad = root / what if what.endswith(".npz") else tmp_path / "bad.npz"
    if what == "other":
        np.savez(bad, weights=np.zeros(3), rollouts=np.zeros(3))
    elif what.startswith("tag"):
        tag = np.asarray("jaxps-skill-v3") if what == "tag" else np.asarray([1, 2])
        rewrite(root / "history.npz", bad, lambda k, a: tag if k == "format" else a)
    elif what == "untagged+meta":
        rewrite(root / "history.npz", bad, lambda k, a: None if k == "format" else a)
        with np.load(bad) as data:
            arrays = {k: data[k] for k in data.files}
        np.savez(bad, meta=np.asarray("{}"), **arrays)
    with pytest.raises(ValueError) as info:
        io.load_history(bad)
    assert str(bad) in str(info.value) and says in str(info.value), str(info.value)


def test_history_files_with_and_without_the_tag_load(files, tmp_path):
    root = files[0]
    tagged = io.load_history(root / "history.npz")
    assert "format" not in tagged and tagged["rollouts"].shape == (2, 3)
    rewrite(root / "history.npz", tmp_path / "old.npz", lambda k, a: None if k == "format" else a)
    assert sorted(io.load_history(tmp_path / "old.npz")) == sorted(tagged)


KINDS = ["fifo", "directory", "socket", "device"]
LOADS = [(k, f) for f in ("load_skill", "load_history", "load_checkpoint") for k in KINDS]


@pytest.mark.parametrize("kind,loader", LOADS, ids=[f"{f}-{k}" for k, f in LOADS])
def test_special_files_are_refused_without_being_read(files, short_dir, kind, loader):
    path = os.path.join(short_dir, "x.npz")
    special(kind, path)
    with alarm(10), pytest.raises(ValueError) as info:
        loaders(files)[loader](path)
    assert type(info.value) is ValueError and path in str(info.value), str(info.value)
    assert "not" in str(info.value)


WRITES = [(k, f) for f in ("save_skill", "save_history", "save_checkpoint", "write_atomically")
          for k in ["symlink", *KINDS]]


@pytest.mark.parametrize("kind,writer", WRITES, ids=[f"{f}-{k}" for k, f in WRITES])
def test_special_files_and_symlinks_are_not_written_over(files, short_dir, kind, writer):
    path = os.path.join(short_dir, "x.npz")
    special(kind, path)
    before = os.lstat(path)
    with pytest.raises(ValueError) as info:
        writers(files)[writer](path)
    assert type(info.value) is ValueError and path in str(info.value), str(info.value)
    assert "refusing to write over" in str(info.value)
    after = os.lstat(path)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    assert not [n for n in os.listdir(short_dir) if n.endswith(".tmp")]


def test_a_symlink_to_a_skill_file_is_read(files, short_dir):
    os.symlink(files[0] / "skill.npz", os.path.join(short_dir, "link.npz"))
    assert io.load_skill(os.path.join(short_dir, "link.npz"))[2]["format"] == io.SKILL_FORMAT


@contextlib.contextmanager
def alarm(seconds):
    """Fail (TimeoutError) instead of hanging, should a call block on a FIFO."""
    import signal

    def expire(signum, frame):
        raise TimeoutError(f"blocked for {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# name, age (s), locked by a live writer, kind -> removed by the next write
TEMPS = [(".skill.npz.abcd1234.tmp", 3600, False, "file", True),
         (".summary.json.x_y_z_12.tmp", 61, False, "file", True),
         (".skill.npz.abcd1234.tmp", 5, False, "file", False),
         (".skill.npz.abcd1234.tmp", 3600, True, "file", False),
         (".skill.npz.abcd1234.tmp", 3600, False, "symlink", False),
         (".skill.npz.abcd1234.tmp", 3600, False, "directory", False),
         ("skill.npz.abcd1234.tmp", 3600, False, "file", False),
         (".skill.npz.ABCD1234.tmp", 3600, False, "file", False),
         (".skill.npz.abc.tmp", 3600, False, "file", False),
         ("notes.tmp", 3600, False, "file", False)]


@pytest.mark.parametrize("name,age,locked,kind,removed", TEMPS,
                         ids=[f"{n}-{a}s-{'locked' if lk else 'free'}-{k}"
                              for n, a, lk, k, _ in TEMPS])
def test_stale_temporaries_are_removed_by_the_next_write(short_dir, name, age, locked, kind,
                                                         removed):
    path = os.path.join(short_dir, name)
    if kind == "file":
        open(path, "wb").close()
    else:
        special(kind, path)
    then = time.time() - age
    os.utime(path, (then, then), follow_symlinks=False)
    with contextlib.ExitStack() as stack:
        if locked:  # a live writer's: its own open file description holds the lock
            fcntl.flock(stack.enter_context(open(path, "rb")), fcntl.LOCK_EX)
        io.write_atomically(os.path.join(short_dir, "skill.npz"), lambda f: f.write(b"x"))
    assert os.path.lexists(path) is not removed
    left = {"skill.npz"} | ({name} if not removed else set())
    assert set(os.listdir(short_dir)) == left | ({name + ".target"} if kind == "symlink" else set())
