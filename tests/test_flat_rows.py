"""``mujoco_sim.flat_rows``: a function of one row applied to every row of a batch, with
every enclosing vmap folded into the rows; compared with NumPy, traced once."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxps.tasks.mujoco_sim import flat_rows

TRACES: list = []


@jax.jit
def one(q):  # (T, 2) -> ((T,), ()): a running sum of sin of one row, and its last value
    TRACES.append(q.shape)  # Python runs this only when JAX traces it
    s = jnp.cumsum(jnp.sin(q[:, 0]) * q[:, 1])
    return s, s[-1]


def one_np(q):
    s = np.cumsum(np.sin(q[:, 0]) * q[:, 1])
    return s, s[-1]


ROWS = flat_rows("test_rows", one)


def row(q):
    return tuple(out[0] for out in ROWS(q[None]))


def test_nested_vmaps_while_loop_and_scan_equal_numpy_row_by_row():
    """vmap over a non-leading axis, a vmap inside, a while loop whose trip count differs
    between learners and a scan: every row's result is NumPy's of that row."""
    x = np.asarray(jax.random.normal(jax.random.key(0), (5, 3, 4, 7, 2)), np.float32)
    # x[a, l, r]: a scanned over, l learners (vmapped, axis 1), r rows (vmapped, axis 2)

    def learner(xs, n):  # xs (A, R, T, 2): n + 1 passes of a while loop, then a scan
        def body(c):
            i, acc = c
            s, last = jax.vmap(row)(xs[0] * (1.0 + i))
            return i + 1, acc + s.sum() + last.sum()

        _, acc = jax.lax.while_loop(lambda c: c[0] <= n, body, (0.0, 0.0))
        _, (s, last) = jax.lax.scan(lambda c, a: (c, jax.vmap(row)(a)), 0.0, xs)
        return acc, s, last

    n = jnp.arange(3.0)  # learner k loops k + 1 times
    acc, s, last = jax.jit(jax.vmap(learner, in_axes=(1, 0)))(x, n)
    for k in range(3):
        passes = [one_np(x[0, k, r] * (1.0 + i)) for i in range(k + 1) for r in range(4)]
        np.testing.assert_allclose(acc[k], sum(ps.sum() + pl for ps, pl in passes), rtol=1e-5)
        for a in range(5):
            for r in range(4):
                want_s, want_last = one_np(x[a, k, r])
                np.testing.assert_allclose(s[k, a, r], want_s, rtol=1e-5, atol=1e-6)
                np.testing.assert_allclose(last[k, a, r], want_last, rtol=1e-5, atol=1e-6)
    # an unbatched call, eagerly
    s0, last0 = ROWS(x[0, 0])
    np.testing.assert_allclose(s0, np.stack([one_np(q)[0] for q in x[0, 0]]), rtol=1e-5)


def test_one_is_traced_once_whatever_the_vmaps_and_call_sites():
    """Shapes, a jaxpr with two call sites under three vmaps, its compile and a second
    program's trace the row function at most twice (for the shapes, and in the lowering's
    context), never per vmap level or call site; the jaxpr holds the primitive at each
    call site, on the rows of every enclosing vmap."""
    TRACES.clear()
    q = jnp.ones((6, 4, 3, 9, 2))

    def program(q):
        s, _ = jax.vmap(jax.vmap(jax.vmap(row)))(q)
        _, last = jax.vmap(jax.vmap(row))(q[0] * 2.0)
        return s.sum() + last.sum()

    jax.eval_shape(program, q)
    jaxpr = jax.make_jaxpr(program)(q)
    jax.jit(program).lower(q).compile()
    jax.jit(lambda q: program(q + 1.0)).lower(q).compile()
    assert TRACES in ([(9, 2)], [(9, 2), (9, 2)])
    assert [e.primitive.name for e in jaxpr.jaxpr.eqns].count("test_rows") == 2
    shapes = [e.invars[0].aval.shape for e in jaxpr.jaxpr.eqns if e.primitive.name == "test_rows"]
    assert shapes == [(72, 9, 2), (12, 9, 2)]  # every vmap folded into the rows
