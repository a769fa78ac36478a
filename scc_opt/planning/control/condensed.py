r"""The control QP condensed onto the inputs ``U`` (2N,) alone (design.md, "The condensed
QP").

Eliminating the latent states of the ``efe`` objective leaves

.. math::

    \tfrac12 U^\top H U + f^\top U + \text{const}, \qquad
    H = G^\top S^{-1} G + I \otimes R_{goal}, \quad f = G^\top S^{-1} (\Phi m - X^{des}),

    S = \Phi W \Phi^\top + C_0, \qquad C_0 = \Lambda (I \otimes Q) \Lambda^\top + Q_{blk}^{-1},

with ``Lambda`` the noise-to-state map (``G`` with ``B`` replaced by ``I``) and ``Q_blk`` the
block diagonal of the state weights. ``S`` is at least ``Q_blk^{-1}``, so ``H`` stays well
conditioned even when ``Q`` and ``W`` are tiny (where the sparse form's ``Q^{-1}`` blocks are
huge). The belief enters through a rank-4 term: with ``L = Phi chol(W)``,
``S^{-1} = C_0^{-1} - C_0^{-1} L (I + L^\top C_0^{-1} L)^{-1} L^\top C_0^{-1}``
(Woodbury; ``I + L' C_0^{-1} L >= I``), so a step costs a 4x4 factorisation.
For ``certainty_equivalent``, ``S^{-1}`` is ``Q_blk`` and ``H`` is constant.

Constraints become one-sided rows ``A_u U <= b_u`` in the order of the sparse form: a row on
the planned mean ``mu_tau = Phi_tau m + G_tau U`` is a row over ``U`` with ``c' Phi_tau m``
(and, for ``dx`` rows, ``c' x_des``) moved to the right-hand side; a rate row at ``tau = 0``
carries ``c' u_prev``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dposv, dpotrf

from ...model import NU, NX
from .problem import ControlProblem

__all__ = ["CondensedQP", "CondensedData", "FreeSolution", "kkt_residual", "kkt_certified"]


class CondensedData:
    """One step's condensed QP: ``min 1/2 U'HU + f'U + const`` s.t. ``A U <= b``.

    ``H`` (2N, 2N), ``f`` (2N,), ``A`` (m, 2N), ``b`` (m,), ``const`` the objective's
    constant (so the value is the original objective). Built every step, so a plain slotted
    class; treat it as read-only.
    """

    __slots__ = ("H", "f", "const", "A", "b", "free_mean")

    def __init__(self, H, f, const, A, b, free_mean=None):
        self.H, self.f, self.const, self.A, self.b = H, f, const, A, b
        #: ``Phi m`` (4N,), the planned mean's part without the inputs (None if not kept)
        self.free_mean = free_mean

    def __repr__(self) -> str:
        return f"CondensedData(n={self.f.size}, rows={self.b.size}, const={self.const!r})"


class FreeSolution(NamedTuple):
    """The unconstrained optimum of :meth:`CondensedQP.free_solution`: ``u``
    (2N,), ``residual`` ``|H u + f|_2``, the ``objective`` (constants included) and the
    planned ``mean`` ``mu_1..mu_N`` (N, 4)."""

    u: np.ndarray
    residual: float
    objective: float
    mean: np.ndarray


#: ``FreeSolution(*x)`` without the keyword handling of a named tuple's ``__new__``
_new_tuple = tuple.__new__


class CondensedQP:
    """Condensed data of a :class:`ControlProblem` (module docstring)."""

    def __init__(self, problem: ControlProblem):
        self.d = d = problem
        N = d.N
        self.nu = NU * N
        G = d.Gm.reshape(NX * N, NU * N)
        Phi = d.Phi.reshape(NX * N, NX)
        self.G, self.Phi = G, Phi
        Qblk = sla.block_diag(*d.Qs)
        self.R_blk = np.kron(np.eye(N), d.Rg)
        self._I4 = np.eye(NX)
        if d.efe:
            Lam = np.zeros((NX * N, NX * N))  # x_tau = .. + sum_j A^{tau-1-j} w_j
            for t in range(N):
                for j in range(t + 1):
                    Lam[NX * t : NX * t + NX, NX * j : NX * j + NX] = np.linalg.matrix_power(
                        d.A, t - j
                    )
            C0 = Lam @ np.kron(np.eye(N), d.Q) @ Lam.T + np.linalg.inv(Qblk)
            C0 = 0.5 * (C0 + C0.T)
            C0i = np.linalg.inv(C0)
            self.C0i = 0.5 * (C0i + C0i.T)
            self.C0iG = self.C0i @ G  # (4N, 2N)
            self.C0iPhi = self.C0i @ Phi  # (4N, 4)
            self.H0 = G.T @ self.C0iG + self.R_blk
            # with L = Phi chol(W) = Phi c: L' C0^-1 L = c' P0 c and L' C0^-1 G = c' K0
            self.P0 = Phi.T @ self.C0iPhi  # (4, 4)
            self.K0 = self.C0iPhi.T @ G  # (4, 2N)
            self._K0T = np.ascontiguousarray(self.K0.T)
            # one product with r gives G' C0^-1 r, Phi' C0^-1 r and C0^-1 r
            self._Tr = np.vstack([self.C0iG.T, self.C0iPhi.T, self.C0i])
            # the unconstrained solve by Woodbury on H0 (``free_solution``): with
            # Z = H0^-1 K0' and E = P0 - K0 Z, u = -H0^-1 g0 - Z B (K0 H0^-1 g0 - a),
            # B = (W^-1 + E)^-1; its rows by r: -H0^-1 G'C0^-1, K0 H0^-1 G'C0^-1 - Phi'C0^-1
            H0 = 0.5 * (self.H0 + self.H0.T)
            H0i = np.linalg.inv(H0)
            H0i = 0.5 * (H0i + H0i.T)
            self._Z = H0i @ self._K0T  # (2N, 4)
            E = self.P0 - self.K0 @ self._Z
            self._E = 0.5 * (E + E.T)  # >= 0: H >= R_blk > 0 for every W
            P0 = 0.5 * (self.P0 + self.P0.T)
            self._EP0 = np.vstack([self._E, P0])  # E c and P0 c in one product (8, 4)
            Y = H0i @ self.C0iG.T  # H0^-1 G' C0^-1 (2N, 4N)
            self._Tfree = np.vstack(
                [-Y, self.K0 @ Y - self.C0iPhi.T, self.C0iG.T, self.C0iPhi.T, self.C0i]
            )
            self._HKG = np.vstack([H0, self.K0, G])  # H0 u, K0 u, G u in one product
        else:
            self.Qblk = Qblk
            self.QG = Qblk @ G
            self.H0 = G.T @ self.QG + self.R_blk
            self.H0 = 0.5 * (self.H0 + self.H0.T)
            # the unconstrained ce step is affine in r: u = -H0^-1 G'Q r (free_solution)
            F = self.QG.T
            Ur = -sla.cho_solve(sla.cho_factor(self.H0), F)
            self._ce_maps = self._affine_maps(self.H0, F, Ur, Qblk)
        self._free_key, self._free_maps = None, None
        self._rows()

    def _rows(self):
        d, N = self.d, self.d.N
        rows, lim, kind = [], [], []  # kind: (on, t, coeff, sgn)
        for on in ("u", "du"):
            cons = d.constraints.on(on)
            for t in range(N):
                for c in cons:
                    for sgn in c.sides:
                        r = np.zeros(self.nu)
                        r[NU * t : NU * t + NU] = sgn * c.coeff
                        if on == "du" and t > 0:
                            r[NU * (t - 1) : NU * t] -= sgn * c.coeff
                        rows.append(r)
                        lim.append(c.limit(sgn))
                        kind.append((on, t, c.coeff, sgn))
        for c in d.constraints.on("x", "dx"):
            for t in range(N):
                for sgn in c.sides:
                    rows.append(sgn * (c.coeff @ d.Gm[t]))
                    lim.append(c.limit(sgn))
                    kind.append((c.on, t, c.coeff, sgn))
        self.A = np.array(rows).reshape(-1, self.nu)
        self._b0 = np.array(lim, dtype=float)
        self._kind = kind
        # the right-hand side is affine in (u_prev, Phi m, x_des): one matrix per term,
        # b = b0 + Bu u_prev - Bmu (Phi m) + Bxd X_des
        nr = len(kind)
        Bu, Bmu, Bxd = np.zeros((nr, NU)), np.zeros((nr, NX * N)), np.zeros((nr, NX * N))
        for i, (on, t, c, sgn) in enumerate(kind):
            if on == "du" and t == 0:
                Bu[i] = sgn * c
            elif on in ("x", "dx"):
                Bmu[i, NX * t : NX * t + NX] = sgn * c
                if on == "dx":
                    Bxd[i, NX * t : NX * t + NX] = sgn * c
        self._Bu = Bu if Bu.any() else None
        self._Bmu = Bmu if Bmu.any() else None
        self._Bxd = Bxd if Bxd.any() else None

    def fill(self, m, W, xd, u_prev, xd_rows=None) -> CondensedData:
        """The step's data from the belief ``N(m, W)``, ``x_des(t+1..t+N)`` (N, 4), ``u_prev``.
        ``xd_rows`` (N, 4), default ``xd``: the desired states the ``dx`` rows (corridors)
        are measured from, when the cost's ``xd`` is shifted (design.md, "Risk + ambiguity").

        The small factorisations call LAPACK directly (``potrf``, ``posv``: a tenth of the
        per-call cost of :mod:`numpy.linalg` at 4x4); where LAPACK reports a failure the
        :mod:`numpy.linalg` call of the same quantity runs instead, so non-PD or
        non-finite data raise or propagate exactly as there.
        """
        Pm = self.Phi @ m  # the planned mean's free part Phi m (4N,)
        r = Pm - xd.ravel()  # Phi m - X_des
        if self.d.efe:
            nu = self.nu
            Tr = self._Tr @ r
            g0, a, C0ir = Tr[:nu], Tr[nu : nu + NX], Tr[nu + NX :]  # G'C0^-1 r, Phi'C0^-1 r
            c, info = dpotrf(W, lower=1, clean=1)  # W = c c'
            if info:
                c = np.linalg.cholesky(W)  # raises LinAlgError (not PD)
            cT = c.T
            M = cT @ self.P0 @ c + self._I4  # I + L' C0^-1 L >= I
            # L' C0^-1 G = c' K0 and L' C0^-1 r = c' a, so the Woodbury term is
            # G' C0^-1 L M^-1 L' C0^-1 G = K0' D K0 with D = c M^-1 c' (4x4)
            _, X, info = dposv(M, cT, lower=1)  # M^-1 c' by Cholesky
            if info:  # M not PD: only with non-finite entries; as numpy.linalg.inv
                X = np.linalg.inv(M) @ cT
            D = c @ X
            KD = self._K0T @ D
            H = self.H0 - KD @ self.K0  # G' S^-1 G + R (Woodbury)
            f = g0 - KD @ a  # G' S^-1 r
            const = 0.5 * float(r @ C0ir - a @ (D @ a))  # 1/2 r' S^-1 r
            H = 0.5 * (H + H.T)
        else:  # H0 is symmetric already (symmetrised once)
            H = self.H0
            f = self.QG.T @ r
            const = 0.5 * float(r @ self.Qblk @ r)
        b = self._b0
        if b.size:
            b = b.copy()
            if self._Bu is not None:  # rate rows at tau = 0 carry u_prev
                b += self._Bu @ u_prev
            if self._Bmu is not None:  # state rows: the planned mean's free part Phi_tau m
                b -= self._Bmu @ Pm
            if self._Bxd is not None:  # dx rows: x_des moved to the right-hand side
                b += self._Bxd @ (xd if xd_rows is None else xd_rows).ravel()
        return CondensedData(H, f, const, self.A, b, Pm)

    def free_solution(self, m, W, xd) -> FreeSolution:
        r"""The unconstrained optimum without forming ``H`` (design.md, "The
        condensed QP") -> :class:`FreeSolution`.

        With ``W = c c'``, ``B = (W^{-1} + E)^{-1} = c (I + c' E c)^{-1} c'`` and
        ``D = (W^{-1} + P_0)^{-1} = c (I + c' P_0 c)^{-1} c'`` (two 4x4 Cholesky solves of
        matrices ``>= I``: no loss of accuracy however ill-conditioned ``W`` is):

        .. math::

            u = -H_0^{-1} g_0 - Z B (K_0 H_0^{-1} g_0 - a), \qquad
            \rho = H u + f = H_0 u + g_0 - K_0^\top D (K_0 u + a),

        the second the stationarity residual with ``H = H_0 - K_0' D K_0`` and
        ``f = g_0 - K_0' D a`` applied as products (``residual = |rho|_2``, at least the
        ``|rho|_inf`` that :func:`kkt_certified` tests, so ``residual <= tol`` certifies),
        and the objective
        ``1/2 (u' rho + g_0' u - a' D (K_0 u + a) + r' C_0^{-1} r)``.

        The same ``W`` twice in a row (bit for bit; the closed loop's covariance reaches
        its fixed point and stays there) builds, once, the step's affine maps for that
        ``W``: ``u = U_r r`` and ``f = F r`` with ``F = G' S^{-1}`` and
        ``U_r = -H^{-1} F``, the optimal value ``1/2 r' V r`` with
        ``V = S^{-1} - F' H^{-1} F`` (equal to the objective at ``u`` to rounding), and the
        formed ``H`` for the residual ``rho = H u + f``; every later step with that ``W`` is
        then two products. For ``certainty_equivalent``
        (``S^{-1} = Q_blk``, no ``W``) those maps are built once, with the QP. Equal to
        :meth:`fill` plus a Cholesky solve, to rounding (tests/test_qp.py).
        :meth:`forget` drops the maps cached for the last ``W``.
        """
        if not self.d.efe:
            return self._free_fixed(self._ce_maps, m, xd)
        W = np.asarray(W, dtype=float)
        key = (W.shape, W.tobytes())  # the maps belong to this exact W
        if key == self._free_key:
            if self._free_maps is None:
                self._free_maps = self._fixed_w_maps(W)
            return self._free_fixed(self._free_maps, m, xd)
        self._free_key, self._free_maps = key, None
        # np.dot for matrix-vector products: the same BLAS call as @, less per-call cost
        dot, nu = np.dot, self.nu
        Pm = dot(self.Phi, m)  # the planned mean's free part Phi m (4N,)
        r = Pm - xd.ravel()  # Phi m - X_des
        T = dot(self._Tfree, r)
        ny0, e4 = T[:nu], T[nu : nu + NX]  # -H0^-1 g0, K0 H0^-1 g0 - a
        g0 = T[nu + NX : 2 * nu + NX]
        a = T[2 * nu + NX : 2 * nu + 2 * NX]
        C0ir = T[2 * nu + 2 * NX :]
        c, info = dpotrf(W, lower=1, clean=1)  # W = c c'
        if info:
            c = np.linalg.cholesky(W)  # raises LinAlgError (not PD)
        cT = c.T
        Y = dot(self._EP0, c)  # [E c; P0 c] (8, 4)
        Mb = dot(cT, Y[:NX])  # I + c' E c and I + c' P0 c, both >= I
        Mb += self._I4
        Md = dot(cT, Y[NX:])
        Md += self._I4
        ce4 = dot(cT, e4)
        _, p, info = dposv(Mb, ce4, lower=1)
        if info:  # only with non-finite entries; as numpy.linalg
            p = np.linalg.solve(Mb, ce4)
        u = ny0 - dot(self._Z, dot(c, p))  # -H0^-1 g0 - Z B e4
        HKG = dot(self._HKG, u)  # H0 u, K0 u and G u in one product
        ct4 = dot(cT, HKG[nu : nu + NX] + a)  # c' (K0 u + a)
        _, q, info = dposv(Md, ct4, lower=1)
        if info:
            q = np.linalg.solve(Md, ct4)
        Dt = dot(c, q)  # D (K0 u + a)
        rho = HKG[:nu] + g0 - dot(self._K0T, Dt)  # H u + f
        obj = 0.5 * float(dot(u, rho + g0) - dot(a, Dt) + dot(r, C0ir))
        mean = (Pm + HKG[nu + NX :]).reshape(-1, NX)
        return _new_tuple(FreeSolution, (u, math.sqrt(dot(rho, rho)), obj, mean))

    def _fixed_w_maps(self, W):
        """:meth:`_affine_maps` for one ``W`` (:meth:`free_solution`), with
        ``S^{-1} = C_0^{-1} - C_0^{-1} Phi D Phi' C_0^{-1}``."""
        c = np.linalg.cholesky(W)  # raises LinAlgError (not PD)
        M = c.T @ self.P0 @ c + self._I4
        D = c @ np.linalg.solve(M, c.T)  # (W^-1 + P0)^-1
        KD = self._K0T @ D
        H = self.H0 - KD @ self.K0
        H = 0.5 * (H + H.T)
        F = self.C0iG.T - KD @ self.C0iPhi.T  # G' S^-1
        Sinv = self.C0i - self.C0iPhi @ D @ self.C0iPhi.T
        Ur = -sla.cho_solve(sla.cho_factor(H), F)
        return self._affine_maps(H, F, Ur, Sinv)

    def _affine_maps(self, H, F, Ur, Sinv):
        """``([U_r; F; V] (8N, 4N), [H; G] (6N, 2N))``: ``u = U_r r``, ``f = F r`` and the
        optimal value ``1/2 r' V r`` with ``V = S^{-1} + F' U_r = S^{-1} - F' H^{-1} F``
        (the objective ``1/2 u'Hu + f'u + 1/2 r'S^{-1} r`` at ``u = U_r r``)."""
        V = Sinv + F.T @ Ur
        return np.vstack([Ur, F, 0.5 * (V + V.T)]), np.vstack([H, self.G])

    def _free_fixed(self, maps, m, xd) -> FreeSolution:
        """:meth:`free_solution` from :meth:`_affine_maps` (one ``W``'s, or ``ce``'s)."""
        dot, nu = np.dot, self.nu
        M_r, M_u = maps
        Pm = dot(self.Phi, m)
        r = Pm - xd.ravel()
        T = dot(M_r, r)
        u, f = T[:nu], T[nu : 2 * nu]
        HG = dot(M_u, u)  # H u and G u
        rho = HG[:nu] + f  # H u + f
        obj = 0.5 * float(dot(r, T[2 * nu :]))  # the optimal value 1/2 r'V r
        mean = (Pm + HG[nu:]).reshape(-1, NX)
        return _new_tuple(FreeSolution, (u, math.sqrt(dot(rho, rho)), obj, mean))

    def forget(self) -> None:
        """Drop the maps :meth:`free_solution` cached for the last ``W``."""
        self._free_key, self._free_maps = None, None

    def objective(self, data: CondensedData, U, Hu=None) -> float:
        """``1/2 U'HU + f'U + const`` at ``U``; ``Hu``, if given, is ``H @ U`` (2N,)."""
        u = np.asarray(U).ravel()
        if Hu is None:
            Hu = data.H @ u
        return float(u @ (0.5 * Hu + data.f) + data.const)


def kkt_residual(data: CondensedData, U, z=None, Hu=None) -> float:
    r"""Relative KKT residual of ``U`` (and multipliers ``z >= 0`` of ``A U <= b``).

    The largest of the stationarity residual ``|H U + f + A' z|_inf`` over
    ``max(1, |H U|_inf, |f|_inf, |A' z|_inf)``, the primal violation ``max(A U - b, 0)`` and
    the complementarity ``|z (b - A U)|_inf``, both over ``max(1, |b|_inf)``. Without ``z``
    the multipliers are those of the active rows by least squares. ``Hu``, if given, is
    ``H @ U`` (2N,), already computed by the caller.
    """
    u = np.asarray(U, dtype=float).ravel()
    H, f, A, b = data.H, data.f, data.A, data.b
    if Hu is None:
        Hu = H @ u
    g = Hu + f
    if b.size == 0:  # stationarity alone
        return float(np.abs(g).max() / max(1.0, np.abs(Hu).max(), np.abs(f).max()))
    slack = b - A @ u if b.size else np.zeros(0)
    if z is None:
        z = np.zeros(b.size)
        act = np.flatnonzero(slack <= 1e-9 * np.maximum(1.0, np.abs(b)))
        if act.size:
            z_act = np.linalg.lstsq(A[act].T, -g, rcond=None)[0]
            z[act] = np.maximum(z_act, 0.0)
    z = np.maximum(np.asarray(z, dtype=float), 0.0)
    Az = A.T @ z if b.size else np.zeros_like(u)
    scale = max(1.0, np.abs(Hu).max(initial=0.0), np.abs(f).max(initial=0.0), np.abs(Az).max())
    stat = np.abs(g + Az).max(initial=0.0) / scale
    bscale = max(1.0, np.abs(b).max(initial=0.0))
    prim = max(0.0, -slack.min(initial=0.0)) / bscale
    comp = np.abs(z * slack).max(initial=0.0) / (bscale * max(1.0, np.abs(z).max(initial=0.0)))
    return float(max(stat, prim, comp))


def kkt_certified(data: CondensedData, U, z=None, Hu=None, tol: float = 1e-9) -> bool:
    """``kkt_residual(data, U, z, Hu) <= tol``, decided with fewer reductions where there
    are no inequality rows: the stationarity residual's denominator is at least 1, so
    ``|H U + f|_inf <= tol`` certifies without the two norms of the denominator (NaN and
    inf fail, as in :func:`kkt_residual`)."""
    if data.b.size == 0:
        u = np.asarray(U, dtype=float).ravel()
        if Hu is None:
            Hu = data.H @ u
        gmax = float(np.abs(Hu + data.f).max())
        if gmax <= tol:
            return True
        return gmax / max(1.0, np.abs(Hu).max(), np.abs(data.f).max()) <= tol
    return kkt_residual(data, U, z, Hu) <= tol


def polish(data: CondensedData, U, act_tol: float = 1e-6):
    """Solve the equality-constrained QP on the rows active at ``U`` exactly.

    Rows with slack ``<= act_tol * max(1, |b_i|)`` are taken as active; the KKT system
    ``[[H, A_a'], [A_a, 0]] [u; z_a] = [-f; b_a]`` is solved by least squares. Returns
    ``(u (2N,), z (m,))`` when the result is primal feasible and ``z_a >= 0`` (to rounding),
    else None.
    """
    u = np.asarray(U, dtype=float).ravel()
    H, f, A, b = data.H, data.f, data.A, data.b
    n = u.size
    if b.size == 0:
        return np.linalg.solve(H, -f), np.zeros(0)
    slack = b - A @ u
    act = np.flatnonzero(slack <= act_tol * np.maximum(1.0, np.abs(b)))
    Aa = A[act]
    K = np.block([[H, Aa.T], [Aa, np.zeros((act.size, act.size))]])
    sol = np.linalg.lstsq(K, np.concatenate([-f, b[act]]), rcond=None)[0]
    up, za = sol[:n], sol[n:]
    scale = max(1.0, np.abs(f).max(initial=0.0), np.abs(H @ up).max(initial=0.0))
    if za.size and za.min() < -1e-10 * scale:
        return None
    if (A @ up - b).max(initial=0.0) > 1e-10 * max(1.0, np.abs(b).max(initial=0.0)):
        return None
    z = np.zeros(b.size)
    z[act] = np.maximum(za, 0.0)
    return up, z
