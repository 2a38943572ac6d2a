"""The σ₀/α rule of thumb (jaxps.hyperparameters) against NumPy and on a 1-D throw."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _throw import TOLERANCE, distance_gradient_numpy, make_throw
from _throw import reward as throw_reward

import jaxps
from jaxps.hyperparameters import error_slope


def test_error_slope_is_the_norm_of_the_numpy_gradient():
    task = make_throw()
    expected = np.linalg.norm(distance_gradient_numpy(task.theta_home))
    assert error_slope(task, jax.random.key(0)) == pytest.approx(expected, rel=1e-3)


A = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -0.5]])


def test_error_slope_is_the_median_over_tasks_of_the_numpy_gradient_norms():
    """error = ‖Aθ − τ‖: at θ = 0 its gradient −Aᵀτ/‖τ‖ has a norm that depends on τ."""
    task = jaxps.make_task("linear", task_low=[-1, -1], task_high=[1, 1],
                           theta_home=jnp.zeros(3), reward_threshold=-(0.02**2), sigma0=0.3,
                           reward=lambda theta, tau: (
                               -jnp.sum((A @ theta - tau) ** 2),
                               (jnp.linalg.norm(A @ theta - tau), jnp.bool_(False))))
    taus = np.asarray(task.sample_train(jax.random.key(3), 8), np.float64)
    norms = [np.linalg.norm(A.T @ tau) / np.linalg.norm(tau) for tau in taus]
    assert np.ptp(norms) > 0.1  # the median is not any one task's
    assert error_slope(task, jax.random.key(3)) == pytest.approx(np.median(norms), rel=1e-3)


def test_the_rule_is_its_equations():
    task = make_throw()
    s = jaxps.suggest_hyperparameters(task, jax.random.key(0))
    assert s.tolerance == pytest.approx(TOLERANCE)
    assert s.sigma0 == pytest.approx(3 * TOLERANCE / s.error_slope)
    assert s.alpha == pytest.approx(0.2 * TOLERANCE * s.error_slope)
    wider = jaxps.suggest_hyperparameters(task, jax.random.key(0), tolerance=2 * TOLERANCE)
    assert wider.sigma0 == pytest.approx(2 * s.sigma0) and wider.alpha == pytest.approx(2 * s.alpha)


def test_bad_inputs_name_the_argument():
    task = make_throw()
    with pytest.raises(TypeError, match="takes a Task"):
        jaxps.suggest_hyperparameters(jaxps.make_learner(task), jax.random.key(0))
    with pytest.raises(ValueError, match="tolerance"):
        jaxps.suggest_hyperparameters(task, jax.random.key(0), tolerance=-1.0)
    with pytest.raises(TypeError, match="n_tasks"):
        jaxps.suggest_hyperparameters(task, jax.random.key(0), n_tasks=2.5)
    flat = jaxps.make_task("flat", task_low=[0.0], task_high=[1.0], theta_home=jnp.zeros(2),
                           reward_threshold=-1e-4, sigma0=0.1,
                           reward=lambda theta, tau: (-(tau[0] ** 2), (tau[0], tau[0] < 0.01)))
    with pytest.raises(ValueError, match="does not change"):
        jaxps.suggest_hyperparameters(flat, jax.random.key(0))
    mostly_flat = jaxps.make_task(  # the error changes only for τ > 0.9: the median is 0
        "mostly-flat", task_low=[0.0], task_high=[1.0], theta_home=jnp.zeros(2),
        reward_threshold=-1e-4, sigma0=0.1,
        reward=lambda theta, tau: (0.0, (jnp.where(tau[0] > 0.9, theta[0], 0.0) + 1.0,
                                         jnp.bool_(False))))
    with pytest.raises(ValueError, match="does not change"):
        jaxps.suggest_hyperparameters(mostly_flat, jax.random.key(0))
    blown_up = jaxps.make_task(
        "blown-up", task_low=[0.0], task_high=[1.0], theta_home=jnp.zeros(2),
        reward_threshold=-1e-4, sigma0=0.1,
        reward=lambda theta, tau: (0.0, (jnp.inf + theta[0], jnp.bool_(False))))
    with pytest.raises(ValueError, match="not finite"):
        jaxps.suggest_hyperparameters(blown_up, jax.random.key(0))
    zero_threshold = jaxps.make_task("zero", task_low=[1.0], task_high=[3.0],
                                     theta_home=jnp.array([0.5, 4.0]), reward_threshold=0.0,
                                     sigma0=0.3, reward=throw_reward)
    with pytest.raises(ValueError, match="pass tolerance="):
        jaxps.suggest_hyperparameters(zero_threshold, jax.random.key(0))
    assert jaxps.suggest_hyperparameters(zero_threshold, jax.random.key(0),
                                         tolerance=TOLERANCE).sigma0 > 0


def test_the_rule_lets_ps_alone_solve_held_out_throws():
    """The thesis's plan with the rule's σ₀ and α, 40 throws, on seeds 1000–1007 (the rule's
    constants were chosen on seeds 0–7): PS alone hits ≥ 90 % of 20 held-out targets (median;
    printed beside the task's own σ₀ = 0.3 with the presets' α = 1e-3)."""
    task = make_throw()
    s = jaxps.suggest_hyperparameters(task, jax.random.key(0))
    config = jaxps.LearnerConfig(n_train_tasks=40, n_eval_tasks=20)
    learner = jaxps.make_learner(task, config=config)
    keys = jax.vmap(jax.random.key)(jnp.arange(1000, 1008))
    params = jaxps.make_params(learner, alpha=jnp.array([s.alpha, 1e-3]),
                               sigma0=jnp.array([s.sigma0, task.sigma0]))
    run = jax.jit(jax.vmap(jax.vmap(learner.run, in_axes=(0, None)), in_axes=(None, 0)))
    _, history = run(keys, params)
    held_out = np.median(np.asarray(history.eval_success_rate[:, :, -1]), axis=1)
    print("held-out success (median of 8 seeds): rule", held_out[0], "σ₀ 0.3, α 1e-3", held_out[1])
    assert held_out[0] >= 0.9
