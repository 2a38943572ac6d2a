"""σ₀ and α from a task's error slope at home: a rule of thumb for a new task.

For a reward R = −error² that succeeds at error ≤ tol (r_th = −tol², as the planar arm's),
given as ``(reward, (error, success))`` so that the error is in the task's units (with a
bare reward the error is −R, and ``tolerance`` must say what error succeeds):

    ‖J‖ = median over n sampled tasks τ of ‖∂error(θ; τ)/∂θ‖ at θ_home (central differences),
    σ₀  = 3 tol / ‖J‖       a search's first step moves the error by about three tolerances,
    α   = 0.1 · 2 tol ‖J‖   a tenth of the reward's slope at the success boundary,

so α σ₀ = 0.6 |r_th| (α of the thesis's Eq. 3.3b, in reward units per unit of ‖θ − θ_PS‖).
A larger α keeps redundant solutions nearer θ_PS (PS blurs them less) and costs rollouts;
an α above the reward's slope at the boundary keeps θ* out of the success region.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation
from jaxps.tasks.base import Task


class Suggestion(NamedTuple):
    """The rule's values (Python floats)."""

    sigma0: float  # θ's units
    alpha: float  # reward units per unit of ‖θ − θ_PS‖
    error_slope: float  # ‖J‖, the task error's units per unit of θ
    tolerance: float  # the error at r_th


def error_slope(task: Task, key: jax.Array, n_tasks: int = 8, step: float = 1e-3) -> float:
    """‖∂error/∂θ‖ at θ_home, the median over ``n_tasks`` training tasks: 2 F n rollouts."""
    n_tasks = validation.positive_int("n_tasks", n_tasks)
    step = validation.positive_float("step", step)
    num_params = task.num_params
    home = jnp.asarray(task.theta_home)
    offsets = step * jnp.eye(num_params, dtype=home.dtype)
    thetas = jnp.concatenate([home + offsets, home - offsets])  # (2F, F)

    def slope(tau):
        reward, info = task.rollout_reward(thetas, tau)
        error = info.error
        return (jnp.linalg.norm((error[:num_params] - error[num_params:]) / (2 * step)),
                jnp.any(jnp.isfinite(reward)))

    slopes, finite_reward = map(np.asarray, jax.lax.map(slope, task.sample_train(key, n_tasks)))
    if not finite_reward.any():
        raise ValueError(f"task {task.name!r}: the reward is not finite (NaN or ±inf, which "
                         f"ranks worst) at any of the {2 * num_params * n_tasks} rollouts "
                         "around θ_home; fix the reward before choosing σ₀ and α")
    finite = slopes[np.isfinite(slopes)]
    if finite.size == 0:
        raise ValueError(f"task {task.name!r}: the error is not finite around θ_home on "
                         f"{n_tasks} tasks; choose σ₀ and α by hand")
    median = float(np.median(finite))
    if not median > 0:
        raise ValueError(f"task {task.name!r}: the error does not change around θ_home "
                         f"(slopes {slopes}); choose σ₀ and α by hand")
    return median


def suggest_hyperparameters(task: Task, key: jax.Array, tolerance: float | None = None,
                            n_tasks: int = 8) -> Suggestion:
    """The rule above for ``task``; ``tolerance`` defaults to √|r_th| (R = −error²).

    Use it as ``make_params(learner, alpha=s.alpha, sigma0=s.sigma0)``.
    """
    if not isinstance(task, Task):
        raise TypeError(f"suggest_hyperparameters takes a Task, got {type(task).__name__}")
    if tolerance is None:
        if not task.reward_threshold < 0:
            raise ValueError(f"task {task.name!r} has r_th = {task.reward_threshold:g}, not "
                             "−tolerance²: pass tolerance= (the error that succeeds)")
        tolerance = float(np.sqrt(-task.reward_threshold))
    tolerance = validation.positive_float("tolerance", tolerance)
    slope = error_slope(task, key, n_tasks)
    return Suggestion(sigma0=3.0 * tolerance / slope, alpha=0.2 * tolerance * slope,
                      error_slope=slope, tolerance=tolerance)
