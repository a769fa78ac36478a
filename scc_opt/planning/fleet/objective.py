r"""One UAV's coupled sensing objective with skipped slots (design.md, "Fleet").

:class:`~scc_opt.planning.sensing.information.CovarianceObjective` with one more case: a
planned slot ``tau`` with ``k_tau = 0`` is *skipped*: no measurement at all (neither the
range nor the angle), so ``P_tau = M_tau`` and ``J = 0`` there. Batched over schedules
``S`` (B, N) with a skip mask of the same shape (or one mask (N,) for every schedule):

.. math::

    P_\tau = \begin{cases} M_\tau & \text{skipped} \\
    M_\tau - M_\tau C^\top (C M_\tau C^\top + R(s_\tau))^{-1} C M_\tau & \text{else}
    \end{cases}, \qquad
    f(s) = \sum_\tau \operatorname{tr}(\Gamma_\tau P_\tau) + [\text{not skipped}]\, J(s_\tau).

A skip is less information than any measurement, so by the monotonicity of the Riccati
recursion ``f`` with slot ``tau`` skipped is at least the trace part with any ``s_tau``;
this is what makes the fleet relaxation valid on ``k in {0} u [1, k_h]``
(:mod:`.program`).
"""

from __future__ import annotations

import numpy as np

from ...model import NX
from ..sensing.information import Chords, CovarianceObjective

__all__ = ["SkipObjective", "SkipView"]


class SkipObjective(CovarianceObjective):
    """:class:`CovarianceObjective` whose evaluations take a skip mask (module docstring).

    ``info_coeff`` may be changed per plan with :meth:`set_info_coeff` (a position-dependent
    channel gives one ``a_tau`` per planned step along the UAV's planned trajectory).
    """

    def set_info_coeff(self, a) -> None:
        """Replace ``a`` (scalar, or (N,) positive) and the constant of ``J``."""
        if np.ndim(a) == 0:
            self.a = float(a)
        else:
            self.a = np.asarray(a, dtype=float).reshape(self.N)
        self.const = self.scenario.sensing_cost_s_const(self.a)

    def forward(self, W, S, keep=False, sep: Chords | None = None, skip=None):
        """``f`` (B,) of schedules ``S`` (B, N) with skipped slots ``skip`` (B, N) or (N,)
        bool (None: none skipped); with ``keep`` also the ``P_tau`` list."""
        if skip is None or not np.any(skip):
            return super().forward(W, S, keep, sep)
        A, AT, Q = self.A, self.A.T, self.Q
        ik, jf = self.ik, self.jf
        B = S.shape[0]
        skip = np.broadcast_to(skip, S.shape)
        Ssafe = np.where(skip, 1.0, S)
        P = np.broadcast_to(W, (B, NX, NX)).astype(S.dtype)
        f = np.where(skip, 0.0, self.sep_terms(Ssafe, sep)).sum(axis=1)
        Ps = []
        rinv = 1.0 / (self.a * Ssafe)
        for tau in range(self.N):
            Mm = A @ P @ AT + Q
            s11 = Mm[:, ik, ik] + rinv[:, tau]
            s22 = Mm[:, jf, jf] + self.sigma_f2
            s12 = 0.5 * (Mm[:, ik, jf] + Mm[:, jf, ik])
            det = s11 * s22 - s12 * s12
            Sinv = np.empty((B, 2, 2), dtype=S.dtype)
            Sinv[:, 0, 0] = s22 / det
            Sinv[:, 1, 1] = s11 / det
            Sinv[:, 0, 1] = Sinv[:, 1, 0] = -s12 / det
            MC = Mm[:, :, [ik, jf]]
            upd = Mm - MC @ Sinv @ MC.transpose(0, 2, 1)
            P = np.where(skip[:, tau, None, None], Mm, upd)
            P = 0.5 * (P + P.transpose(0, 2, 1))
            f = f + (self.gammas[tau] * P).sum(axis=(1, 2))
            if keep:
                Ps.append(P)
        return f, Ps

    def fg(self, W, S, sep: Chords | None = None, skip=None):
        """``f`` (B,) and ``g`` (B, N); ``g = 0`` on skipped slots."""
        if skip is None or not np.any(skip):
            return super().fg(W, S, sep)
        f, Ps = self.forward(W, S, keep=True, sep=sep, skip=skip)
        A, AT = self.A, self.A.T
        ik, jf = self.ik, self.jf
        B = S.shape[0]
        skip = np.broadcast_to(skip, S.shape)
        g = np.zeros_like(S)
        Pbar = np.zeros((B, NX, NX), dtype=S.dtype)
        eye = np.eye(NX)
        for tau in range(self.N - 1, -1, -1):
            a = self.a_at(tau)
            Pbar = Pbar + self.gammas[tau]
            P = Ps[tau]
            p1 = P[:, :, ik]
            g[:, tau] = -a * (p1 * (Pbar @ p1[:, :, None])[:, :, 0]).sum(axis=1)
            if tau == 0:
                break
            T = np.broadcast_to(eye, (B, NX, NX)).astype(S.dtype)
            T[:, :, ik] -= p1 * (a * S[:, tau])[:, None]
            T[:, :, jf] -= P[:, :, jf] / self.sigma_f2
            T = np.where(skip[:, tau, None, None], eye, T)
            Pbar = AT @ (T.transpose(0, 2, 1) @ Pbar @ T) @ A
        Ssafe = np.where(skip, 1.0, S)
        dJ = self.alpha - self.beta / Ssafe
        g += dJ if sep is None else np.where(sep.mask, sep.slope, dJ)
        return f, np.where(skip, 0.0, g)

    def fgh_skip(self, W, s, idx, sep=None, skip=None):
        """``f``, ``g`` (N,) and the Hessian block on ``idx`` by complex step."""
        if idx.size == 0:
            f, g = self.fg(W, s[None, :], sep, skip)
            return float(f[0]), g[0], np.zeros((0, 0))
        S = np.tile(s.astype(complex), (idx.size, 1))
        S[np.arange(idx.size), idx] += 1j * 1e-20
        f, g = self.fg(W, S, sep, skip)
        H = g.imag[:, idx] / 1e-20
        return float(f.real[0]), g.real[0].copy(), 0.5 * (H + H.T)

    def f_int(self, W, ks):
        """Exact ``f`` of integer schedules ``ks`` (B, N); ``k = 0`` is a skip."""
        ks = np.asarray(ks, dtype=float)
        skip = ks == 0
        return self.forward(W, ks**2, skip=skip if skip.any() else None)[0]


class SkipView:
    """The objective with a fixed skip mask (N,), in the interface the Newton relaxation
    (:func:`~scc_opt.planning.sensing.newton.newton_box`) calls: ``N``, ``alpha``,
    ``beta``, ``fgh`` and ``forward``."""

    def __init__(self, obj: SkipObjective, skip: np.ndarray | None):
        self.obj = obj
        self.skip = skip if skip is not None and skip.any() else None
        self.N, self.alpha, self.beta = obj.N, obj.alpha, obj.beta

    def fgh(self, W, s, idx, sep=None):
        if self.skip is None:
            return self.obj.fgh(W, s, idx, sep)
        return self.obj.fgh_skip(W, s, idx, sep, self.skip)

    def forward(self, W, S, keep=False, sep=None):
        return self.obj.forward(W, S, keep, sep, self.skip)
