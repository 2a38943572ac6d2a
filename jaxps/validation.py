"""Checks at the public boundary: clear ``ValueError``/``TypeError`` naming the argument.

They run on the host, before anything is traced or compiled.
"""

from __future__ import annotations

import numbers

import numpy as np


def positive_int(name: str, value, minimum: int = 1) -> int:
    """Return ``value`` as int if it is an integer >= ``minimum``; else raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def positive_float(name: str, value, allow_zero: bool = False) -> float:
    """Return ``value`` as float if finite and > 0 (>= 0 with allow_zero); else raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return value


def finite_float(name: str, value) -> float:
    """Return ``value`` as float if it is a finite real number; else raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def bounds(name: str, low, high) -> tuple[np.ndarray, np.ndarray]:
    """Validate a box: 1-D, equal length, finite, low < high. Returns float64 NumPy copies."""
    try:
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name}: bounds must be numeric arrays ({err})") from None
    if low.ndim != 1 or low.shape != high.shape or low.size == 0:
        raise ValueError(
            f"{name}: low and high must be 1-D of equal length, got {low.shape} and {high.shape}"
        )
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"{name}: bounds must be finite, got low={low}, high={high}")
    if not np.all(low < high):
        raise ValueError(f"{name}: need low < high elementwise, got low={low}, high={high}")
    return low, high


def array_shape(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Check that ``value`` is a finite float array of exactly ``shape``; return it as NumPy."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a numeric array ({err})") from None
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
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
