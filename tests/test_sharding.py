"""Learners sharded over 4 simulated CPU devices equal the 1-device run (subprocess); with
no more learners than devices, bit for bit."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax, jax.numpy as jnp, numpy as np
    import sys
    sys.path.insert(0, {tests!r})
    from _tiny import LEARNER as learner
    from jaxps import make_batch, make_params, run_batch
    assert jax.device_count() == 4
    batch = make_batch(learner, 0, 3, make_params(learner, alpha=jnp.array([0.0, 1e-3]),
                                                 ridge=1e-4, sigma0=0.1))  # 6 learners
    batch = jax.tree.map(lambda x: x[:5], batch)  # 5 learners: not a multiple of 4 devices
    s1, h1, _ = run_batch(learner, batch, 3, progress=None)
    s4, h4, _ = run_batch(learner, batch, 3, progress=None, devices="all")
    s2, h2, _ = run_batch(learner, batch, 3, progress=None, devices=2)
    for h in (h4, h2):
        assert h.rollouts.shape == (5, 6), h.rollouts.shape
        np.testing.assert_array_equal(h.rollouts, h1.rollouts)
        np.testing.assert_array_equal(h.consolidated, h1.consolidated)
        np.testing.assert_allclose(h.r_opt, h1.r_opt, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(h.eval_error, h1.eval_error, rtol=1e-3, atol=1e-5)
    w1, w4 = np.asarray(s1.ps.w_out), np.asarray(s4.ps.w_out)
    assert w4.shape == w1.shape == (5, 4, 8)
    assert np.max(np.abs(w4 - w1)) <= 1e-2 * max(1.0, np.max(np.abs(w1)))
    for n, device_counts in ((2, ("all", 2)), (3, ("all",))):  # learners <= devices:
        few = jax.tree.map(lambda x: x[:n], batch)                # bit for bit
        sf, hf, _ = run_batch(learner, few, 3, progress=None)
        for devices in device_counts:
            sd, hd, _ = run_batch(learner, few, 3, progress=None, devices=devices)
            for f in hf._fields:
                np.testing.assert_array_equal(getattr(hd, f), getattr(hf, f), err_msg=f)
            for a, b in zip(jax.tree.leaves(sd.ps), jax.tree.leaves(sf.ps), strict=True):
                np.testing.assert_array_equal(a, b)
    try:
        run_batch(learner, batch, 3, progress=None, devices=8)
    except ValueError as err:
        assert "devices=8" in str(err)
    else:
        raise AssertionError("8 devices should not be accepted")
    print("SHARDING OK")
""")


def test_sharded_batch_equals_single_device():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    script = SCRIPT.replace("{tests!r}", repr(os.path.dirname(__file__)))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, env=env)
    assert "SHARDING OK" in proc.stdout, proc.stderr[-3000:]
