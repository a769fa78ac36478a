"""Clarabel on the sparse QP of :mod:`~scc_opt.planning.control.assembly`.

The solver is set up once per run; each step only ``update()``\\ s the ``S_1^{-1}`` entries
of ``P`` (``efe``), ``q`` and ``b`` (Clarabel 0.9, without ``update()``, sets it up anew).
"""

from __future__ import annotations

import time

import numpy as np

from ....model import NU
from ...solver_settings import clarabel_settings
from ..assembly import SparseQP
from ..problem import ControlProblem
from ..solution import CLARABEL_STATUS, QPSolution

__all__ = ["ClarabelBackend"]


class ClarabelBackend:
    """Clarabel's direct API on :class:`SparseQP` (see module docstring)."""

    name = "clarabel"

    def __init__(self, problem: ControlProblem):
        import clarabel  # lazy: loaded when a Clarabel backend is built

        self.qp = qp = SparseQP(problem)
        self.problem = problem
        cones = []
        if qp.n_eq:
            cones.append(clarabel.ZeroConeT(qp.n_eq))
        if qp.n_ineq:
            cones.append(clarabel.NonnegativeConeT(qp.n_ineq))
        self.cones = cones
        self.settings = clarabel_settings(problem.options.tol, problem.options.max_iter)
        self._clarabel = clarabel
        self._solver = None
        # Clarabel 0.9's solver has no update(): there it is set up anew at every solve
        self._updatable = hasattr(clarabel.DefaultSolver, "update")

    def reset(self) -> None:
        """Forget the solver (a new one is set up at the next solve)."""
        self._solver = None

    def unconstrained(self, m, W, xd, u_prev) -> np.ndarray:
        return self.qp.unconstrained(m, W, xd, u_prev)

    def solve(self, m, W, xd, u_prev) -> QPSolution:
        qp = self.qp
        data = qp.fill(m, W, xd, u_prev)
        t0 = time.perf_counter()
        if self._solver is None or not self._updatable:
            self._solver = self._clarabel.DefaultSolver(
                qp.P_matrix(qp.P_full(data.P_values)),
                data.q,
                qp.A_csc,
                data.b,
                self.cones,
                self.settings,
            )
        elif qp.efe:  # partial update: only the S_1^-1 entries of P change
            self._solver.update(P=(qp.w_pos, data.P_values), q=data.q, b=data.b)
        else:
            self._solver.update(q=data.q, b=data.b)
        t_upd = time.perf_counter() - t0
        t0 = time.perf_counter()
        sol = self._solver.solve()
        dt = time.perf_counter() - t0
        status = CLARABEL_STATUS.get(str(sol.status), str(sol.status))
        U = np.array(sol.x[qp.iu :]).reshape(qp.d.N, NU)
        viol = 0.0
        if status != "optimal" and qp.A_csc.shape[0]:
            r = qp.A_csc @ np.asarray(sol.x) - data.b  # Zero rows: r = 0; Nonneg rows: r <= 0
            viol = float(max(np.abs(r[: qp.n_eq]).max(initial=0.0), r[qp.n_eq :].max(initial=0.0)))
        return QPSolution(
            U,
            qp.means(m, U),
            status,
            sol.obj_val + data.const,
            dt,
            sol.iterations,
            t_upd,
            violation=viol,
            duals=np.maximum(np.asarray(sol.z)[qp.n_eq :], 0.0),
        )
