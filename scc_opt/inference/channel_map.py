r"""Learning the channel knowledge map: a Gaussian belief over its dB offsets (design.md,
"Channel-map learning").

The CKM offset ``o(p)`` in dB at a point ``p = (X, Y)`` is modelled as the bilinear
interpolant of its values ``o`` (n,) at the nodes of a rectangular grid ``x`` (nx,) by
``y`` (ny,) (``n = nx ny``; node ``(x[i], y[j])`` has the flat index ``j nx + i``, the order
of ``ChannelMap.offset_db.ravel()``):

.. math::

    o(p) = h(p)^\top o, \qquad o \sim \mathcal N(\mu, \Sigma),

with ``h(p)`` (n,) the four bilinear weights of the cell holding ``p``. The prior is
``mu_0`` (zero or a prior map at the nodes) and the squared-exponential kernel
``Sigma_0 = std^2 exp(-|p_a - p_b|^2 / (2 l^2))``, which on a grid is the Kronecker product
``std^2 K_y (x) K_x``. A reading ``z = o(p) + e`` (dB) with variance ``r`` is a scalar linear
Gaussian observation, so the posterior after any sequence of readings is exact Gaussian
regression, computed one reading at a time by the conjugate (Kalman) rank-1 update:

.. math::

    c = \Sigma h, \quad s = h^\top c + r, \quad
    \mu \leftarrow \mu + c\,(z - h^\top\mu)/s, \quad
    \Sigma \leftarrow \Sigma - c c^\top / s.

The covariance is stored as ``Sigma = B - U' U``: ``B`` the prior (implicit, from the two
small kernel matrices) or a dense matrix, and ``U`` (m, n) one row ``c / sqrt(s)`` per
reading since ``B``. A reading then costs ``O(n m)`` (never a dense ``n x n`` pass); every
``fold_every`` readings ``U`` is folded into a dense ``B`` (``O(n^2 fold_every)`` once), so
``m`` stays bounded. All functions are pure: a belief never changes after construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import MAX_MAGNITUDE, as_finite, as_positive, frozen_array
from ..model.channel import ChannelMap, map_grid

__all__ = [
    "MapBelief",
    "position_xy",
    "reading_variance",
    "update",
    "map_prior",
    "clamp_to_grid",
    "inside_grid",
    "planned_cov",
    "information_gain",
    "information_gain_grad",
    "expected_inverse_gain",
    "DEFAULT_READING_STD_DB",
    "DEFAULT_FOLD_EVERY",
]

#: Default std (dB) of one subcarrier's SNR reading; ``k`` subcarriers give ``1/sqrt(k)`` of
#: it (design.md, "Channel-map learning").
DEFAULT_READING_STD_DB = 1.0
#: Readings kept as low-rank rows before they are folded into a dense covariance.
DEFAULT_FOLD_EVERY = 512
_MAX_NODES = 10_000
#: A point this far outside the grid (relative to the grid's span) is rounding: clamped.
_EDGE_RTOL = 1e-12
_DB = math.log(10.0) / 10.0


class _Rows:
    """A growable row buffer shared by successive beliefs (private).

    A belief owns the first ``m`` rows; appending to a belief whose ``m`` is the buffer's
    length writes in place, any other append (a branch from an older belief) copies. So
    the rows a belief sees never change.
    """

    __slots__ = ("data", "used")

    def __init__(self, n: int, cap: int):
        self.data = np.empty((cap, n))
        self.used = 0


@dataclass(frozen=True, eq=False)
class MapBelief:
    r"""A Gaussian belief over the CKM offsets (dB) at the nodes of a rectangular grid.

    Build it with :meth:`prior`, :meth:`from_channel_map` or :meth:`on_grid`; update it
    with :func:`update`. Shapes: ``n = nx ny`` nodes, node ``(x[i], y[j])`` at flat index
    ``j nx + i``.

    Parameters
    ----------
    x : ndarray, shape (nx,)
        Strictly increasing node abscissae (m), ``nx >= 2``.
    y : ndarray, shape (ny,)
        Strictly increasing node ordinates (m), ``ny >= 2``.
    map_prior_std_db : float
        Prior std of each node's offset (dB), > 0.
    map_length_scale : float
        Length scale ``l`` (m) of the squared-exponential prior kernel, > 0.
    mean : ndarray, shape (n,)
        Posterior mean of the node offsets (dB).
    prior_mean : ndarray, shape (n,)
        The prior mean ``mu_0``.
    readings : int
        Number of readings absorbed since the prior.
    fold_every : int or None
        Rows of ``U`` after which they are folded into a dense base covariance (None:
        never).

    Notes
    -----
    The covariance is ``Sigma = B - U' U`` (module docstring); :attr:`cov` materialises it
    (``O(n^2 m)``, for inspection and tests), :meth:`cov_block` reads any sub-block in
    ``O(|a| |b| (m + 1))``.
    """

    x: np.ndarray
    y: np.ndarray
    map_prior_std_db: float
    map_length_scale: float
    mean: np.ndarray
    prior_mean: np.ndarray
    readings: int = 0
    fold_every: int | None = DEFAULT_FOLD_EVERY
    _kx: np.ndarray = field(default=None, repr=False)
    _ky: np.ndarray = field(default=None, repr=False)
    _base: np.ndarray | None = field(default=None, repr=False)
    _rows: _Rows | None = field(default=None, repr=False)
    _m: int = field(default=0, repr=False)

    def __post_init__(self):
        if self._kx is None or self._ky is None:
            raise ConfigError(
                "build a MapBelief with MapBelief.prior, .from_channel_map or .on_grid",
                "MapBelief",
            )

    # -- construction ------------------------------------------------------------------
    @classmethod
    def prior(
        cls,
        x,
        y,
        map_prior_std_db: float,
        map_length_scale: float,
        prior_mean=None,
        *,
        fold_every: int | None = DEFAULT_FOLD_EVERY,
    ) -> MapBelief:
        r"""The prior ``N(mu_0, Sigma_0)`` on the grid ``x`` by ``y``.

        Parameters
        ----------
        x, y : array_like, shapes (nx,), (ny,)
            Strictly increasing node coordinates (m), at least 2 each, ``nx ny <= 10^4``.
        map_prior_std_db : float
            ``std`` in ``k(p, q) = std^2 exp(-|p - q|^2 / (2 l^2))`` (dB), > 0.
        map_length_scale : float
            ``l`` (m), > 0.
        prior_mean : array_like, shape (ny, nx) or (n,), optional
            ``mu_0`` in dB (default zero).
        fold_every : int or None
            See the class. ``>= 1``.

        Raises
        ------
        ConfigError
            Naming the field: ``map_prior_std_db``, ``map_length_scale``, ``x``, ``y``,
            ``prior_mean`` or ``fold_every``.
        """
        x, y = _axis(x, "x"), _axis(y, "y")
        n = x.size * y.size
        if n > _MAX_NODES:
            raise ConfigError(f"expected at most {_MAX_NODES} nodes, got {n}", "map_grid")
        std = as_positive("map_prior_std_db", map_prior_std_db)
        ls = as_positive("map_length_scale", map_length_scale)
        if prior_mean is None:
            mu0 = np.zeros(n)
        else:
            mu0 = np.asarray(prior_mean, dtype=float).reshape(-1)
            if mu0.size != n or not np.all(np.isfinite(mu0)):
                raise ConfigError(
                    f"expected {n} finite offsets (ny x nx = {y.size} x {x.size})",
                    "prior_mean",
                )
        if fold_every is not None and (isinstance(fold_every, bool) or int(fold_every) < 1):
            raise ConfigError(f"expected an integer >= 1 or None, got {fold_every!r}", "fold_every")
        kx = np.exp(-0.5 * ((x[:, None] - x[None, :]) / ls) ** 2)
        ky = np.exp(-0.5 * ((y[:, None] - y[None, :]) / ls) ** 2)
        mu0 = frozen_array(mu0)
        return cls(
            x=frozen_array(x),
            y=frozen_array(y),
            map_prior_std_db=std,
            map_length_scale=ls,
            mean=mu0,
            prior_mean=mu0,
            readings=0,
            fold_every=None if fold_every is None else int(fold_every),
            _kx=frozen_array(kx),
            _ky=frozen_array(ky),
        )

    @classmethod
    def from_channel_map(
        cls,
        cmap: ChannelMap,
        map_prior_std_db: float,
        map_length_scale: float,
        *,
        use_offsets: bool = True,
        fold_every: int | None = DEFAULT_FOLD_EVERY,
    ) -> MapBelief:
        """The prior on a :class:`ChannelMap`'s own grid; its offsets as the prior mean
        (``use_offsets``) or zero."""
        mu0 = cmap.offset_db if use_offsets else None
        return cls.prior(
            cmap.x, cmap.y, map_prior_std_db, map_length_scale, mu0, fold_every=fold_every
        )

    @classmethod
    def on_grid(
        cls,
        extent,
        map_grid_spacing: float,
        map_prior_std_db: float,
        map_length_scale: float,
        prior_map: ChannelMap | None = None,
        *,
        fold_every: int | None = DEFAULT_FOLD_EVERY,
    ) -> MapBelief:
        """The prior on :func:`map_grid` ``(extent, map_grid_spacing)``; the prior mean is
        ``prior_map``'s offset at the nodes (its spline, clamped outside it) or zero."""
        x, y = map_grid(extent, map_grid_spacing)
        mu0 = None
        if prior_map is not None:
            X, Y = np.meshgrid(x, y)
            mu0 = prior_map.offset(X, Y)
        return cls.prior(x, y, map_prior_std_db, map_length_scale, mu0, fold_every=fold_every)

    # -- the grid ----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``: the shape of the node field (``mean.reshape(shape)``)."""
        return self.y.size, self.x.size

    @property
    def n(self) -> int:
        """Number of nodes ``nx ny``."""
        return self.x.size * self.y.size

    @cached_property
    def nodes(self) -> np.ndarray:
        """Node coordinates, shape (n, 2), row ``j nx + i`` = ``(x[i], y[j])``."""
        X, Y = np.meshgrid(self.x, self.y)
        return np.column_stack([X.ravel(), Y.ravel()])

    def _cells(self, points, name: str):
        """Cell indices ``(i, j)`` and local coordinates ``(tx, ty)`` in ``[0, 1]``."""
        p = np.asarray(points, dtype=float)
        if p.ndim == 0 or p.shape[-1] != 2:
            raise ConfigError(f"expected points of shape (2,) or (P, 2), got {p.shape}", name)
        p = p.reshape(-1, 2)
        x, y = self.x, self.y
        out = []
        for c, ax in ((0, x), (1, y)):
            v = p[:, c]
            tol = _EDGE_RTOL * (ax[-1] - ax[0])
            bad = ~np.isfinite(v) | (v < ax[0] - tol) | (v > ax[-1] + tol)
            if np.any(bad):
                k = int(np.argmax(bad))
                raise ConfigError(
                    f"point {k} = ({p[k, 0]:g}, {p[k, 1]:g}) is outside the map grid"
                    f" [{x[0]:g}, {x[-1]:g}] x [{y[0]:g}, {y[-1]:g}] m",
                    name,
                )
            v = np.clip(v, ax[0], ax[-1])
            i = np.clip(np.searchsorted(ax, v, side="right") - 1, 0, ax.size - 2)
            h = ax[i + 1] - ax[i]
            out.append((i, (v - ax[i]) / h, h))
        return out

    def weights(self, points, name: str = "points"):
        r"""The bilinear interpolation weights ``h(p)``: four nonzeros per point.

        Parameters
        ----------
        points : array_like, shape (2,) or (P, 2)
            Points ``(X, Y)`` in metres inside the grid (a point outside by more than
            ``1e-12`` of the grid's span is an error; closer ones are clamped).

        Returns
        -------
        idx : ndarray of int, shape (P, 4)
            Flat node indices of the corners ``(i, j), (i+1, j), (i, j+1), (i+1, j+1)``.
        w : ndarray, shape (P, 4)
            ``(1-tx)(1-ty), tx(1-ty), (1-tx)ty, tx ty`` with ``tx = (X - x_i)/(x_{i+1} - x_i)``
            (likewise ``ty``); they sum to 1. The cell is the one with ``x_i <= X <
            x_{i+1}`` (the last cell for ``X = x[-1]``).
        """
        (i, tx, _), (j, ty, _) = self._cells(points, name)
        nx = self.x.size
        base = j * nx + i
        idx = np.column_stack([base, base + 1, base + nx, base + nx + 1])
        w = np.column_stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty])
        return idx, w

    def weight_grads(self, points, name: str = "points"):
        r"""``d h / d X`` and ``d h / d Y`` at the four nonzeros of :meth:`weights`.

        The weights are linear in ``X`` (and in ``Y``) inside a cell, so these are exact
        there; on a cell boundary they are the one-sided derivatives of the cell
        :meth:`weights` picks (the right / upper one), since ``h`` has a kink there.

        Returns
        -------
        idx : ndarray of int, shape (P, 4)
        dwx, dwy : ndarray, shape (P, 4)
            ``(-(1-ty), 1-ty, -ty, ty) / dx`` and ``(-(1-tx), -tx, 1-tx, tx) / dy``.
        """
        (i, tx, hx), (j, ty, hy) = self._cells(points, name)
        nx = self.x.size
        base = j * nx + i
        idx = np.column_stack([base, base + 1, base + nx, base + nx + 1])
        dwx = np.column_stack([-(1 - ty), 1 - ty, -ty, ty]) / hx[:, None]
        dwy = np.column_stack([-(1 - tx), -tx, 1 - tx, tx]) / hy[:, None]
        return idx, dwx, dwy

    def observation_matrix(self, points) -> np.ndarray:
        """``H`` (P, n): row ``p`` is ``h(points[p])`` (dense; for inspection and tests)."""
        idx, w = self.weights(points)
        H = np.zeros((idx.shape[0], self.n))
        np.add.at(H, (np.arange(idx.shape[0])[:, None], idx), w)
        return H

    # -- the covariance ----------------------------------------------------------------
    @property
    def _U(self) -> np.ndarray:
        if self._rows is None:
            return np.zeros((0, self.n))
        return self._rows.data[: self._m]

    def _base_block(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if self._base is not None:
            return self._base[np.ix_(a, b)]
        nx = self.x.size
        ia, ja, ib, jb = a % nx, a // nx, b % nx, b // nx
        s2 = self.map_prior_std_db**2
        return s2 * self._ky[np.ix_(ja, jb)] * self._kx[np.ix_(ia, ib)]

    def _base_rows(self, a: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``B[:, a] @ w`` (n,) for four corner indices ``a`` and weights ``w``."""
        if self._base is not None:
            return w @ self._base[a]  # rows of a symmetric matrix: contiguous
        nx = self.x.size
        ia, ja = a % nx, a // nx
        s2 = self.map_prior_std_db**2
        # sum_c w_c ky[:, j_c] (x) kx[:, i_c] as a (ny, nx) field
        return s2 * np.einsum("c,yc,xc->yx", w, self._ky[:, ja], self._kx[:, ia]).ravel()

    def cov_block(self, a, b) -> np.ndarray:
        """``Sigma[a][:, b]`` for flat node index arrays ``a`` (A,), ``b`` (B,)."""
        a = np.asarray(a, dtype=np.intp).ravel()
        b = np.asarray(b, dtype=np.intp).ravel()
        out = self._base_block(a, b)
        if self._m:
            U = self._U
            out = out - U[:, a].T @ U[:, b]
        return out

    @property
    def cov(self) -> np.ndarray:
        """The node covariance ``Sigma`` (n, n), materialised (``O(n^2 (m + 1))``)."""
        if self._base is not None:
            B = np.array(self._base)
        else:
            B = self.map_prior_std_db**2 * np.kron(self._ky, self._kx)
        if self._m:
            U = self._U
            B -= U.T @ U
        return 0.5 * (B + B.T)

    @property
    def node_std(self) -> np.ndarray:
        """Posterior std of each node's offset (n,) in dB (``O(n m)``)."""
        if self._base is not None:
            d = np.diag(self._base).copy()
        else:
            d = np.full(self.n, self.map_prior_std_db**2)
        if self._m:
            U = self._U
            d -= np.einsum("mn,mn->n", U, U)
        return np.sqrt(np.maximum(d, 0.0))

    # -- the offset at points ----------------------------------------------------------
    def offset_mean(self, points) -> np.ndarray:
        """Posterior mean offset ``h(p)' mu`` (dB), shape (P,)."""
        idx, w = self.weights(points)
        return np.einsum("pc,pc->p", w, self.mean[idx])

    def offset_var(self, points) -> np.ndarray:
        """Posterior variance ``h(p)' Sigma h(p)`` (dB^2), shape (P,)."""
        idx, w = self.weights(points)
        out = np.empty(idx.shape[0])
        for p in range(idx.shape[0]):
            out[p] = w[p] @ self.cov_block(idx[p], idx[p]) @ w[p]
        return np.maximum(out, 0.0)

    def offset_std(self, points) -> np.ndarray:
        """Posterior std of the offset (dB), shape (P,)."""
        return np.sqrt(self.offset_var(points))

    def offset_mean_grad(self, points) -> np.ndarray:
        """Gradient of the posterior-mean offset in ``(X, Y)`` (dB/m), shape (P, 2).

        Piecewise constant in ``X`` for fixed ``Y`` (and conversely): the one-sided value of
        the cell :meth:`weights` picks on a cell boundary.
        """
        idx, dwx, dwy = self.weight_grads(points)
        m = self.mean[idx]
        return np.column_stack([np.einsum("pc,pc->p", dwx, m), np.einsum("pc,pc->p", dwy, m)])


def map_prior(sensing, *, fold_every: int | None = DEFAULT_FOLD_EVERY) -> MapBelief:
    """The prior belief of a ``channel = "learned"`` :class:`~scc_opt.model.SensingModel`:
    its grid and prior mean (:attr:`~scc_opt.model.SensingModel.map_nodes`),
    ``map_prior_std_db`` and ``map_length_scale``."""
    x, y, mu0 = sensing.map_nodes
    return MapBelief.prior(
        x, y, sensing.map_prior_std_db, sensing.map_length_scale, mu0, fold_every=fold_every
    )


def clamp_to_grid(belief: MapBelief, points) -> np.ndarray:
    """``points`` (P, 2) clamped to the grid (a non-finite coordinate to its first node): a
    planned position off the grid reads the edge (design.md, "Channel-map learning")."""
    p = np.array(points, dtype=float).reshape(-1, 2)
    for c, ax in ((0, belief.x), (1, belief.y)):
        p[:, c] = np.clip(
            np.nan_to_num(p[:, c], nan=ax[0], posinf=ax[-1], neginf=ax[0]), ax[0], ax[-1]
        )
    return p


def inside_grid(belief: MapBelief, point) -> bool:
    """True if ``point`` (2,) lies on the grid (edges included)."""
    X, Y = float(point[0]), float(point[1])
    x, y = belief.x, belief.y
    return bool(x[0] <= X <= x[-1] and y[0] <= Y <= y[-1])


def position_xy(mean, cov):
    r"""The position ``p = (X, Y) = (rho cos psi, rho sin psi)`` and its covariance.

    Parameters
    ----------
    mean : array_like, shape (>= 2,)
        A state ``[rho, psi, ...]`` (only the first two entries are read).
    cov : array_like, shape (>= 2, >= 2)
        Its covariance (the top-left 2 x 2 block is read).

    Returns
    -------
    p : ndarray, shape (2,)
    P_pos : ndarray, shape (2, 2)
        ``J P_{rho psi} J'`` with the Jacobian of the map ``(rho, psi) -> (X, Y)`` that
        :mod:`scc_opt.model.channel` uses,
        ``J = [[cos psi, -rho sin psi], [sin psi, rho cos psi]]`` (first order).
    """
    m = np.asarray(mean, dtype=float).ravel()
    W = np.asarray(cov, dtype=float)
    rho, psi = m[0], m[1]
    c, s = math.cos(psi), math.sin(psi)
    J = np.array([[c, -rho * s], [s, rho * c]])
    P = J @ W[:2, :2] @ J.T
    return np.array([rho * c, rho * s]), 0.5 * (P + P.T)


def _reading_std(reading_std_db) -> float:
    return as_positive("snr_reading_std_db", reading_std_db)


def _k(k, shape=None) -> np.ndarray:
    arr = np.asarray(k, dtype=float)
    if shape is not None:
        try:
            arr = np.broadcast_to(arr, shape)
        except ValueError:
            raise ConfigError(f"expected shape {shape}, got {arr.shape}", "k") from None
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0) or np.any(arr > MAX_MAGNITUDE):
        raise ConfigError(f"expected subcarriers k > 0, got {k!r}", "k")
    return arr


def reading_variance(
    belief: MapBelief,
    p_hat,
    P_pos,
    k,
    reading_std_db: float = DEFAULT_READING_STD_DB,
    extra_grad=None,
) -> float:
    r"""Variance (dB^2) of a reading attributed to the predicted position ``p_hat``.

    .. math::

        r = \frac{s^2}{k} + g^\top P_{pos}\, g, \qquad
        g = \nabla_p \big(h(p)^\top \mu\big)\big|_{\hat p},

    ``s`` = ``reading_std_db`` (one subcarrier), ``k`` subcarriers averaged, and the
    position error ``p - p_hat ~ N(0, P_pos)`` propagated to first order through the
    posterior-mean map (its gradient :meth:`MapBelief.offset_mean_grad`).

    Parameters
    ----------
    p_hat : array_like, shape (2,)
        Predicted position ``(X, Y)`` in metres (inside the grid).
    P_pos : array_like, shape (2, 2)
        Its covariance in ``(X, Y)`` (see :func:`position_xy`), symmetric PSD.
    k : float
        Subcarriers used (> 0).
    extra_grad : array_like, shape (2,), optional
        A known part of the reading's slope in ``(X, Y)`` (dB/m) added to ``g``: the
        path-loss term the closed loop subtracts at ``p_hat`` (design.md, "Channel-map
        learning").
    """
    s = _reading_std(reading_std_db)
    kk = float(_k(k))
    P = np.asarray(P_pos, dtype=float)
    if P.shape != (2, 2) or not np.all(np.isfinite(P)):
        raise ConfigError(f"expected a finite (2, 2) covariance, got shape {P.shape}", "P_pos")
    idx, dwx, dwy = belief.weight_grads(np.asarray(p_hat, dtype=float).reshape(1, 2), "p_hat")
    m = belief.mean[idx[0]]
    g = np.array([dwx[0] @ m, dwy[0] @ m])
    if extra_grad is not None:
        g = g + np.asarray(extra_grad, dtype=float).reshape(2)
    return s * s / kk + max(float(g @ P @ g), 0.0)


def update(
    belief: MapBelief,
    p_hat,
    P_pos,
    z: float,
    k,
    reading_std_db: float = DEFAULT_READING_STD_DB,
    extra_grad=None,
) -> MapBelief:
    r"""The posterior after one SNR-offset reading ``z`` (dB) attributed to ``p_hat``.

    The conjugate rank-1 update with ``h = h(p_hat)`` and ``r`` =
    :func:`reading_variance` ``(belief, p_hat, P_pos, k, reading_std_db)``:
    ``c = Sigma h`` (n,), ``s = h' c + r``, ``mu + c (z - h' mu) / s``,
    ``Sigma - c c' / s`` (stored as one more row ``c / sqrt(s)`` of ``U``). Exact for the
    linear-Gaussian reading model; the only approximation is the first-order position
    term in ``r``. ``O(n m)`` for ``m`` rows since the last fold.

    Parameters
    ----------
    belief : MapBelief
    p_hat : array_like, shape (2,)
        Predicted position ``(X, Y)`` (m) inside the grid.
    P_pos : array_like, shape (2, 2)
        Its covariance (m^2).
    z : float
        The reading: measured SNR offset in dB at the true position.
    k : float
        Subcarriers the reading averaged (> 0).
    reading_std_db : float
        One subcarrier's reading std in dB (> 0).
    extra_grad : array_like, shape (2,), optional
        See :func:`reading_variance`.

    Returns
    -------
    MapBelief
        A new belief; ``belief`` is unchanged.
    """
    z = as_finite("z", z)
    r = reading_variance(belief, p_hat, P_pos, k, reading_std_db, extra_grad)
    idx, w = belief.weights(np.asarray(p_hat, dtype=float).reshape(1, 2), "p_hat")
    idx, w = idx[0], w[0]
    c = belief._base_rows(idx, w)
    m = belief._m
    U = belief._U
    if m:
        c = c - U.T @ (U[:, idx] @ w)
    s = float(w @ c[idx]) + r
    innov = z - float(w @ belief.mean[idx])
    mean = belief.mean + c * (innov / s)
    mean.setflags(write=False)
    row = c / math.sqrt(s)

    rows = belief._rows
    if rows is not None and rows.used == m and m < rows.data.shape[0]:
        rows.data[m] = row
        rows.used = m + 1
    else:  # a fresh buffer (first reading, full, or a branch from an older belief)
        cap = max(16, 2 * (m + 1))
        if belief.fold_every is not None:
            cap = min(cap, belief.fold_every)
        new = _Rows(belief.n, max(cap, m + 1))
        new.data[:m] = U
        new.data[m] = row
        new.used = m + 1
        rows = new
    m += 1
    base = belief._base
    if belief.fold_every is not None and m >= belief.fold_every:
        Uf = rows.data[:m]
        if base is None:
            base = belief.map_prior_std_db**2 * np.kron(belief._ky, belief._kx)
            base -= Uf.T @ Uf  # U'U is a symmetric rank-m product (syrk): B stays symmetric
        else:
            base = base - Uf.T @ Uf
        base.setflags(write=False)
        rows, m = None, 0
    return MapBelief(
        x=belief.x,
        y=belief.y,
        map_prior_std_db=belief.map_prior_std_db,
        map_length_scale=belief.map_length_scale,
        mean=mean,
        prior_mean=belief.prior_mean,
        readings=belief.readings + 1,
        fold_every=belief.fold_every,
        _kx=belief._kx,
        _ky=belief._ky,
        _base=base,
        _rows=rows,
        _m=m,
    )


def _planned(belief: MapBelief, positions, k, reading_std_db):
    """``A = H Sigma H'`` (N, N), ``d = s^2 / k`` (N,), and the pieces of the gradient."""
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 1:
        raise ConfigError(f"expected planned positions (N, 2), got shape {P.shape}", "positions")
    N = P.shape[0]
    s = _reading_std(reading_std_db)
    kk = _k(k, (N,))
    idx, w = belief.weights(P, "positions")
    S = belief.cov_block(idx.ravel(), idx.ravel()).reshape(N, 4, N, 4)
    SH = np.einsum("tasb,sb->tas", S, w)  # (N, 4, N): Sigma[nodes_t, :] h_s
    A = np.einsum("ta,tas->ts", w, SH)
    A = 0.5 * (A + A.T)
    return P, idx, SH, A, s * s / kk, kk


def planned_cov(belief: MapBelief, positions) -> np.ndarray:
    """``A = H Sigma H'`` (N, N): the posterior covariance of the offsets at the planned
    ``positions`` (N, 2), inside the grid (what the epistemic term of the planners needs;
    ``O(N^2 (m + 16))``)."""
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 1:
        raise ConfigError(f"expected planned positions (N, 2), got shape {P.shape}", "positions")
    N = P.shape[0]
    idx, w = belief.weights(P, "positions")
    S = belief.cov_block(idx.ravel(), idx.ravel()).reshape(N, 4, N, 4)
    A = np.einsum("ta,tasb,sb->ts", w, S, w)
    return 0.5 * (A + A.T)


def information_gain(
    belief: MapBelief, positions, k, reading_std_db: float = DEFAULT_READING_STD_DB
) -> float:
    r"""Expected information (nats) that readings at ``positions`` with ``k`` subcarriers
    carry about the map:

    .. math::

        I = \tfrac12 \log\det\big(I_N + D^{-1/2} H \Sigma H^\top D^{-1/2}\big),
        \qquad D = \operatorname{diag}(s^2 / k_\tau),

    the mutual information between the node offsets and the ``N`` readings (it does not
    depend on the readings' values). ``O(N^2 (m + 16) + N^3)``.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Planned positions ``mu_tau`` (m), inside the grid.
    k : array_like, shape (N,) or scalar
        Planned subcarriers (> 0, real allowed).
    reading_std_db : float
        ``s``, one subcarrier's reading std (dB).
    """
    _, _, _, A, d, _ = _planned(belief, positions, k, reading_std_db)
    q = 1.0 / np.sqrt(d)
    M = np.eye(d.size) + q[:, None] * A * q[None, :]
    L = np.linalg.cholesky(M)
    return float(np.sum(np.log(np.diag(L))))


def information_gain_grad(
    belief: MapBelief, positions, k, reading_std_db: float = DEFAULT_READING_STD_DB
):
    r""":func:`information_gain` and its gradients in the positions and in ``k``.

    With ``G = (D + A)^{-1}``, ``A = H Sigma H'`` and ``M`` as in
    :func:`information_gain` (``D G = D^{1/2} M^{-1} D^{-1/2}``):

    .. math::

        \frac{\partial I}{\partial p_{\tau c}}
            = \sum_\sigma G_{\tau\sigma}\,
              \Big(\frac{\partial h_\tau}{\partial p_{\tau c}}\Big)^\top \Sigma h_\sigma,
        \qquad
        \frac{\partial I}{\partial k_\tau}
            = \frac{1 - [M^{-1}]_{\tau\tau}}{2 k_\tau}.

    ``dh/dp`` is exact inside a cell; on a cell boundary it is the one-sided derivative
    of the cell :meth:`MapBelief.weights` picks (``I`` has a kink there).

    Returns
    -------
    I : float
    dI_dpos : ndarray, shape (N, 2)
    dI_dk : ndarray, shape (N,)
    """
    P, idx, SH, A, d, kk = _planned(belief, positions, k, reading_std_db)
    q = 1.0 / np.sqrt(d)
    M = np.eye(d.size) + q[:, None] * A * q[None, :]
    L = np.linalg.cholesky(M)
    info = float(np.sum(np.log(np.diag(L))))
    Minv = np.linalg.inv(M)
    Minv = 0.5 * (Minv + Minv.T)
    G = q[:, None] * Minv * q[None, :]
    _, dwx, dwy = belief.weight_grads(P, "positions")
    T = np.einsum("tas,ts->ta", SH, G)  # sum_s G_ts Sigma[nodes_t, :] h_s
    grad = np.column_stack([np.einsum("ta,ta->t", dwx, T), np.einsum("ta,ta->t", dwy, T)])
    dk = (1.0 - np.diag(Minv)) / (2.0 * kk)
    return info, grad, dk


def expected_inverse_gain(belief: MapBelief, points) -> np.ndarray:
    r"""``E[10^{-o/10}]`` under the posterior at ``points`` (P, 2): the expected factor the
    map puts on ``1 / gamma``.

    ``o ~ N(mu, sigma^2)`` at each point, so ``10^{-o/10} = exp(-c o)`` with
    ``c = ln 10 / 10`` is lognormal and

    .. math::

        E[10^{-o/10}] = 10^{-\mu/10} \exp\big((\sigma \ln 10 / 10)^2 / 2\big).
    """
    mu = belief.offset_mean(points)
    var = belief.offset_var(points)
    return 10.0 ** (-mu / 10.0) * np.exp(0.5 * _DB**2 * var)


def _axis(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.ndim != 1 or arr.size < 2:
        raise ConfigError("expected a flat list of at least 2 numbers (metres)", name)
    if not np.all(np.isfinite(arr)) or not np.all(np.diff(arr) > 0):
        raise ConfigError("expected finite, strictly increasing values", name)
    return arr
