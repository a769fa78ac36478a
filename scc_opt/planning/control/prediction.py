r"""Horizon prediction maps of the planned mean (design.md, section "Prediction").

With the stacked inputs ``U = [u_0; ...; u_{N-1}]`` (2N,) and the current mean ``m`` (4,),
the planned mean of the model :math:`\mu_{\tau+1} = A\mu_\tau + B u_\tau`, ``mu_0 = m``, is

.. math::

    \mu_\tau = \Phi_\tau m + G_\tau U, \qquad \Phi_\tau = A^\tau, \qquad
    G_\tau = [A^{\tau-1}B,\ A^{\tau-2}B,\ \dots,\ B,\ 0,\ \dots,\ 0], \qquad \tau = 1..N.

The offsets of the desired trajectory ``c_tau = x_des(tau+1) - A x_des(tau)`` (with
``x_des(0) := m``) are the affine terms of the deviation dynamics
``e_{tau+1} = A e_tau + B u_tau - c_tau``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PredictionMaps", "prediction_maps", "planned_means", "offsets"]


@dataclass(frozen=True, eq=False)
class PredictionMaps:
    """``Phi`` (N, n, n) and ``G`` (N, n, m N) of the module docstring."""

    Phi: np.ndarray
    G: np.ndarray

    @property
    def horizon(self) -> int:
        return int(self.Phi.shape[0])


def prediction_maps(A: np.ndarray, B: np.ndarray, N: int) -> PredictionMaps:
    """Build :class:`PredictionMaps` for ``A`` (n, n), ``B`` (n, m) and horizon ``N``."""
    n, m = B.shape
    Phi = np.zeros((N, n, n))
    G = np.zeros((N, n, m * N))
    Ak = np.eye(n)
    for t in range(N):
        Ak = A @ Ak  # Phi_{t+1} = A^{t+1}
        Phi[t] = Ak
        for j in range(t + 1):
            G[t][:, m * j : m * j + m] = np.linalg.matrix_power(A, t - j) @ B
    return PredictionMaps(Phi, G)


def planned_means(maps: PredictionMaps, m: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``mu_1..mu_N`` (N, n) from ``m`` (n,) and ``U`` (N, m) or (m N,)."""
    U = np.asarray(U).ravel()
    return np.einsum("tij,j->ti", maps.Phi, m) + np.einsum("tij,j->ti", maps.G, U)


def offsets(A: np.ndarray, m: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """``c_tau = x_des(tau+1) - A x_des(tau)`` (N, n), ``x_des(0) := m``; ``xd`` (N, n)."""
    prev = np.vstack([m[None, :], xd[:-1]])
    return xd - prev @ A.T
