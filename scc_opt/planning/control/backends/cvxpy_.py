"""The control QP as a cvxpy Problem built once with Parameters (DPP), solved by Clarabel.

Parameters per step: ``m``, ``chol(W)`` (``efe``), the offsets
``c_tau = x_des(tau+1) - A x_des(tau)`` (``x_des(0) := m``), the desired states and the last
input (rate limits). The constraints are read from the same
:class:`~scc_opt.planning.control.constraints.ConstraintSet` as every backend. A joint
sensing block (the one-hot program, :mod:`~scc_opt.planning.onehot`) may add variables and
cost terms through ``joint``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ....model import NU, NX
from ...solver_settings import clarabel_kwargs
from ..prediction import planned_means
from ..problem import ControlProblem
from ..solution import QPSolution

__all__ = ["CvxpyBackend"]


def _rows(c, expr):
    """cvxpy constraints ``lower <= expr <= upper`` on the vector ``expr`` (N,) of
    ``c @ z_t`` over the steps (one vectorised constraint per side)."""
    import cvxpy as cp  # lazy: cvxpy is slow to import and only this backend uses it

    if np.isfinite(c.upper) and c.lower == -c.upper:
        return [cp.abs(expr) <= c.upper]
    out = []
    if np.isfinite(c.upper):
        out.append(expr <= c.upper)
    if np.isfinite(c.lower):
        out.append(expr >= c.lower)
    return out


class CvxpyBackend:
    """cvxpy model of :class:`ControlProblem` (see module docstring)."""

    name = "cvxpy"

    def __init__(self, problem: ControlProblem, joint=None):
        import cvxpy as cp  # imported when a cvxpy backend is built, not before

        self._cp = cp
        d = self.d = problem
        N, opts = d.N, problem.options
        self.m = cp.Parameter(NX, name="m")
        self.c = cp.Parameter((N, NX), name="offsets")
        self.xd = cp.Parameter((N, NX), name="x_des")
        self.u_prev = cp.Parameter(NU, name="u_prev")
        self.U = U = cp.Variable((N, NU), name="u")
        self.E = E = cp.Variable((N, NX), name="e")  # e_tau = x_tau - x_des(tau)
        cons = []
        cost = 0
        if d.efe:
            self.L = cp.Parameter((NX, NX), name="chol_W")
            z = cp.Variable(NX, name="z")
            prev = self.L @ z  # e_0 = x_0 - m = chol(W) z, z ~ N(0, I)
            cost += 0.5 * cp.sum_squares(z)
            Li = np.linalg.cholesky(d.Qi).T  # Li' Li = Q^-1; sum_squares keeps P parameter-free
            for t in range(N):
                cost += 0.5 * cp.sum_squares(Li @ (E[t] - d.A @ prev - d.B @ U[t] + self.c[t]))
                prev = E[t]
        else:
            cons.append(E[0] == d.B @ U[0] - self.c[0])
            for t in range(N - 1):
                cons.append(E[t + 1] == d.A @ E[t] + d.B @ U[t + 1] - self.c[t + 1])
        for t in range(N):
            cost += 0.5 * cp.quad_form(E[t], d.Qs[t])
            cost += 0.5 * cp.quad_form(U[t], d.Rg)
        # planned means (affine in the parameters and U)
        if d.efe:
            means, mu = [], self.m
            for t in range(N):
                mu = d.A @ mu + d.B @ U[t]
                means.append(mu)
        else:
            means = [E[t] + self.xd[t] for t in range(N)]
        Mu = cp.vstack(means) if d.efe else E + self.xd  # planned means (N, 4)
        du0 = U[:1] - self.u_prev[None, :]  # (1, NU): cvxpy 1.5's vstack refuses a 1-D row
        dU = cp.vstack([du0, U[1:] - U[:-1]]) if N > 1 else du0
        for c in d.constraints:
            z = {"u": U, "du": dU, "x": Mu, "dx": Mu - self.xd}[c.on]
            cons += _rows(c, z @ c.coeff)
        self.joint = joint
        if joint is not None:
            jcost, jcons = joint.attach(N)
            cost += jcost
            cons += jcons
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.solver_name = None
        if joint is not None and joint.integer:
            self.solver, self.solver_opts = joint.mip_solver, {}
        else:
            self.solver = cp.CLARABEL
            self.solver_opts = clarabel_kwargs(opts.tol, opts.max_iter)
        self.solver_name = f"cvxpy+{self.solver}"

    def reset(self) -> None:
        """Nothing to forget: every solve is cold (``warm_start=False``)."""

    def solve(self, m, W, xd, u_prev) -> QPSolution:
        cp = self._cp
        d = self.d
        self.m.value = m
        prev = np.vstack([m[None, :], xd[:-1]])
        self.c.value = xd - prev @ d.A.T
        self.xd.value = xd
        self.u_prev.value = u_prev
        if d.efe:
            self.L.value = np.linalg.cholesky(W)
        t0 = time.perf_counter()
        try:
            # no warm start: a solve must not depend on the previous one (reproducibility)
            self.problem.solve(solver=self.solver, warm_start=False, **self.solver_opts)
            status = self.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        dt = time.perf_counter() - t0
        status = "optimal" if status == cp.OPTIMAL else str(status)
        if self.U.value is None:
            U = np.full((d.N, NU), np.nan)
            obj = math.nan
        else:
            U = np.array(self.U.value)
            obj = float(self.problem.value)
        means = planned_means(d.maps, m, U)
        k = self.joint.decode() if self.joint is not None else None
        stats = self.problem.solver_stats
        reported = stats.solve_time if stats is not None and stats.solve_time else math.nan
        iters = stats.num_iters if stats is not None and stats.num_iters else 0
        viol = 0.0
        if status != "optimal" and self.U.value is not None:
            viol = max(
                (float(np.max(c.violation())) for c in self.problem.constraints), default=0.0
            )
        return QPSolution(
            U, means, status, obj, dt, iters, k=k, reported_time_s=reported, violation=viol
        )
