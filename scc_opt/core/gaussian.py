r"""Linear-Gaussian algebra: the Kalman predict and update equations (design.md, "Inference").

Pure functions over fixed-shape numpy arrays, shared by the filter
(:mod:`scc_opt.inference`) and by the model's own check that the closed loop's covariance
recursion stays positive definite (:class:`scc_opt.model.Scenario`). Shapes: means
``(n,)``, covariances ``(n, n)``, measurement matrices ``(d, n)``, measurements ``(d,)``.

.. math::

    m^- = A m + B u, \qquad W^- = A W A^\top + Q,

    W = (W^{-,-1} + C^\top R^{-1} C)^{-1}, \qquad
    m = W (C^\top R^{-1} y + W^{-,-1} m^-).

The update is computed in Joseph form (numerically equal to the information form above,
and keeps ``W`` symmetric positive definite).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "predict",
    "update",
    "update_selected",
    "selected_rows",
    "selection_index",
    "measurement_update",
    "innovation_nis",
    "posterior_covariance",
]

LOG_2PI = math.log(2 * math.pi)
_EYE: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A read-only ``n x n`` identity, built once per size."""
    if n not in _EYE:
        eye = np.eye(n)
        eye.setflags(write=False)
        _EYE[n] = eye
    return _EYE[n]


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
    F = 0.5 * (float(r @ Si @ r) + logdet_S + y.size * LOG_2PI)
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
    F = 0.5 * (quad + math.log(det) + 2 * LOG_2PI)
    return m, W, F


def innovation_nis(m_pred, W_pred, C, r_var, y) -> float:
    r"""The normalised innovation squared ``r' S^-1 r`` of a measurement ``y`` (d,), with
    ``r = y - C m^-`` and ``S = C W^- C' + diag(r_var)`` (design.md, "Inference": the gate);
    chi-square with ``d`` degrees of freedom when the filter is consistent. Raises
    :class:`numpy.linalg.LinAlgError` when ``S`` is not positive definite."""
    S = C @ W_pred @ C.T + np.diag([float(v) for v in r_var])
    r = y - C @ m_pred
    L = np.linalg.cholesky(0.5 * (S + S.T))
    z = np.linalg.solve(L, r)
    return float(z @ z)


def posterior_covariance(W_pred: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Posterior covariance only (information form), shape (n, n)."""
    info = np.linalg.inv(W_pred) + C.T @ np.linalg.solve(R, C)
    P = np.linalg.inv(info)
    return 0.5 * (P + P.T)
