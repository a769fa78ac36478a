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
from scipy.linalg import cho_factor, cho_solve

from .errors import ConfigError
from .validation import frozen_array

__all__ = [
    "Belief",
    "predict",
    "update",
    "free_energy",
    "gaussian_vfe",
    "posterior_covariance",
]

_LOG_2PI = math.log(2 * math.pi)


@dataclass(frozen=True, eq=False)
class Belief:
    """Gaussian belief ``N(mean, cov)`` over the state.

    Parameters
    ----------
    mean : array_like, shape (n,)
    cov : array_like, shape (n, n)
        Symmetric positive definite.
    """

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=float)
        cov = np.asarray(self.cov, dtype=float)
        if mean.ndim != 1 or cov.shape != (mean.size, mean.size):
            raise ConfigError(
                f"expected mean (n,) and cov (n, n), got {mean.shape} and {cov.shape}",
                field="belief",
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ConfigError("expected finite mean and covariance", field="belief")
        object.__setattr__(self, "mean", frozen_array(mean))
        object.__setattr__(self, "cov", frozen_array(0.5 * (cov + cov.T)))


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

    Returns
    -------
    m : ndarray, shape (n,)
    W : ndarray, shape (n, n)
    F : float
        Variational free energy of the posterior, equal to the negative log
        evidence :math:`-\log \mathcal N(y; C m^-, C W^- C^\top + R)`.
    """
    S = C @ W_pred @ C.T + R  # innovation covariance
    cS = cho_factor(S, lower=True)
    r = y - C @ m_pred
    K = cho_solve(cS, C @ W_pred).T  # K = W- C' S^-1
    m = m_pred + K @ r
    IKC = np.eye(m.size) - K @ C
    W = IKC @ W_pred @ IKC.T + K @ R @ K.T  # Joseph form
    W = 0.5 * (W + W.T)
    logdet_S = 2.0 * np.sum(np.log(np.diag(cS[0])))
    F = 0.5 * (r @ cho_solve(cS, r) + logdet_S + y.size * _LOG_2PI)
    return m, W, float(F)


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
