"""Servo tracking of joint trajectories in MuJoCo, on two backends with one signature.

``track(q_des (T, nu)) -> (site (T, 3), penetration (T,), qpos (T, nq))``: starting from a
fixed state, the position servos get q_des[t] as their targets for step t; entry t of the
trace is the pose AFTER step t (hand position of a site, deepest penetration over all
contacts, 0 without contact, and the joint angles).

* ``mjx_tracker``: MJX's JAX backend, a ``lax.scan`` of ``mjx.step``; vmappable, for GPUs.
* ``c_tracker``: MuJoCo's C engine through ``mujoco.rollout`` (a persistent thread pool,
  one ``MjData`` per thread) called by ``jax.pure_callback`` once for every rollout of a
  batch, however the caller vmaps (``jaxps.tasks.callback.host_map``); for CPUs. The hand
  position and the contact distance come out of the same call as model sensors
  (``framepos`` of the site; ``contact`` with ``reduce="mindist"``), never from a Python
  loop over steps. Results do not depend on the number of threads.

Both engines report a pose of step t from the ``forward`` pass that runs BEFORE step t's
integration (MJX's ``data.site_xpos`` after ``mjx.step`` and C's ``sensordata`` alike),
one step behind ``qpos``. Reading them naively compares the hand before the last step with
the joint angles after it, which is what made MJX and C look 2–6 mm apart under Euler (and
seemingly close under RK4, whose last stage evaluates near the end of the step). Here both
read the pose after step t: both step once more with the last control and read the
poses of steps 1 … T (MJX's program then holds one copy of ``mjx.step`` and no separate
``mjx.forward``, which would double its compile). Then the engines agree to ~3e-6 rad
(0.6 µm at the hand) under the model's Euler integrator, which MuJoCo integrates with
implicit joint damping (``eulerdamp``) on both engines; Euler is kept as the cheapest
integrator (RK4 costs 3.5× per step on the C engine and 4× in MJX, for no agreement
gained).
"""

from __future__ import annotations

import atexit
import os
import threading
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps.tasks.callback import host_map

SENSORS = """
  <sensor>
    <framepos name="jaxps_site_pos" objtype="site" objname="{site}"/>
    <contact name="jaxps_contact" data="found dist" reduce="mindist" num="1"/>
  </sensor>
"""


def mjx_tracker(mj_model, qpos0, site: int):
    """``track`` on MJX (JAX backend) for ``mj_model`` from rest at ``qpos0`` (nq,).

    ``track`` is jitted: JAX caches its trace, so Python traces MJX once per shape of
    ``q_des`` (a trace of ``mjx.step`` takes seconds); each vmap and call site still
    batches the traced program.
    """
    from mujoco import mjx

    mx = mjx.put_model(mj_model, impl="jax")
    # mjx.step runs forward itself: the rest state needs qpos only (an eager
    # mjx.forward here would dispatch op by op, ~90 s on a CPU).
    d0 = mjx.make_data(mx, impl="jax").replace(qpos=jnp.asarray(qpos0))

    def pose(d):
        return d.site_xpos[site], jnp.max(jnp.maximum(-d._impl.contact.dist, 0.0))

    @jax.jit
    def track(q_des):
        def step(d, q):
            d_next = mjx.step(mx, d.replace(ctrl=q))
            return d_next, (*pose(d_next), d_next.qpos)  # the pose here is before the step

        # T + 1 steps, the last control repeated: step t + 1's forward pass gives the pose
        # after step t, and the program holds one copy of mjx.step and none of mjx.forward
        _, (site_pos, pen, qpos) = jax.lax.scan(step, d0, jnp.concatenate([q_des, q_des[-1:]]))
        return site_pos[1:], pen[1:], qpos[:-1]

    return track


class _Pool:
    """A persistent ``mujoco.rollout.Rollout`` pool with one MjData per thread."""

    def __init__(self, mj_model, threads: int):
        import mujoco
        from mujoco import rollout

        self.model = mj_model
        self.threads = threads or os.cpu_count() or 1
        self.datas = [mujoco.MjData(mj_model) for _ in range(self.threads)]
        self.pool = rollout.Rollout(nthread=self.threads)
        self.lock = threading.Lock()  # one batch at a time on these MjData
        atexit.register(self.pool.close)

    def run(self, state0, controls):
        with self.lock:
            return self.pool.rollout(self.model, self.datas, state0, controls)


class CRollout(NamedTuple):
    """The bare C-engine call of ``c_tracker`` (what ``benchmarks/throughput.py`` times)."""

    run: Callable  # controls (R, T, nu) -> (state (R, T + 1, nstate), sensors (R, T + 1, 5))
    threads: int
    nq: int


def c_rollout(mj_model_xml: str, qpos0, site_name: str, threads: int = 0) -> CRollout:
    """MuJoCo's C engine from rest at ``qpos0``, with the site and contact sensors added.

    ``run`` steps T + 1 times (the last control repeated), so that the sensors, which
    MuJoCo evaluates before each step, also see the pose after step T.
    """
    import mujoco

    xml = mj_model_xml.replace("</mujoco>", SENSORS.format(site=site_name) + "</mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    pool = _Pool(model, threads)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos0)
    mujoco.mj_forward(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty((1, mujoco.mj_stateSize(model, spec)))
    mujoco.mj_getState(model, data, state0[0], spec)

    def run(controls):
        controls = np.concatenate([controls, controls[:, -1:]], axis=1)
        return pool.run(state0, np.ascontiguousarray(controls, np.float64))

    return CRollout(run, pool.threads, model.nq)


def c_tracker(mj_model_xml: str, qpos0, site_name: str, threads: int = 0):
    """``track`` on MuJoCo's C engine (``mujoco.rollout`` through ``jax.pure_callback``).

    Args:
        mj_model_xml: the model's XML (sensors for the site and the contacts are added).
        qpos0: (nq,) rest state.
        site_name: the site whose position is traced.
        threads: rollout threads (0: all cores); results are identical for any count.
    """
    engine = c_rollout(mj_model_xml, qpos0, site_name, threads)
    nq = engine.nq

    def host(controls):  # (R, T, nu) for every rollout of the batch
        state, sensors = engine.run(controls)
        site_pos, found, dist = sensors[:, 1:, 0:3], sensors[:, 1:, 3], sensors[:, 1:, 4]
        pen = np.maximum(-np.where(found > 0, dist, 0.0), 0.0)
        return site_pos, pen, state[:, :-1, 1:1 + nq]

    def track(q_des):
        t = q_des.shape[-2]
        shapes = (jax.ShapeDtypeStruct((t, 3), jnp.float32),
                  jax.ShapeDtypeStruct((t,), jnp.float32),
                  jax.ShapeDtypeStruct((t, nq), jnp.float32))
        return host_map(host, shapes, (q_des,), (2,))

    return track
