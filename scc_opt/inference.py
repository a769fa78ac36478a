r"""Inference = variational free-energy minimisation (paper Sec. 4.1).

For a linear-Gaussian model the VFE minimiser over Gaussian ``q`` is the Kalman
posterior. All functions are pure and work on 1-D / 2-D numpy arrays with fixed
shapes: means ``(4,)``, covariances ``(4, 4)``, measurements ``(2,)``.

.. math::

    m^- = A m + B u, \qquad W^- = A W A^\top + Q,

    W = (W^{-,-1} + C^\top R^{-1} C)^{-1}, \qquad
    m = W (C^\top R^{-1} y + W^{-,-1} m^-).

The update is computed in Joseph form (numerically equal to the information
form above, and keeps ``W`` symmetric positive definite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .model import NX
from .validation import MAX_MAGNITUDE, SYMMETRY_RTOL, frozen_array

__all__ = [
    "Belief",
    "predict",
    "update",
    "update_selected",
    "selected_rows",
    "selection_index",
    "measurement_update",
    "free_energy",
    "gaussian_vfe",
    "posterior_covariance",
]

_LOG_2PI = math.log(2 * math.pi)
_EYE: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A read-only ``n x n`` identity, built once per size."""
    if n not in _EYE:
        eye = np.eye(n)
        eye.setflags(write=False)
        _EYE[n] = eye
    return _EYE[n]


@dataclass(frozen=True, eq=False)
class Belief:
    """Gaussian belief ``N(mean, cov)`` over the state ``x = [rho, psi, v_rho, omega]``.

    Parameters
    ----------
    mean : array_like, shape (4,)
        Finite numbers with ``|x| <= MAX_MAGNITUDE`` (1e50).
    cov : array_like, shape (4, 4)
        Finite, entries ``|x| <= MAX_MAGNITUDE``, symmetric to ``SYMMETRY_RTOL``
        (``|cov - cov'| <= 1e-10 max|cov|`` entrywise; within that tolerance it is
        symmetrised as ``0.5 (cov + cov')``) and positive definite (it must have a
        Cholesky factor).

    Raises
    ------
    ConfigError
        With field ``belief``, saying which of these checks failed.

    Notes
    -----
    A belief is built at every closed-loop step, so the checks are cheap: no
    eigendecomposition, one Cholesky factorisation of a 4x4 matrix.
    """

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean)
        cov = np.asarray(self.cov)
        if mean.dtype.kind not in "iuf" or cov.dtype.kind not in "iuf":
            raise ConfigError(
                f"expected arrays of numbers, got dtypes {mean.dtype} and {cov.dtype}",
                field="belief",
            )
        if mean.shape != (NX,) or cov.shape != (NX, NX):
            raise ConfigError(
                f"expected mean ({NX},) and cov ({NX}, {NX}), got {mean.shape} and {cov.shape}",
                field="belief",
            )
        mean = mean.astype(float, copy=False)
        cov = cov.astype(float, copy=False)
        m_abs, c_abs = np.abs(mean).max(), np.abs(cov).max()
        if not (math.isfinite(m_abs) and math.isfinite(c_abs)):
            raise ConfigError("expected finite mean and covariance", field="belief")
        if m_abs > MAX_MAGNITUDE or c_abs > MAX_MAGNITUDE:
            raise ConfigError(
                f"expected mean and covariance entries with |x| <= {MAX_MAGNITUDE:g}, got"
                f" {max(m_abs, c_abs):.3g}",
                field="belief",
            )
        if not np.all(np.abs(cov - cov.T) <= SYMMETRY_RTOL * c_abs):
            raise ConfigError(
                f"expected a symmetric covariance (|cov - cov'| <= {SYMMETRY_RTOL:g} max|cov|"
                f" entrywise), got an asymmetry of {np.abs(cov - cov.T).max():.3g}",
                field="belief",
            )
        cov = 0.5 * (cov + cov.T)
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ConfigError(
                "expected a positive-definite covariance (no Cholesky factor)", field="belief"
            ) from None
        object.__setattr__(self, "mean", frozen_array(mean))
        object.__setattr__(self, "cov", frozen_array(cov))

    @classmethod
    def trusted(cls, mean: np.ndarray, cov: np.ndarray) -> Belief:
        """A belief built without the checks, for a posterior this library computed itself
        (the closed loop's Kalman update, whose every value is finite-checked; the Joseph
        form keeps it symmetric positive definite). Arrays are copied read-only."""
        b = object.__new__(cls)
        object.__setattr__(b, "mean", frozen_array(mean))
        object.__setattr__(b, "cov", frozen_array(cov))
        return b


def predict(
    m: np.ndarray, W: np.ndarray, A: np.ndarray, B: np.ndarray, u: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Time update: ``(A m + B u, A W A' + Q)``."""
    m_pred = A @ m + B @ u
    W_pred = A @ W @ A.T + Q
    return m_pred, 0.5 * (W_pred + W_pred.T)


def update(
    m_pred: np.ndarray, W_pred: np.ndarray, C: np.ndarray, R: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    r"""Measurement update in Joseph form, with the free energy of the result.

    .. math::

        S = C W^- C^\top + R, \quad K = W^- C^\top S^{-1}, \quad
        m = m^- + K (y - C m^-), \quad
        W = (I - K C) W^- (I - K C)^\top + K R K^\top.

    A 2x2 innovation covariance (the model's ``y = [range, angle]``) is inverted in closed
    form in plain numpy; larger ones by Cholesky.

    Parameters
    ----------
    m_pred : ndarray, shape (n,)
    W_pred : ndarray, shape (n, n)
    C : ndarray, shape (d, n)
    R : ndarray, shape (d, d)
    y : ndarray, shape (d,)

    Returns
    -------
    m : ndarray, shape (n,)
    W : ndarray, shape (n, n)
    F : float
        Variational free energy of the posterior, equal to the negative log
        evidence :math:`-\log \mathcal N(y; C m^-, S)`.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``S`` is not positive definite.
    """
    WC = W_pred @ C.T  # W- C'
    S = C @ WC + R  # innovation covariance
    if S.shape == (2, 2):
        (s11, s12a), (s12b, s22) = S.tolist()  # Python floats: the same IEEE arithmetic
        s12 = 0.5 * (s12a + s12b)
        det = s11 * s22 - s12 * s12
        if not (s11 > 0 and det > 0):
            raise np.linalg.LinAlgError("innovation covariance is not positive definite")
        b = -s12 / det
        Si = np.array([[s22 / det, b], [b, s11 / det]])
        logdet_S = math.log(det)
    else:
        L = np.linalg.cholesky(S)
        Li = np.linalg.inv(L)
        Si = Li.T @ Li
        logdet_S = 2.0 * float(np.sum(np.log(np.diag(L))))
    r = y - C @ m_pred
    K = WC @ Si  # K = W- C' S^-1
    m = m_pred + K @ r
    IKC = _eye(m.size) - K @ C
    W = IKC @ W_pred @ IKC.T + K @ R @ K.T  # Joseph form
    W = 0.5 * (W + W.T)
    F = 0.5 * (float(r @ Si @ r) + logdet_S + y.size * _LOG_2PI)
    return m, W, F


def selected_rows(C: np.ndarray) -> tuple[int, ...] | None:
    """The states a measurement matrix reads, when each row of ``C`` (d, n) is a unit
    vector ``e_j'`` (one state per measurement, as in the model's ``[range, angle]``);
    otherwise None."""
    C = np.asarray(C)
    if C.ndim != 2 or not np.all((C == 0) | (C == 1)) or not np.all(C.sum(axis=1) == 1):
        return None
    return tuple(int(j) for j in np.argmax(C, axis=1))


def selection_index(rows: tuple[int, ...]):
    """An index of the states ``rows`` (from :func:`selected_rows`): a slice when they are
    adjacent (a view, without numpy's fancy-index copy), else the list ``rows``;
    ``x[selection_index(rows)] == C @ x``."""
    if len(rows) == 2 and rows[1] == rows[0] + 1:
        return slice(rows[0], rows[0] + 2)
    return list(rows)


def measurement_update(m_pred, W_pred, C, rows, r_var, y):
    """The Kalman update with ``R = diag(r_var)``: :func:`update_selected` when ``C``
    selects two states ``rows`` (:func:`selected_rows`), :func:`update` otherwise (``rows``
    None, or another number of measurements)."""
    if rows is None or len(rows) != 2:
        return update(m_pred, W_pred, C, np.diag([float(v) for v in r_var]), y)
    return update_selected(m_pred, W_pred, rows, r_var, y)


def update_selected(
    m_pred: np.ndarray, W_pred: np.ndarray, rows: tuple[int, int], r_var, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    r""":func:`update` for ``C = [e_{j_1}'; e_{j_2}']`` (``rows = (j_1, j_2)``, from
    :func:`selected_rows`) and a diagonal ``R = diag(r_var)``: the same Joseph form, with
    every product by ``C`` written as the selection it is.

    .. math::

        S = W^-_{jj} + R, \quad K = W^-_{:, j} S^{-1}, \quad m = m^- + K (y - m^-_j),

        X = (I - K C) W^- = W^- - K (W^-_{:, j})^\top, \quad
        W = X (I - K C)^\top + K R K^\top = X - (X_{:, j} - K R) K^\top,

    symmetrised. The 2x2 ``S`` is inverted in closed form. ``m_pred`` (n,), ``W_pred``
    (n, n), ``r_var`` (2,), ``y`` (2,); returns ``(m (n,), W (n, n), F)`` as
    :func:`update` (equal to rounding, ``tests/test_inference.py``), and raises
    :class:`numpy.linalg.LinAlgError` when ``S`` is not positive definite.
    """
    j1, j2 = rows
    sel = selection_index(rows)
    WC = W_pred[:, sel]  # W- C'  (n, 2)
    r1, r2 = float(r_var[0]), float(r_var[1])
    s11 = float(WC[j1, 0]) + r1  # S = C W- C' + R
    s22 = float(WC[j2, 1]) + r2
    s12 = 0.5 * (float(WC[j1, 1]) + float(WC[j2, 0]))
    det = s11 * s22 - s12 * s12
    if not (s11 > 0 and det > 0):
        raise np.linalg.LinAlgError("innovation covariance is not positive definite")
    b = -s12 / det
    Si = np.array([[s22 / det, b], [b, s11 / det]])
    r = y - m_pred[sel]  # y - C m-
    K = WC @ Si  # K = W- C' S^-1
    m = m_pred + K @ r
    X = W_pred - K @ WC.T  # (I - K C) W-
    rv = r_var if type(r_var) is np.ndarray else np.array([r1, r2])
    W = X - (X[:, sel] - K * rv) @ K.T  # X (I - K C)' + K R K' (Joseph)
    W = 0.5 * (W + W.T)
    e1, e2 = r.tolist()  # r' S^-1 r of the 2x2 inverse above, in Python floats
    quad = (s22 * e1 * e1 + s11 * e2 * e2) / det + 2.0 * b * e1 * e2
    F = 0.5 * (quad + math.log(det) + 2 * _LOG_2PI)
    return m, W, F


def posterior_covariance(W_pred: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Posterior covariance only (information form), shape (n, n)."""
    info = np.linalg.inv(W_pred) + C.T @ np.linalg.solve(R, C)
    P = np.linalg.inv(info)
    return 0.5 * (P + P.T)


def free_energy(
    q_mean: np.ndarray,
    q_cov: np.ndarray,
    m_pred: np.ndarray,
    W_pred: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
) -> float:
    r"""VFE of an arbitrary Gaussian ``q = N(q_mean, q_cov)`` for one update.

    .. math::

        F[q] = \mathbb E_q[-\log p(y\mid x) - \log p(x)] - H[q]
             = -\log p(y) + \mathrm{KL}(q \,\|\, p(x\mid y)) \ge -\log p(y).
    """
    n, d = q_mean.size, y.size
    Rinv = np.linalg.inv(R)
    Pinv = np.linalg.inv(W_pred)
    ry = y - C @ q_mean
    rx = q_mean - m_pred
    e_lik = 0.5 * (
        ry @ Rinv @ ry + np.trace(C.T @ Rinv @ C @ q_cov) + np.linalg.slogdet(R)[1] + d * _LOG_2PI
    )
    e_prior = 0.5 * (
        rx @ Pinv @ rx + np.trace(Pinv @ q_cov) + np.linalg.slogdet(W_pred)[1] + n * _LOG_2PI
    )
    entropy = 0.5 * (np.linalg.slogdet(q_cov)[1] + n * (1 + _LOG_2PI))
    return float(e_lik + e_prior - entropy)


def gaussian_vfe(m_pred, W_pred, C, R, y) -> float:
    """Negative log evidence ``-log N(y; C m-, C W- C' + R)`` (VFE at its optimum)."""
    S = C @ W_pred @ C.T + R
    r = y - C @ m_pred
    return float(0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(S)[1] + y.size * _LOG_2PI))
