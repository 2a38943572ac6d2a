"""Checks at the public boundary: clear ``ValueError``/``TypeError`` naming the argument.

They run on the host, before anything is traced or compiled.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np

# Upper bounds of sizes: far above any real use, low enough that nothing sized by them
# allocates more than this machine's memory before the bound is hit.
MAX_LEARNERS = 1_000_000
MAX_SIZE = 1_000_000
MAX_STATE_BYTES = 2 << 30  # 2 GiB: the largest search state a factory agrees to build


def positive_int(name: str, value, minimum: int = 1, maximum: int | None = MAX_SIZE) -> int:
    """Return ``value`` as int if it is an integer in [minimum, maximum]; else raise naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum:,}, got {value:,}")
    return int(value)


def switch(name: str, value, allow_none: bool = True) -> bool | None:
    """Return ``value`` if it is True or False (or None with ``allow_none``): a Python bool,
    since options are JSON-able run identities and a string such as "no" is truthy; else
    raise TypeError naming it."""
    if not (isinstance(value, bool) or (allow_none and value is None)):
        allowed = "True, False or None" if allow_none else "True or False"
        raise TypeError(f"{name} must be {allowed} (a Python bool), got "
                        f"{value!r} ({type(value).__name__})")
    return value


def holds_bool(value) -> bool:
    """Whether ``value`` is a bool, a bool array, or a list/tuple holding one (NumPy turns
    ``[True, 2]`` into numbers, so lists are searched before they are converted)."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(holds_bool(v) for v in value)
    return getattr(value, "dtype", None) == np.bool_


def indices(name: str, value, size: int) -> tuple[int, ...]:
    """``value`` as a non-empty tuple of distinct ints in [0, size); else raise naming it."""
    if holds_bool(value):
        raise TypeError(f"{name} must be integer indices, got bools {value!r}")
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
FLOAT32_TINY = float(np.finfo(np.float32).tiny)  # the smallest normal float32


def default_float():
    """The float dtype JAX computes in: float32, or float64 inside ``jax.enable_x64``."""
    return np.dtype(jax.dtypes.canonicalize_dtype(np.float64))


def available_dtype(name: str, dtype) -> np.dtype:
    """``dtype`` as a NumPy dtype if JAX computes in it now; float64 outside
    ``jax.enable_x64`` would silently become float32, so it is an error."""
    try:
        dtype = np.dtype(dtype) if dtype is not None else None
    except TypeError:
        dtype = None
    if dtype is None or dtype.kind != "f":
        raise TypeError(f"{name} must be a float dtype (float32, float64), got {dtype!r}")
    if np.dtype(jax.dtypes.canonicalize_dtype(dtype)) != dtype:
        raise ValueError(f"{name} {dtype.name} needs 64-bit JAX: without it JAX computes in "
                         f"{default_float().name}; build and run inside "
                         f"`with jax.enable_x64(True):` (or set JAX_ENABLE_X64=1)")
    return dtype


def finite_float(name: str, value, dtype=np.float32) -> float:
    """Return ``value`` as float if it is a real number that ``dtype`` holds; else raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    info = np.finfo(dtype)
    if abs(value) > float(info.max):
        raise ValueError(f"{name} = {value!r} overflows {info.dtype} (|x| <= {info.max:.3g})")
    return value


def positive_float(name: str, value, allow_zero: bool = False, dtype=np.float32) -> float:
    """Return ``value`` as float if finite in ``dtype`` and > 0 (>= 0 with allow_zero); a
    positive value below the smallest normal number of ``dtype`` is refused too (it is 0,
    or a denormal that XLA flushes to 0, in the computation)."""
    value = finite_float(name, value, dtype)
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    info = np.finfo(dtype)
    if 0 < value < float(info.tiny):
        raise ValueError(f"{name} = {value!r} underflows {info.dtype} (the smallest normal "
                         f"number is {info.tiny:.3g})")
    return value


def bounds(name: str, low, high, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Validate a box: 1-D, equal length, finite in ``dtype``, low < high in ``dtype`` and
    high − low finite there (the width scales τ). Returns float64 NumPy copies."""
    low, high = real_array(f"{name} low", low, dtype), real_array(f"{name} high", high, dtype)
    if low.ndim != 1 or low.shape != high.shape or low.size == 0:
        raise ValueError(
            f"{name}: low and high must be 1-D of equal length, got {low.shape} and {high.shape}"
        )
    lo, hi = low.astype(dtype), high.astype(dtype)
    if not np.all(lo < hi):
        raise ValueError(f"{name}: need low < high elementwise in {np.dtype(dtype)}, got "
                         f"low={low}, high={high}")
    with np.errstate(over="ignore"):
        width = hi - lo
    if not np.all(np.isfinite(width)):
        raise ValueError(f"{name}: the width high - low overflows {np.dtype(dtype)}, got "
                         f"low={low}, high={high}")
    return low, high


def array_shape(name: str, value, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
    """Check that ``value`` is a finite float array of exactly ``shape``; return it as NumPy."""
    arr = real_array(name, value, dtype)
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    return arr


def real_array(name: str, value, dtype=np.float32) -> np.ndarray:
    """``value`` as a finite float64 array that ``dtype`` holds (no bools, complex numbers
    or strings)."""
    if (value is None or isinstance(value, (str, bytes)) or np.iscomplexobj(value)
            or holds_bool(value)):
        raise TypeError(f"{name} must be real numbers, got {type(value).__name__} {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:  # ragged
        raise TypeError(f"{name} must be a numeric array ({err})") from None
    if arr.dtype.kind not in "fiu":  # strings, objects, None inside a list
        raise TypeError(f"{name} must be real numbers, got {arr.dtype} {value!r}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    info = np.finfo(dtype)
    if np.any(np.abs(arr) > float(info.max)):
        raise ValueError(f"{name} overflows {info.dtype} (|x| <= {info.max:.3g}), got {value!r}")
    return arr


def state_size(name: str, n_elements: int, what: str) -> int:
    """Refuse a state of ``n_elements`` floats (in the dtype JAX computes in) larger than
    ``MAX_STATE_BYTES``, before anything is allocated; ``what`` gives the sizes it follows
    from. Returns its bytes."""
    nbytes = n_elements * default_float().itemsize
    if nbytes > MAX_STATE_BYTES:
        raise ValueError(f"{name}: the state would take {nbytes / 2**30:,.1f} GiB ({what}), "
                         f"more than the {MAX_STATE_BYTES / 2**30:.0f} GiB allowed")
    return nbytes


# Ranges of the learner's hyperparameters that every part shares (by field name).
PARAM_RULES = {
    "alpha": (lambda a: a >= 0, ">= 0"),
    "ridge": (lambda a: a >= FLOAT32_TINY, f">= {FLOAT32_TINY:.3g} (> 0 in float32)"),
    "sigma0": (lambda a: a >= FLOAT32_TINY, f">= {FLOAT32_TINY:.3g} (> 0 in float32)"),
    "forgetting": (lambda a: (a > 0) & (a <= 1), "in (0, 1]"),
}


def check_params(arrays: dict[str, np.ndarray]) -> None:
    """Check learner hyperparameters (NumPy arrays by field name) against ``PARAM_RULES``."""
    for name, arr in arrays.items():
        rule = PARAM_RULES.get(name)
        if rule is not None and not np.all(rule[0](arr)):
            raise ValueError(f"{name} must be {rule[1]}, got {arr.tolist()!r}")
