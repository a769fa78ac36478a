r"""The control QP as a sparse conic QP with a fixed pattern, and its per-step fill.

design.md, section "The N-step control QP" (deviation coordinates, the marginalised first
transition) and section "Constraints" (row order).

Variables (deviations ``e_tau = x_tau - x_des(tau)``): ``xi = [e_1..e_N, u_0..u_{N-1}]``
(6N,). For ``efe`` the current state is marginalised out exactly:
``x_1 - A m - B u_0 ~ N(0, S_1)`` with ``S_1 = A W A' + Q``, so the first transition term is
``1/2 |e_1 - B u_0 + c_0|^2_{S_1^-1}`` and only the ``(e_1, u_0)`` block of P depends on the
belief (``S_1 >= Q`` keeps it as well conditioned as ``Q^-1``). For
``certainty_equivalent`` the mean dynamics are equality rows. The form is

.. math::

    \min_\xi \tfrac12 \xi^\top P \xi + q^\top \xi \quad\text{s.t.}\quad
    A_c \xi + s = b, \quad s \in \{0\}^{n_{eq}} \times \mathbb R_+^{n_{ineq}},

the form Clarabel takes; :meth:`SparseQP.fill` writes the values that change per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...model import NU, NX
from .problem import ControlProblem

__all__ = ["SparseQP", "QPData"]


@dataclass(frozen=True, eq=False)
class QPData:
    """Per-step values of :class:`SparseQP`.

    Attributes
    ----------
    P_values : ndarray or None
        The belief-dependent entries of ``P`` (at :attr:`SparseQP.w_pos`), None for ``ce``.
    q : ndarray, shape (6N,)
    b : ndarray, shape (n_eq + n_ineq,)
    const : float
        The objective's constant (so that ``1/2 xi'P xi + q'xi + const`` is the original).
    """

    P_values: np.ndarray | None
    q: np.ndarray
    b: np.ndarray
    const: float


class SparseQP:
    """The QP of the module docstring, assembled once from a :class:`ControlProblem`."""

    def __init__(self, problem: ControlProblem):
        self.d = d = problem
        N, efe = d.N, d.efe
        self.efe = efe
        self.nxv = NX * N  # number of state variables e_1..e_N
        self.n = n = self.nxv + NU * N
        self.iu = self.nxv  # offset of u_0
        xo = lambda t: NX * (t - 1)  # noqa: E731  (offset of e_t, t = 1..N)
        self.xo = xo
        # the belief-dependent block: (e_1, u_0), and M_0 xi = e_1 - B u_0
        self._J = np.r_[np.arange(NX), self.iu + np.arange(NU)]
        self._M0 = np.hstack([np.eye(NX), -d.B])  # (4, 6)

        P = np.zeros((n, n))
        if efe:
            for t in range(1, N):  # 1/2 |e_{t+1} - A e_t - B u_t + c_t|^2_{Q^-1}
                M = np.zeros((NX, n))
                M[:, xo(t + 1) : xo(t + 1) + NX] = np.eye(NX)
                M[:, xo(t) : xo(t) + NX] = -d.A
                M[:, self.iu + NU * t : self.iu + NU * t + NU] = -d.B
                P += M.T @ d.Qi @ M
        for t in range(1, N + 1):
            i = xo(t)
            P[i : i + NX, i : i + NX] += d.Qs[t - 1]
        for t in range(N):
            i = self.iu + NU * t
            P[i : i + NU, i : i + NU] += d.Rg
        mask = np.triu(P != 0)
        if efe:  # the (e_1, u_0) block pattern, whatever values S_1^-1 takes
            mask[np.ix_(self._J, self._J)] |= np.triu(np.ones((6, 6), dtype=bool))
        cols, rows = np.nonzero(mask.T)  # column-major = CSC order
        self.P_base = P[rows, cols].copy()
        self.P_rows = rows
        self.P_indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])
        self.w_pos = None
        if efe:  # where the S_1^-1 block entries go in the data vector
            inJ = np.full(n, -1)
            inJ[self._J] = np.arange(6)
            sel = (inJ[rows] >= 0) & (inJ[cols] >= 0)
            self.w_pos = np.nonzero(sel)[0]
            self._w_ij = (inJ[rows[sel]], inJ[cols[sel]])

        # ---- equality rows (ce): e_{t+1} - A e_t - B u_t = -c_t
        eq_rows = []
        if not efe:
            for t in range(N):
                M = np.zeros((NX, n))
                M[:, xo(t + 1) : xo(t + 1) + NX] = np.eye(NX)
                if t > 0:
                    M[:, xo(t) : xo(t) + NX] = -d.A
                M[:, self.iu + NU * t : self.iu + NU * t + NU] = -d.B
                eq_rows.append(M)
        self.n_eq = NX * N if not efe else 0
        self._build_inequalities(eq_rows)
        self._prepare()

    # ------------------------------------------------------------------ constraint rows
    def _mean_row(self, t: int, coeff: np.ndarray) -> np.ndarray:
        """Linear map ``xi -> coeff @ mu_t`` (for ``efe`` without its ``Phi_t m`` part)."""
        r = np.zeros(self.n)
        if self.efe:
            r[self.iu :] = coeff @ self.d.Gm[t - 1]
        else:
            r[self.xo(t) : self.xo(t) + NX] = coeff
        return r

    def _build_inequalities(self, eq_rows):
        """Rows ``sgn * coeff @ z_tau <= limit`` in the documented order: input and rate
        rows stage by stage (``t``, constraint, side), then state rows constraint by
        constraint (constraint, ``t``, side)."""
        d, N, n = self.d, self.d.N, self.n
        ineq, lim, kind_t, sgns, coeffs, kinds = [], [], [], [], [], []
        for on in ("u", "du"):
            rows = d.constraints.on(on)
            for t in range(N):
                for c in rows:
                    for sgn in c.sides:
                        r = np.zeros(n)
                        r[self.iu + NU * t : self.iu + NU * t + NU] = sgn * c.coeff
                        if on == "du" and t > 0:
                            r[self.iu + NU * (t - 1) : self.iu + NU * t] -= sgn * c.coeff
                        ineq.append(r)
                        lim.append(c.limit(sgn))
                        kind_t.append(t)
                        sgns.append(sgn)
                        coeffs.append(np.r_[c.coeff, np.zeros(NX - NU)])
                        kinds.append(on)
        for c in d.constraints.on("x", "dx"):
            for t in range(1, N + 1):
                for sgn in c.sides:
                    r = sgn * self._mean_row(t, c.coeff)
                    if c.on == "dx" and not self.efe:
                        r = np.zeros(n)
                        r[self.xo(t) : self.xo(t) + NX] = sgn * c.coeff
                    ineq.append(r)
                    lim.append(c.limit(sgn))
                    kind_t.append(t - 1)
                    sgns.append(sgn)
                    coeffs.append(c.coeff)
                    kinds.append(c.on)
        self.n_ineq = len(ineq)
        Amat = np.vstack(eq_rows + ineq) if (eq_rows or ineq) else np.zeros((0, n))
        self.A_csc = sp.csc_matrix(Amat)
        self._A_eq = Amat[: self.n_eq]  # dense copy for the unconstrained solution
        self._b = np.zeros(Amat.shape[0])
        off = self.n_eq
        kinds = np.array(kinds, dtype=object)
        tt = np.array(kind_t, dtype=int)
        sg = np.array(sgns, dtype=float)
        cf = np.array(coeffs, dtype=float).reshape(-1, NX)
        self._b_const = np.array(lim, dtype=float)
        # b = b_const + (rate rows at t = 0) sgn c'u_prev - (state rows) sgn c'ref
        r0 = np.flatnonzero((kinds == "du") & (tt == 0)) if len(kinds) else np.zeros(0, int)
        self._rate0 = (r0 + off, cf[r0, :NU], sg[r0])
        # x rows: ref = Phi m (efe) or x_des (ce); dx rows (efe): ref = Phi m - x_des
        st = np.flatnonzero((kinds == "x") | (kinds == "dx")) if len(kinds) else np.zeros(0, int)
        self._state = (st + off, tt[st], cf[st], sg[st], kinds[st] == "dx")

    # ------------------------------------------------------------------ per-step data
    def P_matrix(self, values: np.ndarray) -> sp.csc_matrix:
        """Upper-triangular CSC ``P`` with the given data vector."""
        return sp.csc_matrix((values, self.P_rows, self.P_indptr), shape=(self.n, self.n))

    def P_full(self, w_vals) -> np.ndarray:
        """The whole data vector of ``P`` with the belief block ``w_vals`` written in."""
        P = self.P_base.copy()
        if w_vals is not None:
            P[self.w_pos] = w_vals
        return P

    def _offsets(self, m, xd) -> np.ndarray:
        """``c_tau = x_des(tau+1) - A x_des(tau)`` with ``x_des(0) := m``, flat (4N,)."""
        c = xd.ravel() - self._shiftA @ xd.ravel()
        c[:NX] -= self.d.A @ m
        return c

    def _prepare(self):
        """Per-step linear maps, built once: offsets, q and the objective's constant."""
        d, N, n = self.d, self.d.N, self.n
        self._shiftA = np.kron(np.eye(N, k=-1), d.A)  # (S (x) A) xd = [0, A xd_1, ..]
        self._Qi_blk = np.kron(np.eye(N), d.Qi)
        Mq = np.zeros((n, NX * N))  # q = Mq c for efe: sum_{t>=1} M_t' Q^-1 c_t
        for t in range(1, N if self.efe else 0):
            cols = slice(NX * t, NX * t + NX)
            Mq[self.xo(t + 1) : self.xo(t + 1) + NX, cols] += d.Qi
            Mq[self.xo(t) : self.xo(t) + NX, cols] -= d.A.T @ d.Qi
            Mq[self.iu + NU * t : self.iu + NU * t + NU, cols] -= d.B.T @ d.Qi
        self._Mq = Mq
        self._Qi_blk[:NX, :NX] = 0.0  # the t = 0 offset is weighted by S_1^-1 instead
        self._q = np.zeros(n)
        self._PhiS = d.Phi.reshape(NX * N, NX)  # stacked planned-mean maps
        self._GS = d.Gm.reshape(NX * N, NU * N)

    def fill(self, m, W, xd, u_prev) -> QPData:
        """Per-step values from the belief ``N(m, W)`` (4,), (4, 4), the desired states
        ``x_des(t+1..t+N)`` (N, 4) and the last applied input ``u_prev`` (2,)."""
        N = self.d.N
        c = self._offsets(m, xd)
        const = 0.0
        w_vals = None
        if self.efe:
            A = self.d.A
            S1 = A @ W @ A.T + self.d.Q  # S_1 = A W A' + Q
            S1i = np.linalg.inv(S1)
            S1i = 0.5 * (S1i + S1i.T)
            S1iM = S1i @ self._M0  # (4, 6)
            Mw = self._M0.T @ S1iM  # M_0' S_1^-1 M_0
            w_vals = Mw[self._w_ij] + self.P_base[self.w_pos]
            # 1/2 |M_t xi + c_t|^2 with weight S_1^-1 (t = 0) or Q^-1: q = sum_t M_t' W_t c_t
            q = self._Mq @ c
            c0 = c[:NX]
            q[self._J] += S1iM.T @ c0
            const = 0.5 * float(c @ (self._Qi_blk @ c) + c0 @ S1i @ c0)
        else:
            q = self._q
        b = self._b
        if self.n_eq:
            b[: self.n_eq] = -c  # e_{t+1} - A e_t - B u_t = -c_t
        b[self.n_eq :] = self._b_const
        rows, cf, sgn = self._rate0
        if rows.size:
            b[rows] += sgn * (cf @ u_prev)
        rows, tt, cf, sgn, dx = self._state
        if rows.size:
            if self.efe:
                ref = (self._PhiS @ m).reshape(N, NX)
                refs = ref[tt] - np.where(dx[:, None], xd[tt], 0.0)
            else:  # mu = e + x_des: x rows carry x_des, dx rows nothing
                refs = np.where(dx[:, None], 0.0, xd[tt])
            b[rows] -= sgn * np.einsum("ij,ij->i", refs, cf)
        return QPData(w_vals, q, b, const)

    def means(self, m, U) -> np.ndarray:
        """Planned means ``mu_1..mu_N`` (N, 4) at ``U`` (N, 2)."""
        return (self._PhiS @ m + self._GS @ U.ravel()).reshape(self.d.N, NX)

    def unconstrained(self, m, W, xd, u_prev) -> np.ndarray:
        """Optimum without inequality constraints (dense KKT solve), shape (N, 2)."""
        data = self.fill(m, W, xd, u_prev)
        Pd = self.P_matrix(self.P_full(data.P_values)).toarray()
        Pd = Pd + np.triu(Pd, 1).T
        if self.n_eq:
            Ae = self._A_eq
            K = np.block([[Pd, Ae.T], [Ae, np.zeros((self.n_eq, self.n_eq))]])
            be = -self._offsets(m, xd)
            xi = np.linalg.solve(K, np.concatenate([-data.q, be]))[: self.n]
        else:
            xi = np.linalg.solve(Pd, -data.q)
        return xi[self.iu :].reshape(self.d.N, NU)
