r"""Compiled kernels of the coupled sensing program's covariance recursion (design.md,
"Coupled sensing" and "Compiled recursions").

The recursion runs on 4 x 4 matrices, ``N <= 100`` steps and a few dozen schedules at a
time; numpy spends most of such a call in per-operation overhead (about 0.3 ms for one
schedule of ten steps), so the hot loops are compiled with numba. The kernels are plain
loops over the same equations as :class:`~.information.CovarianceObjective`'s docstrings,
for real (``float64``) and complex (``complex128``, the complex-step Hessian) schedules;
``cache=True`` keeps the compiled code beside this file (or in numba's user cache), so only
the first call on a machine compiles (a few seconds). No fast-math and no threads: each
entry is computed in a fixed order, so results are the same whatever the machine's BLAS,
the thread count or the worker count.

One pair of kernels serves the single UAV and the fleet (:mod:`..fleet.objective`): row ``r``
of ``S`` (R, N) is a schedule of UAV ``uav[r]``, whose covariance, noise, weights and channel
are ``Ws[u]`` (4, 4), ``Q[u]`` (4, 4), ``gammas[u]`` (N, 4, 4), ``a[u]`` and ``f2[u]`` (N,)
(the information coefficient and the fixed measurement's variance per step); ``A`` (4, 4)
is shared; ``skip`` (R, N) marks the fleet's skipped slots (no measurement: ``P = M``);
``ik`` / ``jf`` are the states read by the k-dependent and the fixed measurement. ``Ws``
has ``S``'s dtype.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["covariance_forward", "covariance_gradient"]


@njit(cache=True)
def _matmul(X, Y, out, zero):  # pragma: no cover - compiled
    """``out = X Y`` for 4 x 4 ``X``, ``Y`` (views such as ``A.T`` too), each entry summed
    from ``zero`` in the order ``q = 0..3``."""
    for i in range(4):
        for j in range(4):
            v = zero
            for q in range(4):
                v += X[i, q] * Y[q, j]
            out[i, j] = v


@njit(cache=True)
def _update(Mm, P, ik, jf, i00, i11, i01):  # pragma: no cover - compiled
    """``P = M - (M C') Sinv (C M)``, symmetrised; ``Sinv = [[i00, i01], [i01, i11]]``."""
    for i in range(4):
        ci0, ci1 = Mm[i, ik], Mm[i, jf]
        for j in range(i, 4):
            cj0, cj1 = Mm[j, ik], Mm[j, jf]
            vij = Mm[i, j] - (ci0 * (i00 * cj0 + i01 * cj1) + ci1 * (i01 * cj0 + i11 * cj1))
            vji = Mm[j, i] - (cj0 * (i00 * ci0 + i01 * ci1) + cj1 * (i01 * ci0 + i11 * ci1))
            P[i, j] = 0.5 * (vij + vji)
            P[j, i] = P[i, j]


@njit(cache=True)
def covariance_forward(Ws, S, uav, A, Q, gammas, a, f2, skip, ik, jf, keep):  # pragma: no cover
    r"""``sum_tau tr(Gamma_tau P_tau)`` (R,) and, with ``keep``, ``P_tau`` (N, R, 4, 4)
    (else an empty (0, R, 4, 4) array).

    .. math::

        P_0 = W, \quad M_\tau = A P_{\tau-1} A^\top + Q, \quad
        P_\tau = M_\tau - M_\tau C^\top (C M_\tau C^\top + R(s_\tau))^{-1} C M_\tau,

    ``R(s) = diag(1 / (a_tau s), f2_tau)``, the 2 x 2 innovation inverse in closed form and
    ``P_tau`` symmetrised, as in the numpy recursion it replaces; ``P_tau = M_tau`` on a
    skipped slot.
    """
    M, N = S.shape
    # 0 of S's dtype, not derived from the data: a NaN row or covariance must not reach the
    # other rows
    zero = np.zeros(1, dtype=S.dtype)[0]
    trace = np.empty(M, dtype=S.dtype)
    Ps = np.empty((N if keep else 0, M, 4, 4), dtype=S.dtype)
    P = np.empty((4, 4), dtype=S.dtype)
    AP = np.empty((4, 4), dtype=S.dtype)
    Mm = np.empty((4, 4), dtype=S.dtype)
    for m in range(M):
        u = uav[m]
        for i in range(4):
            for j in range(4):
                P[i, j] = Ws[u, i, j]
        acc = zero
        for tau in range(N):
            _matmul(A, P, AP, zero)  # M_tau = A P A' + Q
            _matmul(AP, A.T, Mm, zero)
            for i in range(4):
                for j in range(4):
                    Mm[i, j] += Q[u, i, j]
            if skip[m, tau]:  # no measurement: P = M
                for i in range(4):
                    for j in range(i, 4):
                        P[i, j] = 0.5 * (Mm[i, j] + Mm[j, i])
                        P[j, i] = P[i, j]
            else:
                s11 = Mm[ik, ik] + 1.0 / (a[u, tau] * S[m, tau])  # C M C' + R(s)
                s22 = Mm[jf, jf] + f2[u, tau]
                s12 = 0.5 * (Mm[ik, jf] + Mm[jf, ik])
                det = s11 * s22 - s12 * s12
                i00, i11, i01 = s22 / det, s11 / det, -s12 / det
                _update(Mm, P, ik, jf, i00, i11, i01)
            tr = zero
            for i in range(4):  # tr(Gamma_tau P_tau)
                for j in range(4):
                    tr += gammas[u, tau, i, j] * P[i, j]
            acc += tr
            if keep:
                for i in range(4):
                    for j in range(4):
                        Ps[tau, m, i, j] = P[i, j]
        trace[m] = acc
    return trace, Ps


@njit(cache=True)
def covariance_gradient(Ps, S, uav, A, gammas, a, f2, skip, ik, jf):  # pragma: no cover
    r"""``d/ds_tau sum_tau tr(Gamma_tau P_tau)`` (R, N) from the kept ``P_tau`` (N, R, 4, 4)
    (on a skipped slot the formula's value, which the caller zeroes; ``T = I`` there).

    Backward over ``tau`` with ``Pbar_tau = Gamma_tau + A' T_{tau+1}' Pbar_{tau+1} T_{tau+1} A``,
    ``T_tau = P_tau M_tau^{-1} = I - P_tau C' R^{-1} C`` and
    ``d tr / ds_tau = -a_tau p' Pbar_tau p``, ``p = P_tau e_k``.
    """
    N, M = Ps.shape[0], Ps.shape[1]
    zero = np.zeros(1, dtype=S.dtype)[0]  # 0 of S's dtype, whatever the data hold
    g = np.empty((M, N), dtype=S.dtype)
    Pbar = np.empty((4, 4), dtype=S.dtype)
    T = np.empty((4, 4), dtype=S.dtype)
    X = np.empty((4, 4), dtype=S.dtype)
    Y = np.empty((4, 4), dtype=S.dtype)
    for m in range(M):
        u = uav[m]
        for i in range(4):
            for j in range(4):
                Pbar[i, j] = zero
        for tau in range(N - 1, -1, -1):
            for i in range(4):
                for j in range(4):
                    Pbar[i, j] += gammas[u, tau, i, j]
            v = zero
            for i in range(4):  # p' Pbar p
                w = zero
                for j in range(4):
                    w += Pbar[i, j] * Ps[tau, m, j, ik]
                v += Ps[tau, m, i, ik] * w
            g[m, tau] = -a[u, tau] * v
            if tau == 0:
                break
            c = a[u, tau] * S[m, tau]
            for i in range(4):  # T = I - P e_k e_k' a s - P e_j e_j' / f2 (I if skipped)
                for j in range(4):
                    T[i, j] = 1.0 if i == j else 0.0
                if not skip[m, tau]:
                    T[i, ik] -= Ps[tau, m, i, ik] * c
                    T[i, jf] -= Ps[tau, m, i, jf] / f2[u, tau]
            _matmul(Pbar, T, X, zero)  # Pbar <- A' (T' Pbar T) A
            _matmul(T.T, X, Y, zero)
            _matmul(Y, A, X, zero)
            _matmul(A.T, X, Pbar, zero)
    return g
