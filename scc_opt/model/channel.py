r"""Position-dependent sensing quality: the channel models (design.md, "Channel models").

The ranging SNR ``gamma(x)`` of a measurement taken at state ``x = [rho, psi, ...]``:

.. math::

    \gamma(x) = \begin{cases}
      \gamma_0 & \texttt{channel = "constant"} \\
      \gamma_0 (\rho_{ref} / \bar\rho)^n & \texttt{"path-loss"} \\
      \gamma_0 (\rho_{ref} / \bar\rho)^n\, 10^{o(\rho\cos\psi,\ \rho\sin\psi)/10}
        & \texttt{"map"}
    \end{cases}

with ``gamma_0`` the nominal SNR, ``n`` the path-loss exponent, ``rho_ref`` the range at
which the SNR is nominal, ``bar rho = clip(rho, RHO_CLAMP[0] rho_ref, RHO_CLAMP[1] rho_ref)``
and ``o`` a channel knowledge map (CKM): an SNR offset in dB on a regular grid, interpolated
by a bicubic spline (continuous gradient) and clamped to the grid's edge outside it.

All functions are vectorised over states ``(n, 4)`` (or one state ``(4,)``) and never
return NaN: outside the clamps the value is the clamp's and the gradient is zero.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from ..core.tomlio import read_toml
from ..core.validation import as_numeric_array, as_positive, frozen_array

__all__ = [
    "ChannelMap",
    "load_channel_map",
    "map_toml",
    "map_grid",
    "polar_to_xy",
    "CHANNELS",
    "RHO_CLAMP",
    "MAX_OFFSET_DB",
]

CHANNELS = ("constant", "path-loss", "map", "learned")
#: The path-loss range is clamped to ``[1e-2, 1e2] * ref_range`` (design.md, "Channel
#: models"): a UAV at the base station or 1e50 m away meets a finite SNR.
RHO_CLAMP = (1e-2, 1e2)
#: Largest map offset magnitude accepted, in dB.
MAX_OFFSET_DB = 100.0
_MAX_NODES = 10_000
_DB = math.log(10.0) / 10.0  # d(10^(o/10))/do = _DB * 10^(o/10)


@dataclass(frozen=True, eq=False)
class ChannelMap:
    """An SNR offset map ``o(x, y)`` in dB on a regular grid (BS at the origin).

    Parameters
    ----------
    x : array_like, shape (nx,)
        Strictly increasing grid abscissae in metres (``nx >= 2``).
    y : array_like, shape (ny,)
        Strictly increasing grid ordinates in metres (``ny >= 2``).
    offset_db : array_like, shape (ny, nx)
        ``offset_db[j][i]`` is the offset at ``(x[i], y[j])``, finite, ``|o| <= 100`` dB.
    source : str, optional
        Where the map came from (for messages and provenance).

    Notes
    -----
    Interpolated by :class:`scipy.interpolate.RectBivariateSpline` with ``s = 0`` (it
    passes through every node) of degree ``min(3, n - 1)`` per axis; the query point is
    clamped to the grid, so outside it the value is the edge's and the gradient across
    the edge is zero.
    """

    x: np.ndarray
    y: np.ndarray
    offset_db: np.ndarray
    source: str | None = None

    def __post_init__(self):
        src = self.source
        x = _axis(self.x, "x", src)
        y = _axis(self.y, "y", src)
        o = _grid(self.offset_db, len(x), len(y), src)
        object.__setattr__(self, "x", frozen_array(x))
        object.__setattr__(self, "y", frozen_array(y))
        object.__setattr__(self, "offset_db", frozen_array(o))

    @classmethod
    def trusted(cls, x: np.ndarray, y: np.ndarray, offset_db: np.ndarray, source=None):
        """A map from arrays already checked (finite, increasing axes, shape ``(ny, nx)``):
        the belief's posterior-mean map of every step, built without re-validating
        (design.md, "Channel-map learning")."""
        new = object.__new__(cls)
        for name, v in (("x", x), ("y", y), ("offset_db", offset_db)):
            object.__setattr__(new, name, frozen_array(np.asarray(v, dtype=float)))
        object.__setattr__(new, "source", source)
        return new

    @cached_property
    def _spline(self):
        from scipy.interpolate import RectBivariateSpline  # lazy: only a map channel needs it

        kx, ky = min(3, self.x.size - 1), min(3, self.y.size - 1)
        return RectBivariateSpline(self.x, self.y, self.offset_db.T, kx=kx, ky=ky, s=0)

    @property
    def range_db(self) -> tuple[float, float]:
        """Smallest and largest offset the spline can take (a bound, in dB)."""
        lo, hi = float(self.offset_db.min()), float(self.offset_db.max())
        # a cubic spline overshoots its data by a bounded amount; 50% of the span is a
        # safe margin for any grid (used only to check the model's numerics)
        pad = 0.5 * (hi - lo)
        return lo - pad, hi + pad

    def _clamped(self, X, Y):
        # a NaN coordinate (a broken belief) reads the first node, never NaN; +-inf clip to
        # the edges (np.where + clip: the values of np.nan_to_num + clip, at a tenth the cost)
        Xc = np.clip(np.where(np.isnan(X), self.x[0], X), self.x[0], self.x[-1])
        Yc = np.clip(np.where(np.isnan(Y), self.y[0], Y), self.y[0], self.y[-1])
        return Xc, Yc

    def offset(self, X, Y) -> np.ndarray:
        """``o(X, Y)`` in dB, same shape as the broadcast of ``X``, ``Y``."""
        X, Y = np.broadcast_arrays(np.asarray(X, float), np.asarray(Y, float))
        Xc, Yc = self._clamped(X, Y)
        return self._spline.ev(Xc.ravel(), Yc.ravel()).reshape(X.shape)

    def offset_grad(self, X, Y) -> tuple[np.ndarray, np.ndarray]:
        """``(do/dX, do/dY)`` in dB/m; zero across an edge where the point is clamped."""
        X, Y = np.broadcast_arrays(np.asarray(X, float), np.asarray(Y, float))
        Xc, Yc = self._clamped(X, Y)
        sp = self._spline
        gx = sp.ev(Xc.ravel(), Yc.ravel(), dx=1).reshape(X.shape)
        gy = sp.ev(Xc.ravel(), Yc.ravel(), dy=1).reshape(X.shape)
        gx = np.where((X >= self.x[0]) & (X <= self.x[-1]), gx, 0.0)
        gy = np.where((Y >= self.y[0]) & (Y <= self.y[-1]), gy, 0.0)
        return gx, gy


def _axis(value, name: str, src: str | None) -> np.ndarray:
    if not isinstance(value, list | tuple | np.ndarray):
        raise ConfigError("expected a list of numbers (metres)", field=name, source=src)
    try:
        arr = as_numeric_array(name, value, "a flat list of numbers (metres)")
    except ConfigError as exc:
        raise ConfigError(exc.reason, name, src) from None
    if arr.ndim != 1 or not 2 <= arr.size <= _MAX_NODES:
        raise ConfigError(
            f"expected a flat list of 2 to {_MAX_NODES} numbers, got shape {arr.shape}", name, src
        )
    if not np.all(np.isfinite(arr)) or np.abs(arr).max() > 1e9:
        raise ConfigError("expected finite numbers with |value| <= 1e9 m", name, src)
    if not np.all(np.diff(arr) > 0):
        i = int(np.argmin(np.diff(arr) > 0))
        raise ConfigError(
            f"expected strictly increasing values, got {arr[i]:g} then {arr[i + 1]:g}"
            f" at positions {i} and {i + 1}",
            name,
            src,
        )
    return arr


def _grid(value, nx: int, ny: int, src: str | None) -> np.ndarray:
    name = "offset_db"
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != ny:
        got = len(value) if isinstance(value, list | tuple | np.ndarray) else type(value).__name__
        raise ConfigError(
            f"expected len(y) = {ny} rows of len(x) = {nx} values, got {got} rows", name, src
        )
    for j, row in enumerate(value):
        if not isinstance(row, list | tuple | np.ndarray) or len(row) != nx:
            n = len(row) if isinstance(row, list | tuple | np.ndarray) else "no list"
            raise ConfigError(
                f"row {j}: expected len(x) = {nx} values, got {n} (the grid is ragged or"
                " has the wrong shape)",
                name,
                src,
            )
    try:
        arr = as_numeric_array(name, value, "numbers (dB)")
    except ConfigError as exc:
        raise ConfigError(exc.reason, name, src) from None
    if not np.all(np.isfinite(arr)):
        j, i = np.argwhere(~np.isfinite(arr))[0]
        raise ConfigError(
            f"expected finite numbers, got {arr[j, i]} at row {j}, column {i}", name, src
        )
    if np.abs(arr).max() > MAX_OFFSET_DB:
        raise ConfigError(f"expected offsets with |o| <= {MAX_OFFSET_DB:g} dB", name, src)
    return arr


_MAP_KEYS = ("x", "y", "offset_db", "description", "provenance")


def load_channel_map(path: str | Path) -> ChannelMap:
    """Read a CKM file: TOML with ``x``, ``y`` and ``offset_db`` (and ``description``).

    Raises
    ------
    ConfigError
        Naming the file and the field: missing file, unknown or missing key, an axis that
        is not strictly increasing, a ragged or wrongly shaped grid, a non-finite value.
    """
    data = read_toml(path)
    src = str(path)
    for key in data:
        if key not in _MAP_KEYS:
            raise ConfigError(
                f"unknown key; expected one of {', '.join(_MAP_KEYS)}", field=key, source=src
            )
    for key in ("x", "y", "offset_db"):
        if key not in data:
            raise ConfigError("missing required key", field=key, source=src)
    if not isinstance(data.get("provenance", {}), dict):
        raise ConfigError("expected a table (where the map came from)", "provenance", src)
    return ChannelMap(data["x"], data["y"], data["offset_db"], source=src)


def _toml_value(v) -> str:
    """A TOML literal of a string, number, bool or list of them (JSON's escapes are
    TOML's)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    return json.dumps(str(v), ensure_ascii=True)


def map_toml(
    channel_map: ChannelMap,
    description: str,
    *,
    comments: tuple[str, ...] = (),
    provenance: dict | None = None,
) -> str:
    """The text of a CKM file (read back by :func:`load_channel_map`): ``# comments``,
    ``description``, the axes, ``offset_db`` (4 decimals, 0.1 mdB) and a ``[provenance]``
    table of strings, numbers and lists."""
    lines = [f"# {c}" for c in comments] + [
        f"description = {_toml_value(description)}",
        "x = [" + ", ".join(f"{v:g}" for v in channel_map.x) + "]",
        "y = [" + ", ".join(f"{v:g}" for v in channel_map.y) + "]",
        "offset_db = [",
    ]
    lines += ["  [" + ", ".join(f"{v:.4f}" for v in row) + "]," for row in channel_map.offset_db]
    lines.append("]")
    if provenance:
        lines.append("")
        lines.append("[provenance]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in provenance.items()]
    return "\n".join(lines) + "\n"


def polar_to_xy(states) -> tuple[np.ndarray, np.ndarray]:
    """``(X, Y) = (rho cos psi, rho sin psi)`` of states ``[rho, psi, ...]`` (n, >= 2) or one
    state: where a state is on the map."""
    s = np.asarray(states, dtype=float)
    return s[..., 0] * np.cos(s[..., 1]), s[..., 0] * np.sin(s[..., 1])


def path_loss_gain(rho, ref_range: float, exponent: float):
    r"""``(rho_ref / bar rho)^n`` and its derivative in ``rho`` (zero where clamped)."""
    rho = np.asarray(rho, dtype=float)
    lo, hi = RHO_CLAMP[0] * ref_range, RHO_CLAMP[1] * ref_range
    rc = np.clip(np.where(np.isnan(rho), ref_range, rho), lo, hi)  # NaN: the reference
    gain = (ref_range / rc) ** exponent
    dgain = np.where((rho >= lo) & (rho <= hi), -exponent * gain / rc, 0.0)
    return gain, dgain


def map_grid(extent, map_grid_spacing: float):
    """Nodes covering ``extent = (x0, x1, y0, y1)`` at spacing ``map_grid_spacing`` (m).

    ``x = x0 + h * (0, 1, ..., ceil((x1 - x0) / h))`` (so the last node is at or just past
    ``x1``; at least two nodes per axis), likewise ``y``.

    Raises
    ------
    ConfigError
        ``map_grid`` if the spacing is not > 0, ``extent`` if it is not four finite numbers
        with ``x0 < x1`` and ``y0 < y1``.
    """
    h = as_positive("map_grid", map_grid_spacing)
    e = np.asarray(extent, dtype=float).ravel()
    if e.size != 4 or not np.all(np.isfinite(e)) or e[1] <= e[0] or e[3] <= e[2]:
        raise ConfigError(
            f"expected (x0, x1, y0, y1) with x0 < x1 and y0 < y1, got {extent!r}", "extent"
        )
    axes = []
    for lo, hi in ((e[0], e[1]), (e[2], e[3])):
        cells = max(1, math.ceil((hi - lo) / h - 1e-9))
        if cells + 1 > _MAX_NODES:
            raise ConfigError(f"spacing {h:g} m gives more than {_MAX_NODES} nodes", "map_grid")
        axes.append(lo + h * np.arange(cells + 1))
    return axes[0], axes[1]
