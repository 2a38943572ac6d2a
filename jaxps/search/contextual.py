"""Contextual CMA-ES (C-CMA-ES): Abdolmaleki, Price, Lau, Reis & Neumann, "Contextual
Covariance Matrix Adaptation Evolutionary Strategies", IJCAI 2017, pp. 1378-1385.

A contextual search learns one parameter vector θ (n,) per context s (n_s,) at once. The
search distribution is a linear-Gaussian policy over θ given s,

    π(θ | s) = N(θ | Aᵀφ(s), σ² C),    A (n_φ, n), C (n, n), σ > 0,            (1)

with context features φ(s): ``"affine"`` (1, s) (n_φ = 1 + n_s, the default) or
``"quadratic"`` (1, s, s_j s_k for j <= k). The caller samples the contexts s_i of a
generation (the algorithm does not choose them), ``ask`` draws θ_i ~ π(· | s_i), the caller
scores R_i = R(θ_i, s_i) (maximized) and ``tell`` updates (A, σ, C) from the λ triples:

    V(s) = ψ(s)ᵀβ,  β = argmin_β Σ_i (R_i − ψ(s_i)ᵀβ)² + γ‖β‖²    (baseline, ψ quadratic) (2)
    rank the advantages R_i − V(s_i); w_(k) = ln(μ + ½) − ln k for the k-th best, k <= μ
    = ⌊λ/2⌋, 0 for the rest, Σ w = 1; μ_w = 1 / Σ w²                                   (3)
    A' = argmin_A Σ_i w_i ‖θ_i − Aᵀφ(s_i)‖² + γ‖A‖²  = (ΦᵀWΦ + γI)⁻¹ ΦᵀWΘ              (4)
    y_i = (θ_i − Aᵀφ(s_i)) / σ,   y_w = Σ_i v_i (A' − A)ᵀφ(s_i) / σ                    (5)
    p_σ ← (1 − c_σ) p_σ + √(c_σ(2 − c_σ) μ_w) C^(−½) y_w                               (6)
    h_σ = 1[‖p_σ‖ / √(1 − (1 − c_σ)^(2(g+1))) < (1.4 + 2/(n + 1)) χ_n]
    p_c ← (1 − c_c) p_c + h_σ √(c_c(2 − c_c) μ_w) y_w                                   (7)
    C ← (1 − c_1 − c_μ + (1 − h_σ) c_1 c_c (2 − c_c)) C + c_1 p_c p_cᵀ + c_μ Σ_i w_i y_i y_iᵀ (8)
    σ ← σ exp((c_σ / d_σ)(‖p_σ‖ / χ_n − 1))                                             (9)

(6)-(9) are CMA-ES's (Hansen, "The CMA Evolution Strategy: A Tutorial", 2016, Eqs. 43-47)
with the mean shift m' − m replaced by the shift of the policy's mean at the samples'
contexts (5). With ``mean_shift="weighted"`` (the default) v = w: the shift at the
selection-weighted mean feature Σ w_i φ(s_i), which with the intercept feature equals
Σ_i w_i y_i (the weighted residuals of (4) sum to zero), so under random selection it is
N(0, C/μ_w) exactly as in CMA-ES. ``"uniform"`` (v_i = 1/N, the shift at the samples' mean
context) is what BOLeRo's ``CCMAESOptimizer`` (rock-learning/bolero) does.

Constants: as CMA-ES's defaults (Hansen 2016, Table 1) with the dimension d = n + n_s in
place of n, as the paper proposes (the linear policy has more parameters than a mean):
c_σ = (μ_w + 2)/(d + μ_w + 5), d_σ = 1 + 2 max(0, √((μ_w − 1)/(d + 1)) − 1) + c_σ
+ ln(n_s + 1), c_c = (4 + μ_w/d)/(d + 4 + 2μ_w/d), c_1 = 2/((d + 1.3)² + μ_w),
c_μ = min(1 − c_1, 2(μ_w − 2 + 1/μ_w)/((d + 2)² + μ_w)). The + ln(n_s + 1) in d_σ is
BOLeRo's. χ_n = E‖N(0, I_n)‖ ≈ √n (1 − 1/(4n) + 1/(21n²)) and the h_σ threshold keep n:
p_σ lives in R^n, and under random selection ‖p_σ‖ has χ_n's law, not χ_d's.
Default population (BOLeRo's default, whose docstring cites the paper):
λ = 4 + ⌊3 ln(n + n_s)⌋ (1 + 2 n_s).

The baseline is fitted on the contexts standardized by their batch mean and std (the same
quadratic span, better conditioned in float32); both regressions are solved as augmented
least squares, never through normal equations. Non-finite rewards rank worst and are left
out of the baseline fit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxps import validation

FEATURES = ("affine", "quadratic")
MEAN_SHIFTS = ("weighted", "uniform")
DEFAULT_RIDGE = 1e-10  # γ of (2) and (4): BOLeRo's setting in its C-CMA-ES benchmark


class ContextualCMAESParams(NamedTuple):
    """Hyperparameters (vmappable); defaults from ``default_params``."""

    c_sigma: jax.Array  # () cumulation of p_σ, Eq. (6)
    d_sigma: jax.Array  # () damping of σ, Eq. (9)
    c_c: jax.Array  # () cumulation of p_c, Eq. (7)
    c_1: jax.Array  # () rank-one learning rate, Eq. (8)
    c_mu: jax.Array  # () rank-μ learning rate, Eq. (8)
    ridge: jax.Array  # () γ of the baseline (2) and the policy regression (4)


class ContextualCMAESState(NamedTuple):
    """Search distribution (1) and its evolution paths (the scan carry)."""

    a: jax.Array  # (n_φ, n) policy mean weights A: mean θ = Aᵀφ(s)
    sigma: jax.Array  # () step size σ
    cov: jax.Array  # (n, n) C
    eig_b: jax.Array  # (n, n) eigenvectors B of C (columns)
    eig_d: jax.Array  # (n,) √eigenvalues D of C: C = B diag(D²) Bᵀ
    p_sigma: jax.Array  # (n,) conjugate evolution path p_σ
    p_c: jax.Array  # (n,) evolution path p_c
    generation: jax.Array  # () int32, tells so far (g)


class ContextualCMAES(NamedTuple):
    """C-CMA-ES as pure functions closed over its static sizes.

    Attributes:
        init: (key, mean, sigma0, params=None) -> state; ``mean`` is θ₀ (n,) (a policy
            constant in s) or A₀ (n_φ, n); C₀ = I.
        ask: (key, state, contexts (λ, n_s), params=None) -> (thetas (λ, n), state),
            θ_i ~ N(Aᵀφ(s_i), σ²C).
        tell: (key, contexts (λ, n_s), thetas (λ, n), rewards (λ,), state, params=None)
            -> state; maximizes the rewards, non-finite ones rank worst.
        mean: (state, context (n_s,)) -> (n,) the policy's mean Aᵀφ(s).
        phi: (contexts (..., n_s)) -> (..., n_φ) the context features φ.
    """

    num_dims: int
    num_context: int
    num_features: int
    pop_size: int
    mu: int
    features: str
    mean_shift: str
    weights: np.ndarray  # (λ,) w_(k) of the k-th best sample, Eq. (3)
    default_params: ContextualCMAESParams
    init: Callable[..., ContextualCMAESState]
    ask: Callable[..., tuple[jax.Array, ContextualCMAESState]]
    tell: Callable[..., ContextualCMAESState]
    mean: Callable[[ContextualCMAESState, jax.Array], jax.Array]
    phi: Callable[[jax.Array], jax.Array]


def default_pop_size(n_params: int, n_context: int) -> int:
    """λ = 4 + ⌊3 ln(n + n_s)⌋ (1 + 2 n_s) (BOLeRo's default for C-CMA-ES)."""
    return 4 + int(math.floor(3 * math.log(n_params + n_context))) * (1 + 2 * n_context)


def num_features(n_context: int, features: str = "affine") -> int:
    """n_φ: 1 + n_s (affine) or 1 + n_s + n_s(n_s + 1)/2 (quadratic)."""
    if features not in FEATURES:
        raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
    quad = n_context * (n_context + 1) // 2 if features == "quadratic" else 0
    return 1 + n_context + quad


def context_features(contexts: jax.Array, features: str = "affine") -> jax.Array:
    """φ(s) for contexts (..., n_s): (..., n_φ), columns (1, s, [s_j s_k, j <= k])."""
    one = jnp.ones((*contexts.shape[:-1], 1), contexts.dtype)
    parts = [one, contexts]
    if features == "quadratic":
        j, k = np.triu_indices(contexts.shape[-1])
        parts.append(contexts[..., j] * contexts[..., k])
    return jnp.concatenate(parts, axis=-1)


def rank_weights(pop_size: int) -> np.ndarray:
    """w_(k) = ln(μ + ½) − ln k for k <= μ = ⌊λ/2⌋, 0 beyond; Σ w = 1 (Eq. 3). (λ,)"""
    mu = pop_size // 2
    w = np.zeros(pop_size)
    w[:mu] = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    return w / w.sum()


def default_params(n_params: int, n_context: int, weights: np.ndarray,
                   ridge: float = DEFAULT_RIDGE) -> ContextualCMAESParams:
    """CMA-ES's default constants (Hansen 2016, Table 1) at d = n + n_s, and BOLeRo's
    + ln(n_s + 1) in d_σ. ``weights``: (λ,) from ``rank_weights``."""
    d = n_params + n_context
    mu_w = 1.0 / float(np.sum(weights**2))
    c_sigma = (mu_w + 2) / (d + mu_w + 5)
    d_sigma = (1 + 2 * max(0.0, math.sqrt((mu_w - 1) / (d + 1)) - 1) + c_sigma
               + math.log(n_context + 1))
    c_c = (4 + mu_w / d) / (d + 4 + 2 * mu_w / d)
    c_1 = 2 / ((d + 1.3) ** 2 + mu_w)
    c_mu = min(1 - c_1, 2 * (mu_w - 2 + 1 / mu_w) / ((d + 2) ** 2 + mu_w))
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float64 under jax.enable_x64
    return ContextualCMAESParams(*(jnp.asarray(v, dtype) for v in
                                   (c_sigma, d_sigma, c_c, c_1, c_mu, ridge)))


def expected_norm(n: int) -> float:
    """χ_n = E‖N(0, I_n)‖ ≈ √n (1 − 1/(4n) + 1/(21n²)) (Hansen 2016)."""
    return math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))


def weighted_ridge(x: jax.Array, y: jax.Array, row_weights: jax.Array, gamma) -> jax.Array:
    """argmin_B Σ_i r_i ‖y_i − Bᵀx_i‖² + γ‖B‖²_F for x (N, P), y (N, Q), r (N,) >= 0:
    (P, Q), as least squares on [√r x; √γ I] B = [√r y; 0] (no normal equations)."""
    p = x.shape[1]
    sw = jnp.sqrt(row_weights)[:, None]
    xa = jnp.concatenate([sw * x, jnp.sqrt(gamma) * jnp.eye(p, dtype=x.dtype)])
    ya = jnp.concatenate([sw * y, jnp.zeros((p, y.shape[1]), y.dtype)])
    return jnp.linalg.lstsq(xa, ya)[0]


def advantages(contexts: jax.Array, rewards: jax.Array, gamma,
               baseline: str = "quadratic") -> jax.Array:
    """R_i − V(s_i) with the ridge baseline (2) fitted on the finite rewards; −inf where
    R_i is not finite. contexts (N, n_s), rewards (N,) -> (N,)."""
    finite = jnp.isfinite(rewards)
    r = jnp.where(finite, rewards, 0.0)
    f = finite.astype(contexts.dtype)
    count = jnp.maximum(jnp.sum(f), 1.0)
    center = f @ contexts / count
    scale = jnp.sqrt(f @ (contexts - center) ** 2 / count)
    z = (contexts - center) / jnp.where(scale > 0, scale, 1.0)
    psi = context_features(z, baseline)
    beta = weighted_ridge(psi, r[:, None], f, gamma)
    return jnp.where(finite, r - psi @ beta[:, 0], -jnp.inf)


def _eig(cov: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Symmetrized C, its eigenvectors B and √eigenvalues D.

    The eigenvalues are floored at eps · max eigenvalue (eps of C's dtype): below that
    ``eigh`` resolves nothing (in float32 it returns ~1e-8-relative noise, often negative,
    once C's condition number passes ~1e7), and a D near zero makes C^(−½) y_w of Eq. (6)
    explode and σ overflow to inf (then NaN)."""
    cov = (cov + cov.T) / 2
    evals, evecs = jnp.linalg.eigh(cov)
    floor = jnp.maximum(jnp.finfo(cov.dtype).eps * jnp.max(evals), jnp.finfo(cov.dtype).tiny)
    return cov, evecs, jnp.sqrt(jnp.maximum(evals, floor))


def adapt(state: ContextualCMAESState, y: jax.Array, w: jax.Array, y_w: jax.Array,
          params: ContextualCMAESParams) -> ContextualCMAESState:
    """Evolution paths, covariance and step size, Eqs. (6)-(9).

    Args:
        state: the distribution the samples were drawn from (its A is not changed here).
        y: (N, n) steps y_i = (θ_i − Aᵀφ(s_i)) / σ. w: (N,) selection weights.
        y_w: (n,) mean shift of Eq. (5). params: the constants.
    """
    n = y.shape[1]
    mu_w = 1.0 / jnp.sum(w**2)
    c_s, c_c, c_1, c_mu = params.c_sigma, params.c_c, params.c_1, params.c_mu
    inv_sqrt_y = state.eig_b @ ((state.eig_b.T @ y_w) / state.eig_d)  # C^(−½) y_w
    p_sigma = (1 - c_s) * state.p_sigma + jnp.sqrt(c_s * (2 - c_s) * mu_w) * inv_sqrt_y
    norm = jnp.linalg.norm(p_sigma)
    chi_n = expected_norm(n)
    g = state.generation.astype(y.dtype) + 1
    h_sigma = (norm / jnp.sqrt(1 - (1 - c_s) ** (2 * g))
               < (1.4 + 2 / (n + 1)) * chi_n).astype(y.dtype)
    p_c = (1 - c_c) * state.p_c + h_sigma * jnp.sqrt(c_c * (2 - c_c) * mu_w) * y_w
    rank_mu = (w[:, None] * y).T @ y
    decay = 1 - c_1 - c_mu + (1 - h_sigma) * c_1 * c_c * (2 - c_c)
    cov = decay * state.cov + c_1 * jnp.outer(p_c, p_c) + c_mu * rank_mu
    cov, eig_b, eig_d = _eig(cov)
    sigma = state.sigma * jnp.exp(c_s / params.d_sigma * (norm / chi_n - 1))
    return state._replace(sigma=sigma, cov=cov, eig_b=eig_b, eig_d=eig_d, p_sigma=p_sigma,
                          p_c=p_c, generation=state.generation + 1)


def _check(name: str, value, shape: tuple[int, ...], finite: bool = True,
           concrete: bool = False):
    """``value`` as an array of ``shape``: tracers are checked for shape only, JAX arrays
    for shape (and with ``concrete`` for finite values too: a host check, for what is
    checked once); anything else must be real numbers (finite unless ``finite=False``)."""
    if isinstance(value, jax.Array):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
        if (concrete and finite and not isinstance(value, jax.core.Tracer)
                and not bool(jnp.all(jnp.isfinite(value)))):
            raise ValueError(f"{name} must be finite, got {np.asarray(value).tolist()}")
        return value
    if finite:
        return validation.array_shape(name, value, shape)
    if value is None or isinstance(value, (str, bytes)) or np.iscomplexobj(value):
        raise TypeError(f"{name} must be real numbers, got {type(value).__name__} {value!r}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def _config(n_params, n_context, pop_size, features, baseline, mean_shift):
    """Validated static configuration: (n, n_s, λ, n_φ)."""
    n = validation.positive_int("n_params", n_params)
    n_s = validation.positive_int("n_context", n_context)
    for name, value, allowed in (("features", features, FEATURES),
                                 ("baseline", baseline, FEATURES),
                                 ("mean_shift", mean_shift, MEAN_SHIFTS)):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    n_phi = num_features(n_s, features)
    if pop_size is None:
        pop_size = default_pop_size(n, n_s)
    lam = validation.positive_int("pop_size", pop_size, minimum=4, maximum=100_000)
    if lam // 2 < n_phi:
        raise ValueError(f"pop_size = {lam} gives mu = {lam // 2} selected samples, fewer "
                         f"than the {n_phi} {features} context features; need pop_size >= "
                         f"{2 * n_phi}")
    # the state (C, B, A, D, p_σ, p_c) and a generation's samples, steps and residuals
    validation.state_size("n_params", 2 * n * n + n_phi * n + 3 * n + 3 * lam * n,
                          f"n_params = {n:,}, pop_size = {lam:,}")
    return n, n_s, lam, n_phi


def make_contextual_cmaes(n_params: int, n_context: int, pop_size: int | None = None,
                          features: str = "affine", baseline: str = "quadratic",
                          mean_shift: str = "weighted",
                          ridge: float = DEFAULT_RIDGE) -> ContextualCMAES:
    """Contextual CMA-ES over θ (n,) given contexts s (n_s,) (module docstring, Eqs. 1-9).

    Args:
        n_params: n. n_context: n_s (>= 1).
        pop_size: λ, the samples of one generation; default ``default_pop_size``; μ = ⌊λ/2⌋
            must be at least n_φ.
        features: the policy's context features φ, "affine" (1, s) or "quadratic".
        baseline: the baseline's features ψ (default "quadratic", the paper's).
        mean_shift: "weighted" (v = w in Eq. 5) or "uniform" (v = 1/λ, BOLeRo's).
        ridge: default γ of the regressions (2) and (4) (``ContextualCMAESParams.ridge``).

    Returns:
        ContextualCMAES; its functions work under ``jit`` and ``vmap`` (over keys, states,
        contexts and params).
    """
    n, n_s, lam, n_phi = _config(n_params, n_context, pop_size, features, baseline,
                                 mean_shift)
    ridge = validation.positive_float("ridge", ridge, allow_zero=True,
                                      dtype=validation.default_float())
    weights = rank_weights(lam)
    defaults = default_params(n, n_s, weights, ridge)
    phi = lambda s: context_features(s, features)
    parts = dict(n=n, n_s=n_s, lam=lam, n_phi=n_phi, phi=phi, defaults=defaults)
    init, ask, mean = _sampling_functions(**parts)
    tell = _tell_function(**parts, weights=weights, baseline=baseline,
                          mean_shift=mean_shift)
    return ContextualCMAES(n, n_s, n_phi, lam, lam // 2, features, mean_shift, weights,
                           defaults, init, ask, tell, mean, phi)


def _sampling_functions(n, n_s, lam, n_phi, phi, defaults):
    """init, ask and mean of ``make_contextual_cmaes``."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)

    def init(key, mean, sigma0, params=None) -> ContextualCMAESState:
        del key, params  # deterministic; the signature is the protocol's
        shape = jnp.shape(mean) if isinstance(mean, jax.Array) else np.shape(mean)
        if shape not in ((n,), (n_phi, n)):
            raise ValueError(f"mean must have shape ({n},) (θ₀) or ({n_phi}, {n}) (A₀), "
                             f"got {shape}")
        if shape == (n,):
            a = jnp.zeros((n_phi, n), dtype).at[0].set(jnp.asarray(
                _check("mean", mean, (n,), concrete=True), dtype))
        else:
            a = jnp.asarray(_check("mean", mean, (n_phi, n), concrete=True), dtype)
        if not isinstance(sigma0, jax.Array):
            sigma0 = validation.positive_float("sigma0", sigma0, dtype=dtype)
        eye = jnp.eye(n, dtype=dtype)
        zeros = jnp.zeros((n,), dtype)
        return ContextualCMAESState(a, jnp.asarray(sigma0, dtype), eye, eye,
                                    jnp.ones((n,), dtype), zeros, zeros, jnp.int32(0))

    def ask(key, state, contexts, params=None):
        del params
        s = jnp.asarray(_check("contexts", contexts, (lam, n_s)), dtype)
        z = jax.random.normal(key, (lam, n), dtype)
        steps = (z * state.eig_d) @ state.eig_b.T  # ~ N(0, C)
        return phi(s) @ state.a + state.sigma * steps, state

    def mean(state, context):
        s = jnp.asarray(_check("context", context, (n_s,)), dtype)
        return phi(s) @ state.a

    return init, ask, mean


def _tell_function(n, n_s, lam, n_phi, phi, defaults, weights, baseline, mean_shift):
    """tell of ``make_contextual_cmaes``: Eqs. (2)-(9)."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
    sorted_w = jnp.asarray(weights, dtype)

    def tell(key, contexts, thetas, rewards, state, params=None):
        del key  # deterministic
        params = defaults if params is None else params
        s = jnp.asarray(_check("contexts", contexts, (lam, n_s)), dtype)
        theta = jnp.asarray(_check("thetas", thetas, (lam, n)), dtype)
        r = jnp.asarray(_check("rewards", rewards, (lam,), finite=False), dtype)
        f = phi(s)  # (λ, n_φ)
        adv = advantages(s, r, params.ridge, baseline)  # Eq. (2)
        order = jnp.argsort(-adv, stable=True)  # best first; −inf (non-finite) last
        w = jnp.zeros((lam,), dtype).at[order].set(sorted_w)  # Eq. (3)
        a_new = weighted_ridge(f, theta, w, params.ridge)  # Eq. (4)
        y = (theta - f @ state.a) / state.sigma  # Eq. (5)
        v = w if mean_shift == "weighted" else jnp.full((lam,), 1.0 / lam, dtype)
        y_w = v @ (f @ (a_new - state.a)) / state.sigma
        return adapt(state, y, w, y_w, params)._replace(a=a_new)  # Eqs. (6)-(9)

    return tell


__all__ = ["FEATURES", "MEAN_SHIFTS", "ContextualCMAES", "ContextualCMAESParams",
           "ContextualCMAESState", "advantages", "context_features", "default_params",
           "default_pop_size", "expected_norm", "make_contextual_cmaes", "num_features",
           "rank_weights", "weighted_ridge"]
