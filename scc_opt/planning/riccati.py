r"""Riccati recursions shared by the control QP and the coupled sensing program.

design.md, section "Terminal weight" and section "Coupled sensing: the LQG weights".

* :func:`dare_terminal` -- the stabilising solution of the discrete algebraic Riccati
  equation :math:`S = Q + A^\top S A - A^\top S B (R + B^\top S B)^{-1} B^\top S A`.
* :func:`finite_horizon_weights` -- the backward recursion of the finite-horizon LQR that
  weights each planned posterior covariance by its effect on the expected control cost:

  .. math::

      S_{N+1} = Q_f, \quad
      L_\tau = (R_s + B^\top S_{\tau+1} B)^{-1} B^\top S_{\tau+1} A, \quad
      \Gamma_\tau = L_\tau^\top (B^\top S_{\tau+1} B + R_s) L_\tau = G_\tau^\top G_\tau,

      S_\tau = Q_s + A^\top S_{\tau+1} (A - B L_\tau).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

__all__ = ["RiccatiWeights", "dare_terminal", "finite_horizon_weights"]


def dare_terminal(A, B, Q, R) -> np.ndarray:
    """DARE solution ``S`` (n, n) for ``(A, B, Q, R)``; shapes (n, n), (n, m), (n, n), (m, m)."""
    return solve_discrete_are(A, B, Q, R)


@dataclass(frozen=True, eq=False)
class RiccatiWeights:
    """Finite-horizon LQG weights.

    Attributes
    ----------
    gammas : ndarray, shape (N, n, n)
        ``Gamma_1..Gamma_N``.
    factors : ndarray, shape (N, m, n)
        ``G_tau`` with ``Gamma_tau = G_tau^T G_tau``.
    """

    gammas: np.ndarray
    factors: np.ndarray


def finite_horizon_weights(A, B, Qs, Rs, Qf, N: int) -> RiccatiWeights:
    """Backward recursion of the module docstring over ``N`` stages."""
    n, m = B.shape
    S = np.array(Qf, dtype=float)
    gammas = np.empty((N, n, n))
    factors = np.empty((N, m, n))
    for tau in range(N - 1, -1, -1):
        H = Rs + B.T @ S @ B
        H = 0.5 * (H + H.T)
        L = np.linalg.solve(H, B.T @ S @ A)
        G = np.linalg.cholesky(H).T @ L
        factors[tau] = G
        gammas[tau] = G.T @ G
        S = Qs + A.T @ S @ (A - B @ L)
        S = 0.5 * (S + S.T)
    return RiccatiWeights(gammas, factors)
