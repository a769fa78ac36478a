"""The validation layer: every value from a file, the CLI or the public API is checked here.

Each validator returns a clean value (floats, ints, read-only float arrays) or
raises :class:`~scc_opt.core.errors.ConfigError` naming the field and saying what
was expected. The rules, applied by every validator:

- **bool is not a number**: ``true`` is refused wherever a number, an integer,
  a vector or a matrix is expected (also inside lists), and so are strings;
- numbers are **finite** and within ``|x| <= MAX_MAGNITUDE`` (1e50); strictly
  positive parameters are also ``>= MIN_POSITIVE`` (1e-50), so that products
  of a few model quantities stay far from overflow and underflow;
- integers without a tighter limit are within ``|n| <= MAX_INT`` (2**31 - 1);
- matrices are finite, **symmetric** to ``SYMMETRY_RTOL`` (``|A - A'| <= 1e-10
  max|A|`` entrywise; within it they are symmetrised), positive definite with
  eigenvalues in ``[MIN_POSITIVE, MAX_MAGNITUDE]`` and a condition number
  ``<= MAX_CONDITION`` (1e12).

Size limits (documented caps, so that no input can ask for unbounded memory or
time) are the module constants :data:`MAX_K`, :data:`MAX_STEPS`,
:data:`MAX_SEEDS`, :data:`MAX_SEED`, :data:`MAX_HORIZON`, :data:`MAX_ROWS`,
:data:`MAX_TOTAL_STEPS` and :data:`MAX_WORKERS`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ConfigError

__all__ = [
    "MAX_MAGNITUDE",
    "MIN_POSITIVE",
    "MAX_INT",
    "MAX_CONDITION",
    "SYMMETRY_RTOL",
    "MAX_K",
    "MAX_OUTLIER_SCALE",
    "MAX_STEPS",
    "MAX_SEEDS",
    "MAX_SEED",
    "MAX_HORIZON",
    "MAX_ROWS",
    "MAX_TOTAL_STEPS",
    "MAX_WORKERS",
    "MAX_NAME_BYTES",
    "MAX_PATH_BYTES",
    "as_positive",
    "as_finite",
    "as_probability",
    "as_int",
    "as_vector",
    "as_pd_matrix",
    "as_choice",
    "as_bool",
    "as_numeric_array",
    "as_str",
    "as_path",
    "as_name",
    "is_symmetric",
    "fmt_limit",
    "short_repr",
    "frozen_array",
]

#: Largest magnitude of any number (model parameters, matrix entries, options).
MAX_MAGNITUDE = 1e50
#: Smallest strictly positive parameter value, and smallest eigenvalue of a PD matrix.
MIN_POSITIVE = 1e-50
#: Largest magnitude of an integer that has no tighter limit (e.g. ``max_iter``).
MAX_INT = 2**31 - 1
#: Largest ``outlier_scale`` of the fault model (the standard deviation multiplier).
MAX_OUTLIER_SCALE = 1e6
#: Largest condition number of a positive-definite matrix (``Q``, ``W0``, ``Q_goal``, ...).
MAX_CONDITION = 1e12
#: Symmetry tolerance of matrices: ``|A - A'| <= SYMMETRY_RTOL * max|A|`` entrywise.
SYMMETRY_RTOL = 1e-10
#: Largest number of subcarriers ``K``.
MAX_K = 2**16
#: Largest number of closed-loop steps of one run (``steps``).
MAX_STEPS = 10**6
#: Largest number of seeds of an experiment (``seeds``).
MAX_SEEDS = 10**4
#: Largest seed value (``seed_start + seeds - 1``, ``simulate(seed=...)``).
MAX_SEED = 2**63 - 1
#: Largest planning horizon ``N`` (applied by the planner option classes).
MAX_HORIZON = 500
#: Largest number of rows (planners x sweep points) of an experiment.
MAX_ROWS = 1000
#: Largest total number of closed-loop steps of an experiment (rows x seeds x steps).
MAX_TOTAL_STEPS = 10**7
#: Largest number of worker processes (``--workers``).
MAX_WORKERS = 256
#: Longest file-name component, in bytes (Linux ``NAME_MAX``).
MAX_NAME_BYTES = 255
#: Longest path, in bytes (Linux ``PATH_MAX`` less the terminating NUL).
MAX_PATH_BYTES = 4095


def fmt_limit(n: int | float) -> str:
    """A limit as the README writes it: ``10**6``, ``2**31 - 1``, ``1e+50``..."""
    if isinstance(n, float):
        return f"{n:g}"
    for base, smallest in ((10, 10**4), (2, 2**16)):
        if n >= smallest:
            k = round(math.log(n, base))
            if base**k == n:
                return f"{base}**{k}"
            k = round(math.log(n + 1, base))
            if base**k == n + 1:
                return f"{base}**{k} - 1"
    return str(n)


def short_repr(value, limit: int = 60) -> str:
    """``repr(value)``, shortened to about ``limit`` characters."""
    try:
        r = repr(value)
    except Exception:  # pragma: no cover - exotic objects
        r = f"<{type(value).__name__}>"
    return r if len(r) <= limit else r[: limit - 3] + "..."


def frozen_array(a: np.ndarray) -> np.ndarray:
    """Return a read-only float copy of ``a``."""
    if type(a) is np.ndarray:  # the common case, a third of np.array's call cost
        out = a.astype(float)  # always a copy
    else:
        out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _is_number(x) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)


def _numeric_array(field: str, value, expected: str) -> np.ndarray:
    """``value`` as a float array; refuses bools, strings, ragged and non-numeric entries."""
    bad = ConfigError(f"expected {expected}, got {short_repr(value)}", field=field)
    bad_bool = ConfigError(
        f"expected {expected}, got {short_repr(value)} (true/false is not a number)", field
    )
    if isinstance(value, np.ndarray) and value.dtype.kind != "O":
        if value.dtype.kind == "b":
            raise bad_bool
        if value.dtype.kind not in "iuf":
            raise bad
        return np.array(value, dtype=float)
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, list | tuple):
            stack.extend(v)
        elif isinstance(v, np.ndarray):
            if v.dtype.kind == "b":
                raise bad_bool
            if v.dtype.kind not in "iufO":
                raise bad
            stack.extend(v.tolist() if v.ndim else [v.item()])
        elif isinstance(v, bool | np.bool_):
            raise bad_bool
        elif not _is_number(v):
            raise bad
    try:
        with np.errstate(all="ignore"):
            return np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):  # ragged lists, ints beyond float
        raise bad from None


def as_numeric_array(field: str, value, expected: str = "numbers") -> np.ndarray:
    """``value`` (nested lists or an array) as a float array: bools, strings, ragged or
    non-numeric entries are refused (not checked: shape, finiteness)."""
    return _numeric_array(field, value, expected)


def as_finite(field: str, value) -> float:
    """A finite number with ``|value| <= MAX_MAGNITUDE`` (bool refused)."""
    if isinstance(value, bool | np.bool_):
        raise ConfigError(f"expected a number, got {value!r} (true/false is not a number)", field)
    if not _is_number(value):
        raise ConfigError(f"expected a number, got {short_repr(value)}", field=field)
    try:
        v = float(value)
    except OverflowError:  # an int beyond the float range
        v = math.inf
    if not math.isfinite(v):
        raise ConfigError(f"expected a finite number, got {short_repr(value)}", field=field)
    if abs(v) > MAX_MAGNITUDE:
        raise ConfigError(
            f"expected a number with |x| <= {fmt_limit(MAX_MAGNITUDE)}, got {value!r}",
            field=field,
        )
    return v


def as_positive(field: str, value, *, allow_zero: bool = False) -> float:
    """A number in ``[MIN_POSITIVE, MAX_MAGNITUDE]`` (or exactly 0 if ``allow_zero``)."""
    v = as_finite(field, value)
    if v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"expected a number {rel}, got {value!r}", field=field)
    if 0 < v < MIN_POSITIVE:
        raise ConfigError(
            f"expected {'0 or ' if allow_zero else ''}a number >= {fmt_limit(MIN_POSITIVE)}"
            f" (smaller values underflow), got {value!r}",
            field=field,
        )
    return v


def as_probability(field: str, value) -> float:
    """A probability in ``[0, 1)`` (1 is refused: an event that always happens is no
    fault model)."""
    v = as_finite(field, value)
    if not 0 <= v < 1:
        raise ConfigError(f"expected a probability in [0, 1), got {value!r}", field=field)
    return v


def as_int(field: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer in ``[minimum, maximum]`` (default limits ``-MAX_INT`` and ``MAX_INT``).

    A float with an integral value (``3.0``) is accepted; bool is refused.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float | np.floating) and math.isfinite(value) and value.is_integer():
            value = int(value)
        else:
            raise ConfigError(f"expected an integer, got {short_repr(value)}", field=field)
    v = int(value)
    lo = -MAX_INT if minimum is None else minimum
    hi = MAX_INT if maximum is None else maximum
    if v < lo:
        raise ConfigError(f"expected an integer >= {fmt_limit(lo)}, got {short_repr(v)}", field)
    if v > hi:
        raise ConfigError(f"expected an integer <= {fmt_limit(hi)}, got {short_repr(v)}", field)
    return v


def as_bool(field: str, value) -> bool:
    """``true`` or ``false`` only (no 0/1)."""
    if not isinstance(value, bool):
        raise ConfigError(f"expected true or false, got {short_repr(value)}", field=field)
    return value


def as_str(field: str, value, *, max_len: int = 10_000) -> str:
    """A string of at most ``max_len`` characters."""
    if not isinstance(value, str):
        raise ConfigError(f"expected a string, got {short_repr(value)}", field=field)
    if len(value) > max_len:
        raise ConfigError(f"expected at most {max_len} characters, got {len(value)}", field)
    return value


def as_choice(field: str, value, choices: Sequence[str]) -> str:
    """One of ``choices`` (strings)."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(
            f"expected one of {', '.join(repr(c) for c in choices)}, got {short_repr(value)}",
            field=field,
        )
    return value


def as_vector(field: str, value, n: int) -> np.ndarray:
    """A list of ``n`` finite numbers with ``|x| <= MAX_MAGNITUDE``, as a read-only array."""
    arr = _numeric_array(field, value, f"a list of {n} numbers")
    if arr.shape != (n,):
        raise ConfigError(f"expected a list of {n} numbers, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("expected finite numbers", field=field)
    if np.abs(arr).max() > MAX_MAGNITUDE:
        raise ConfigError(f"expected numbers with |x| <= {fmt_limit(MAX_MAGNITUDE)}", field)
    return frozen_array(arr)


def is_symmetric(arr: np.ndarray) -> bool:
    """True if ``|A - A'| <= SYMMETRY_RTOL * max|A|`` entrywise (``A`` finite, square)."""
    scale = float(np.abs(arr).max()) if arr.size else 0.0
    return bool(np.all(np.abs(arr - arr.T) <= SYMMETRY_RTOL * scale))


def as_pd_matrix(field: str, value, n: int, *, max_cond: float = MAX_CONDITION) -> np.ndarray:
    """A symmetric positive-definite ``(n, n)`` matrix, as a read-only array.

    A list of ``n`` numbers is read as the diagonal. The entries must be finite
    with ``|x| <= MAX_MAGNITUDE``, the matrix symmetric to :data:`SYMMETRY_RTOL`
    (then it is symmetrised), its eigenvalues in ``[MIN_POSITIVE,
    MAX_MAGNITUDE]`` and its condition number ``<= max_cond``.
    """
    what = f"a {n}x{n} matrix or a list of {n} diagonal entries"
    arr = _numeric_array(field, value, what)
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ConfigError(f"expected {what}, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("expected finite entries", field=field)
    if np.abs(arr).max() > MAX_MAGNITUDE:
        raise ConfigError(f"expected entries with |x| <= {fmt_limit(MAX_MAGNITUDE)}", field)
    if not is_symmetric(arr):
        raise ConfigError(
            f"expected a symmetric matrix (|A - A'| <= {SYMMETRY_RTOL:g} max|A| entrywise)",
            field=field,
        )
    arr = 0.5 * (arr + arr.T)
    lam = np.linalg.eigvalsh(arr)
    lam_min, lam_max = float(lam.min()), float(lam.max())
    if lam_min <= 0:
        raise ConfigError(
            f"expected a positive-definite matrix (smallest eigenvalue {lam_min:.3g} <= 0)",
            field=field,
        )
    if lam_min < MIN_POSITIVE:
        raise ConfigError(
            f"expected eigenvalues >= {fmt_limit(MIN_POSITIVE)} (smallest {lam_min:.3g}"
            " underflows)",
            field=field,
        )
    cond = lam_max / lam_min
    if cond > max_cond:
        got = f"{cond:.3g}"
        if float(got) <= max_cond:  # just above the limit: enough digits to show it
            got = f"{cond:.17g}"
        raise ConfigError(
            f"expected a condition number <= {max_cond:g}, got {got}"
            f" (eigenvalues {lam_min:.3g} .. {lam_max:.3g})",
            field=field,
        )
    return frozen_array(arr)


def as_path(field: str | None, value, source: str | None = None) -> Path:
    """A file-system path given as text: no NUL byte, names of at most 255 bytes.

    Parameters
    ----------
    field : str or None
        Field that held the path (None when the path is itself the source).
    value : str or os.PathLike
    source : str, optional
        Where the value came from.
    """
    if not isinstance(value, str | os.PathLike):
        raise ConfigError(f"expected a path, got {short_repr(value)}", field, source)
    text = os.fspath(value)
    if not isinstance(text, str):
        raise ConfigError(f"expected a text path, got {short_repr(value)}", field, source)
    src = source if source is not None or field is not None else short_repr(text, 80)
    if text == "":
        raise ConfigError("expected a path, got an empty string", field, src)
    if "\0" in text:
        raise ConfigError("a path cannot contain a NUL byte", field, src)
    raw = os.fsencode(text)
    if len(raw) > MAX_PATH_BYTES:
        raise ConfigError(f"path too long ({len(raw)} bytes; limit {MAX_PATH_BYTES})", field, src)
    longest = max(len(part) for part in raw.split(b"/"))
    if longest > MAX_NAME_BYTES:
        raise ConfigError(
            f"file name too long ({longest} bytes; limit {MAX_NAME_BYTES})", field, src
        )
    return Path(text)


def as_name(field: str, value, source: str | None = None) -> str:
    """A plain name usable as one folder name: no ``/``, ``\\\\``, NUL; not ``.`` or ``..``."""
    name = as_str(field, value, max_len=200)
    if name in ("", ".", "..") or any(c in name for c in "/\\\0") or not name.isprintable():
        raise ConfigError(
            f"expected a plain name (no path separators or control characters), got {name!r}",
            field,
            source,
        )
    return name


def set_field(obj, name: str, value) -> None:
    """Set ``obj.name = value`` on a frozen dataclass (its ``__post_init__`` validating)."""
    object.__setattr__(obj, name, value)
