"""Checks at the public boundary: clear ``ValueError``/``TypeError`` naming the argument.

They run on the host, before anything is traced or compiled.
"""

from __future__ import annotations

import numbers

import numpy as np

# Upper bounds of sizes: far above any real use, low enough that nothing sized by them
# allocates more than this machine's memory before the bound is hit.
MAX_LEARNERS = 1_000_000
MAX_SIZE = 1_000_000


def positive_int(name: str, value, minimum: int = 1, maximum: int | None = MAX_SIZE) -> int:
    """Return ``value`` as int if it is an integer in [minimum, maximum]; else raise naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum:,}, got {value:,}")
    return int(value)


def switch(name: str, value) -> bool | None:
    """Return ``value`` if it is True, False or None (a Python bool: options are JSON-able
    run identities); else raise naming it."""
    if not (value is None or isinstance(value, bool)):
        raise ValueError(f"{name} must be True, False or None (a Python bool), got "
                         f"{value!r} ({type(value).__name__})")
    return value


def indices(name: str, value, size: int) -> tuple[int, ...]:
    """``value`` as a non-empty tuple of distinct ints in [0, size); else raise naming it."""
    try:
        idx = np.asarray(value)  # a list, tuple, range or array
    except (TypeError, ValueError):  # ragged
        idx = np.asarray(None)
    if (idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer)
            or np.unique(idx).size != idx.size or idx.min() < 0 or idx.max() >= size):
        raise ValueError(f"{name} must be distinct integer indices in 0 ... {size - 1}, "
                         f"got {value!r}")
    return tuple(int(i) for i in idx)


FLOAT32_MAX = float(np.finfo(np.float32).max)


def finite_float(name: str, value) -> float:
    """Return ``value`` as float if it is a real number that float32 holds; else raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if abs(value) > FLOAT32_MAX:
        raise ValueError(f"{name} = {value!r} overflows float32 (|x| <= {FLOAT32_MAX:.3g})")
    return value


def positive_float(name: str, value, allow_zero: bool = False) -> float:
    """Return ``value`` as float if finite (in float32) and > 0 (>= 0 with allow_zero)."""
    value = finite_float(name, value)
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return value


def bounds(name: str, low, high) -> tuple[np.ndarray, np.ndarray]:
    """Validate a box: 1-D, equal length, finite, low < high. Returns float64 NumPy copies."""
    low, high = real_array(f"{name} low", low), real_array(f"{name} high", high)
    if low.ndim != 1 or low.shape != high.shape or low.size == 0:
        raise ValueError(
            f"{name}: low and high must be 1-D of equal length, got {low.shape} and {high.shape}"
        )
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"{name}: bounds must be finite, got low={low}, high={high}")
    if np.any(np.abs(np.concatenate([low, high])) > FLOAT32_MAX):
        raise ValueError(f"{name}: bounds overflow float32, got low={low}, high={high}")
    if not np.all(low < high):
        raise ValueError(f"{name}: need low < high elementwise, got low={low}, high={high}")
    return low, high


def array_shape(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Check that ``value`` is a finite float array of exactly ``shape``; return it as NumPy."""
    arr = real_array(name, value)
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    return arr


def real_array(name: str, value) -> np.ndarray:
    """``value`` as a finite float64 array that float32 holds (no complex, no strings)."""
    if value is None or isinstance(value, (str, bytes)) or np.iscomplexobj(value):
        raise TypeError(f"{name} must be real numbers, got {type(value).__name__} {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a numeric array ({err})") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if np.any(np.abs(arr) > FLOAT32_MAX):
        raise ValueError(f"{name} overflows float32 (|x| <= {FLOAT32_MAX:.3g}), got {value!r}")
    return arr


# Ranges of the learner's hyperparameters that every part shares (by field name).
PARAM_RULES = {
    "alpha": (lambda a: a >= 0, ">= 0"),
    "ridge": (lambda a: a > 0, "> 0"),
    "sigma0": (lambda a: a > 0, "> 0"),
    "forgetting": (lambda a: (a > 0) & (a <= 1), "in (0, 1]"),
}


def check_params(arrays: dict[str, np.ndarray]) -> None:
    """Check learner hyperparameters (NumPy arrays by field name) against ``PARAM_RULES``."""
    for name, arr in arrays.items():
        rule = PARAM_RULES.get(name)
        if rule is not None and not np.all(rule[0](arr)):
            raise ValueError(f"{name} must be {rule[1]}, got {arr.tolist()!r}")
