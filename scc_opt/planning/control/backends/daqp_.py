"""DAQP (a dual active-set solver for small dense QPs) on the condensed QP.

design.md, sections "The condensed QP" and "Backends". Each step fills the condensed data
``min 1/2 U'HU + f'U s.t. A U <= b`` from the belief and hands it to ``daqp.solve``; the
active set of the previous plan warm-starts the next (``sense = 1`` on the rows active
before; reset at the start of every run). Without inequality rows the QP is one linear
solve, :meth:`CondensedQP.free_solution`: for ``efe`` a Woodbury step on the prefactored
``H0``, or two products with the maps of a covariance seen the step before; for
``certainty_equivalent`` two products with maps built once (``H`` constant). ``H`` is
never formed per step unless that step's certificate fails.

DAQP exit flags map to our statuses: 1 and 2 (optimal, soft optimal) -> ``optimal``, -1
-> ``infeasible``, -3 -> ``unbounded``, -4 -> ``max_iterations``, -2 -> ``cycling``, -5 ->
``nonconvex``, -6 -> ``infeasible_initial``; anything else ``daqp_exitflag_<n>``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ....core.errors import ConfigError
from ....model import NU
from ..condensed import CondensedQP
from ..problem import ControlProblem
from ..solution import QPSolution

__all__ = ["DaqpBackend", "DAQP_STATUS"]

DAQP_STATUS = {
    1: "optimal",
    2: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "max_iterations",
    -5: "nonconvex",
    -6: "infeasible_initial",
}


class DaqpBackend:
    """DAQP on :class:`~scc_opt.planning.control.condensed.CondensedQP`."""

    name = "daqp"

    def __init__(self, problem: ControlProblem):
        try:
            import daqp  # here, to turn a broken install into a ConfigError
        except ImportError:  # pragma: no cover - daqp is a dependency
            raise ConfigError(
                "backend 'daqp' needs the daqp package (pip install daqp)", field="backend"
            ) from None
        self._daqp = daqp
        self.problem = problem
        self.cq = CondensedQP(problem)
        self._m = self.cq.A.shape[0]
        # unconstrained: CondensedQP.free_solution, H never formed per step
        self._free = self._m == 0
        self._no_duals = np.zeros(0)
        self._blower = np.full(self._m, -1e30)
        # tight primal tolerance: the KKT certificate allows 1e-9 relative
        self._settings = {
            "iter_limit": max(1000, 10 * problem.options.max_iter),
            "primal_tol": 1e-11,
        }
        self.reset()

    def reset(self) -> None:
        """Forget the warm start and the maps cached for the last covariance."""
        self._sense = np.zeros(self._m, dtype=np.int32)
        self.cq.forget()  # the maps cached for the last W
        self.last_data = self.last_Hu = None
        self.last_residual = None  # |H u + f|_2 of the unconstrained step

    def _solve_free(self, m, W, xd) -> QPSolution:
        """The unconstrained step by :meth:`CondensedQP.free_solution`; the loop's
        certificate reads ``last_residual`` (and fills the data only if that fails)."""
        t0 = time.perf_counter()
        fs = self.cq.free_solution(m, W, xd)
        dt = time.perf_counter() - t0
        self.last_data = self.last_Hu = None
        self.last_residual = fs.residual
        return QPSolution(  # positional, in the fields' order (built every step)
            fs.u.reshape(-1, NU),  # u
            fs.mean,
            "optimal",  # status
            fs.objective,
            dt,  # solve_time_s
            0,  # iterations
            0.0,  # update_time_s
            math.nan,  # reported_time_s
            0.0,  # violation
            None,  # k
            self._no_duals,  # duals
        )

    def unconstrained(self, m, W, xd, u_prev) -> np.ndarray:
        data = self.cq.fill(m, W, xd, u_prev)
        return np.linalg.solve(data.H, -data.f).reshape(self.problem.N, NU)

    def solve(self, m, W, xd, u_prev, xd_rows=None) -> QPSolution:
        """``xd_rows``: the desired states of the ``dx`` rows, if not ``xd``
        (:meth:`CondensedQP.fill`)."""
        if self._free:
            return self._solve_free(m, W, xd)
        t0 = time.perf_counter()
        data = self.cq.fill(m, W, xd, u_prev, xd_rows)
        t_fill = time.perf_counter() - t0
        self.last_data = data  # reused by the KKT certificate of the control loop
        self.last_residual = None
        self.last_Hu = None  # H @ u of the returned point, where computed here
        N = self.problem.N
        t0 = time.perf_counter()
        x, _, flag, info = self._daqp.solve(
            data.H, data.f, data.A, data.b, self._blower, self._sense, **self._settings
        )
        dt = time.perf_counter() - t0
        status = DAQP_STATUS.get(int(flag), f"daqp_exitflag_{int(flag)}")
        u = np.asarray(x, dtype=float)
        lam = np.asarray(info["lam"], dtype=float)
        iters = int(info["iterations"])
        if status == "optimal":  # warm start: the rows active now
            self._sense = (lam > 0).astype(np.int32)
        else:
            self._sense[:] = 0
            u = np.full(NU * N, np.nan) if not np.all(np.isfinite(u)) else u
        U = u.reshape(N, NU)
        if math.isfinite(u.sum()) or np.isfinite(u).all():  # a finite sum: all finite
            self.last_Hu = Hu = data.H @ u
            obj = self.cq.objective(data, u, Hu)
        else:
            obj = np.nan
        means = (data.free_mean + self.cq.G @ u).reshape(N, -1)
        viol = float(max(0.0, (data.A @ u - data.b).max(initial=0.0)))
        lam = np.maximum(lam, 0.0)
        return QPSolution(U, means, status, obj, dt, iters, t_fill, violation=viol, duals=lam)
