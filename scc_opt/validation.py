"""Small validators shared by the frozen dataclasses and the TOML loaders.

Each validator returns a clean value (floats, read-only float arrays) or raises
:class:`~scc_opt.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ConfigError

__all__ = [
    "as_positive",
    "as_finite",
    "as_int",
    "as_vector",
    "as_pd_matrix",
    "as_choice",
    "as_bool",
    "frozen_array",
]


def frozen_array(a: np.ndarray) -> np.ndarray:
    """Return a read-only float copy of ``a``."""
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _is_number(x) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)


def as_finite(field: str, value) -> float:
    if not _is_number(value):
        raise ConfigError(f"expected a number, got {value!r}", field=field)
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"expected a finite number, got {value!r}", field=field)
    return v


def as_positive(field: str, value, *, allow_zero: bool = False) -> float:
    v = as_finite(field, value)
    if v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"expected a number {rel}, got {value!r}", field=field)
    return v


def as_int(field: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ConfigError(f"expected an integer, got {value!r}", field=field)
    v = int(value)
    if minimum is not None and v < minimum:
        raise ConfigError(f"expected an integer >= {minimum}, got {v}", field=field)
    if maximum is not None and v > maximum:
        raise ConfigError(f"expected an integer <= {maximum}, got {v}", field=field)
    return v


def as_bool(field: str, value) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"expected true or false, got {value!r}", field=field)
    return value


def as_choice(field: str, value, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(
            f"expected one of {', '.join(repr(c) for c in choices)}, got {value!r}", field=field
        )
    return value


def as_vector(field: str, value, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"expected a list of {n} numbers, got {value!r}", field=field) from None
    if arr.shape != (n,):
        raise ConfigError(f"expected a list of {n} numbers, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("expected finite numbers", field=field)
    return frozen_array(arr)


def as_pd_matrix(field: str, value, n: int) -> np.ndarray:
    """A symmetric positive-definite ``(n, n)`` matrix.

    A list of ``n`` numbers is read as the diagonal.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"expected an {n}x{n} matrix or a list of {n} diagonal entries, got {value!r}",
            field=field,
        ) from None
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ConfigError(
            f"expected an {n}x{n} matrix or a list of {n} diagonal entries, got shape {arr.shape}",
            field=field,
        )
    if not np.all(np.isfinite(arr)):
        raise ConfigError("expected finite entries", field=field)
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ConfigError("expected a symmetric matrix", field=field)
    arr = 0.5 * (arr + arr.T)
    lam_min = float(np.linalg.eigvalsh(arr).min())
    if lam_min <= 0:
        raise ConfigError(
            f"expected a positive-definite matrix (smallest eigenvalue {lam_min:.3g} <= 0)",
            field=field,
        )
    return frozen_array(arr)
