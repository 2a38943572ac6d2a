"""The select skill (``jaxps.skills.select``, ``make_learner``'s default) against a plain
NumPy reading of its rule: each base's prequential error, the form that predicts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxps import make_task, skills
from jaxps.skills.select import DEFAULT_BASES

LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
TASK = make_task("plane", LOW, HIGH, np.zeros(3), -1e-4, 0.1,
                 reward=lambda theta, tau: -jnp.sum((theta - jnp.r_[tau, 0.0]) ** 2))
A = np.array([[0.5, -1.0], [0.2, 0.3], [1.0, 0.1]])


def learned(skill, taus, offsets):
    """The skill's state after each pair, in order (one scan): a pytree with a leading
    axis of the pairs."""
    params = skill.default_params

    def step(state, pair):
        state = skill.update(state, *pair, params)
        return state, state

    state = skill.init(jax.random.key(0), params)
    pairs = (jnp.asarray(taus, jnp.float32), jnp.asarray(offsets, jnp.float32))
    return jax.jit(lambda s, p: jax.lax.scan(step, s, p)[1])(state, pairs)


def reference_rule(taus, offsets, decay):
    """(errors after each pair (n, B), form after each pair (n,)): every base learns every
    pair after predicting it; e_b ← λ e_b + (1 − λ) mean (pred − y)², the first pair's
    error as it is; the form is the base of the least error (the first of equals)."""
    bases = [skills.make(spec["name"], TASK, **{k: v for k, v in spec.items() if k != "name"})
             for spec in DEFAULT_BASES]
    states = [b.init(k, b.default_params) for b, k in
              zip(bases, jax.random.split(jax.random.key(0), len(bases)), strict=True)]
    errors, out_e, out_f = np.zeros(len(bases)), [], []
    for i, (tau, y) in enumerate(zip(taus, offsets, strict=True)):
        t = jnp.asarray(tau, jnp.float32)
        preds = np.array([np.asarray(b.predict(s, t), np.float64)
                          for b, s in zip(bases, states, strict=True)])
        e = np.mean((preds - y) ** 2, axis=1)
        errors = e if i == 0 else decay * errors + (1 - decay) * e
        form = int(np.argmin(errors))
        states = [b.update(s, t, jnp.asarray(y, jnp.float32), b.default_params)
                  for b, s in zip(bases, states, strict=True)]
        out_e.append(errors)
        out_f.append(form)
    return np.array(out_e), np.array(out_f)


@pytest.mark.parametrize("decay", [0.7, 0.0])
def test_errors_and_form_follow_the_rule(rng, decay):
    taus = rng.uniform(LOW, HIGH, (14, 2))
    offsets = np.tanh(taus @ A.T * 1.5) + 0.05 * rng.normal(size=(14, 3))
    skill = skills.make("select", TASK, error_decay=decay)
    states = learned(skill, taus, offsets)
    want_e, want_f = reference_rule(taus, offsets, decay)
    np.testing.assert_allclose(states.errors, want_e, rtol=2e-2, atol=1e-5)  # eager vs jit
    np.testing.assert_array_equal(jax.vmap(skill.form)(states), want_f)
    last = jax.tree.map(lambda x: x[-1], states)
    tau = jnp.asarray([0.2, 1.1], jnp.float32)
    base = skills.make(**DEFAULT_BASES[int(want_f[-1])], task=TASK)
    want = base.predict(last.bases[int(want_f[-1])], tau)
    np.testing.assert_allclose(skill.predict(last, tau), want, rtol=1e-6, atol=1e-6)
    assert int(last.n_updates) == 14 and int(skill.form(last)) == want_f[-1]


@pytest.mark.parametrize("degree", [1, 2])
def test_an_exact_polynomial_map_is_predicted_by_that_polynomial(rng, degree):
    """θ* an exact affine (quadratic) map of τ: after 40 pairs (the early misses of every
    fit decayed, λ_e = 0.7) the form is the polynomial of that degree and PS predicts new
    tasks to 1e-3."""
    def solution(taus):
        y = taus @ A.T
        return y + (0.0 if degree == 1 else 0.3 * taus[:, :1] * taus[:, 1:])

    taus = rng.uniform(LOW, HIGH, (40, 2))
    skill = skills.make("select", TASK)
    last = jax.tree.map(lambda x: x[-1], learned(skill, taus, solution(taus)))
    assert DEFAULT_BASES[int(skill.form(last))] == {"name": "polynomial", "degree": degree}
    new = rng.uniform(LOW, HIGH, (5, 2))
    got = jax.vmap(lambda t: skill.predict(last, t))(jnp.asarray(new, jnp.float32))
    np.testing.assert_allclose(got, solution(new), atol=1e-3)


def test_vmapped_equals_one_by_one(rng):
    skill = skills.make("select", TASK)
    taus = rng.uniform(LOW, HIGH, (3, 6, 2))
    offsets = rng.normal(size=(3, 6, 3))
    batched = jax.vmap(lambda t, y: learned(skill, t, y))(taus, offsets)
    for i in range(3):
        one = learned(skill, taus[i], offsets[i])
        np.testing.assert_allclose(batched.errors[i], one.errors, rtol=1e-4)
        np.testing.assert_array_equal(batched.n_updates[i], one.n_updates)


@pytest.mark.parametrize("options, needle", [
    ({"error_decay": 1.0}, "error_decay must be in"),
    ({"bases": []}, "select bases must be a list"),
    ({"bases": [{"name": "tiled"}]}, "cannot be a base"),
    ({"bases": ["elm"]}, "each is a skill spec"),
    ({"bases": [{"name": "no-such-skill"}]}, "no-such-skill"),
])
def test_bad_settings_are_refused_by_name(options, needle):
    with pytest.raises(ValueError, match=needle):
        skills.make("select", TASK, **options)


def test_the_default_learner_selects_and_records_its_form():
    from _tiny import CONFIG
    from _tiny import TASK as ARM

    from jaxps import make_learner, make_params

    learner = make_learner(ARM, config=CONFIG)
    assert learner.skill.name == "select"
    _, hist = jax.jit(learner.run)(jax.random.key(0), make_params(learner, ridge=1e-4))
    forms = np.asarray(hist.skill_form)
    assert forms.shape == (CONFIG.n_train_tasks,)
    assert np.all((forms >= 0) & (forms < len(DEFAULT_BASES)))
