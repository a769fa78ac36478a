r"""Inference = variational free-energy minimisation (paper Sec. 4.1; design.md, "Inference").

For a linear-Gaussian model the VFE minimiser over Gaussian ``q`` is the Kalman
posterior. All functions are pure and work on 1-D / 2-D numpy arrays with fixed
shapes: means ``(4,)``, covariances ``(4, 4)``, measurements ``(2,)``.

.. math::

    m^- = A m + B u, \qquad W^- = A W A^\top + Q,

    W = (W^{-,-1} + C^\top R^{-1} C)^{-1}, \qquad
    m = W (C^\top R^{-1} y + W^{-,-1} m^-).

The equations themselves (:func:`predict`, :func:`update` in Joseph form, the selected-rows
update) are computed in :mod:`scc_opt.core.gaussian`, which the model's own check of a
scenario uses too; this module adds the validated :class:`Belief` and the free energies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError
from ..core.gaussian import LOG_2PI
from ..core.validation import MAX_MAGNITUDE, SYMMETRY_RTOL, frozen_array
from ..model.dims import NX

__all__ = ["Belief", "free_energy", "gaussian_vfe"]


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
        ry @ Rinv @ ry + np.trace(C.T @ Rinv @ C @ q_cov) + np.linalg.slogdet(R)[1] + d * LOG_2PI
    )
    e_prior = 0.5 * (
        rx @ Pinv @ rx + np.trace(Pinv @ q_cov) + np.linalg.slogdet(W_pred)[1] + n * LOG_2PI
    )
    entropy = 0.5 * (np.linalg.slogdet(q_cov)[1] + n * (1 + LOG_2PI))
    return float(e_lik + e_prior - entropy)


def gaussian_vfe(m_pred, W_pred, C, R, y) -> float:
    """Negative log evidence ``-log N(y; C m-, C W- C' + R)`` (VFE at its optimum)."""
    S = C @ W_pred @ C.T + R
    r = y - C @ m_pred
    return float(0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(S)[1] + y.size * LOG_2PI))
