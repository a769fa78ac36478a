"""The control half of a QP planner: backend, KKT certificate, fallback, last input.

design.md, sections "Statuses and fallback" and "The condensed QP".

A backend's ``optimal`` is certified before it is reported: the relative KKT residual of
the returned point on the condensed QP (:func:`~.condensed.kkt_residual`, stationarity,
primal feasibility and complementarity, in the original unscaled data) must be at most
:data:`KKT_TOL`. An interior-point answer of a constrained QP is first polished on its
active set (:func:`~.condensed.polish`), kept when that certifies. A point that fails is
polished; if that fails the QP is solved again on the condensed form by DAQP; a point that
still fails gets ``fallback:kkt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...inference import Belief
from ...model import NU
from .backends import BACKENDS, DaqpBackend
from .condensed import kkt_certified, kkt_residual, polish
from .constraints import clip_inputs
from .options import ControlOptions
from .prediction import planned_means
from .problem import ControlProblem
from .solution import INACCURATE_MAX_VIOLATION, QPSolution

__all__ = ["ControlLoop", "ControlResult", "DesiredTable", "KKT_TOL"]

#: Largest relative KKT residual with which a point is reported ``optimal``.
KKT_TOL = 1e-9


@dataclass(eq=False, slots=True)
class ControlResult:
    """What the control loop applies: ``U`` (N, 2), ``status``, the planned ``mean``
    (N, 4) and ``objective`` at ``U``, the backend's raw ``solution``, and ``note``
    (``"polished"``, ``"resolved:daqp"`` or None). Built every step: slotted, read-only by
    convention."""

    U: np.ndarray
    status: str
    mean: np.ndarray
    objective: float
    solution: QPSolution
    note: str | None = None


class DesiredTable:
    """``x_des(step+1 .. step+N)`` (N, 4) from a table built once (grown on demand)."""

    def __init__(self, scenario, horizon: int):
        self.scenario, self.N = scenario, horizon
        self._xd = scenario.desired(np.arange(scenario.steps + horizon + 2))
        self._last = self._xd.shape[0] - horizon - 1  # the last step the table covers

    def window(self, step: int) -> np.ndarray:
        if step > self._last:  # beyond the run: compute the window alone
            return self.scenario.desired(np.arange(step + 1, step + self.N + 1))
        return self._xd[step + 1 : step + self.N + 1]


class ControlLoop:
    """Solve, certify, fall back; keeps the last applied input for the rate limits."""

    def __init__(self, scenario, copts: ControlOptions, backend=None):
        self.problem = ControlProblem.build(scenario, copts)
        self.backend = backend if backend is not None else BACKENDS[copts.backend](self.problem)
        # the exact condensed solver: certificate data, re-solve and the fallback's optimum
        self.exact = (
            self.backend if isinstance(self.backend, DaqpBackend) else DaqpBackend(self.problem)
        )
        self.solver_name = getattr(self.backend, "solver_name", None) or self.backend.name
        # the backend's unconstrained step certifies itself (``last_residual``)
        self._free = self.exact is self.backend and bool(getattr(self.backend, "_free", False))
        self.desired = DesiredTable(scenario, copts.horizon)
        self.u_prev = np.zeros(NU)

    def use_map(self, scenario) -> None:
        """Plan over another view of a learned map (design.md, "Channel-map learning"):
        the control QP's data do not depend on the channel, so nothing changes here."""

    def reset(self):
        self.backend.reset()  # a run must not depend on the runs before it
        if self.exact is not self.backend:
            self.exact.reset()
        self.u_prev = np.zeros(NU)

    def _certify(self, sol, m, W, xd, xd_rows=None):
        """``(U, status, note, data)`` after the KKT certificate of an ``optimal`` point
        (``data`` the condensed QP it was checked on; ``xd_rows`` as :meth:`_solve`)."""
        rows = {} if xd_rows is None else {"xd_rows": xd_rows}
        Hu = None
        if self.exact is self.backend:
            data = self.backend.last_data
            Hu = self.backend.last_Hu  # H @ sol.u, computed once by the backend
            if data is None:  # the unconstrained step whose own residual failed (_solve)
                data = self.exact.cq.fill(m, W, xd, self.u_prev, xd_rows)
        else:
            data = self.exact.cq.fill(m, W, xd, self.u_prev, xd_rows)
        U = sol.u
        if data.b.size and self.exact is not self.backend:
            # an interior-point point sits up to its tolerance off the active set, which
            # moves u along flat directions by far more than the KKT residual shows:
            # solve on its active set exactly whenever that certifies
            for tol in (1e-6, 1e-5, 1e-7, 1e-4):  # active-set guesses, tightest slack first
                pol = polish(data, U, act_tol=tol)
                if pol is not None and kkt_residual(data, pol[0], pol[1]) <= KKT_TOL:
                    return pol[0].reshape(U.shape), "optimal", "polished", data
            # no active set found near the point: a small KKT residual does not rule out an
            # error of sqrt(mu) along flat directions, so solve it exactly instead
            alt = self.exact.solve(m, W, xd, self.u_prev, **rows)
            if alt.status == "optimal" and kkt_residual(data, alt.u, alt.duals) <= KKT_TOL:
                return alt.u, "optimal", "resolved:daqp", data
        if kkt_certified(data, U, sol.duals, Hu, KKT_TOL):
            return U, "optimal", None, data
        pol = polish(data, U)
        if pol is not None and kkt_residual(data, pol[0], pol[1]) <= KKT_TOL:
            return pol[0].reshape(U.shape), "optimal", "polished", data
        if self.exact is not self.backend:
            alt = self.exact.solve(m, W, xd, self.u_prev, **rows)
            if alt.status == "optimal" and kkt_residual(data, alt.u, alt.duals) <= KKT_TOL:
                return alt.u, "optimal", "resolved:daqp", data
        return U, "fallback:kkt", None, data

    def solve(self, belief: Belief, step: int, *, silence: bool = True) -> ControlResult:
        """Solve and apply the rules of the module docstring. Overflow shows up as a status,
        never a warning: ``silence=False`` when the caller already runs under
        ``np.errstate(all="ignore")``."""
        xd = self.desired.window(step)
        if not silence:
            return self._solve(belief.mean, belief.cov, xd)
        with np.errstate(all="ignore"):
            return self._solve(belief.mean, belief.cov, xd)

    def _solve(self, m, W, xd, xd_rows=None) -> ControlResult:
        """One solve on the cost's desired states ``xd`` (N, 4); ``xd_rows`` (N, 4), if
        given, the desired states the ``dx`` rows are measured from (the DAQP backend only:
        the risk-ambiguity loop shifts ``xd`` but not its corridors)."""
        rows = {} if xd_rows is None else {"xd_rows": xd_rows}
        try:
            sol = self.backend.solve(m, W, xd, self.u_prev, **rows)
        except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
            N = self.problem.N
            nan = np.full((N, NU), np.nan)
            msg = f"numerical_error ({type(exc).__name__})"
            sol = QPSolution(nan, np.full((N, 4), np.nan), msg, float("nan"), 0.0, 0)
        status, U, note, data = sol.status, sol.u, None, None
        if self._free and status == "optimal" and self.backend.last_residual <= KKT_TOL:
            # the unconstrained step certified itself (a non-finite u fails): apply it
            self.u_prev = U[0].copy()
            return ControlResult(U, status, sol.mean, sol.objective, sol, None)
        # a finite sum means every entry is finite; only otherwise test them one by one
        finite = math.isfinite(U.sum()) or bool(np.isfinite(U).all())
        if status == "optimal" and finite:
            U, status, note, data = self._certify(sol, m, W, xd, xd_rows)
        elif status == "optimal_inaccurate" and finite:
            if sol.violation <= INACCURATE_MAX_VIOLATION:
                status = "inaccurate"  # reduced tolerances met and feasible: apply it
            else:
                status = "fallback:optimal_inaccurate"
        elif not status.startswith("fallback:"):
            status = f"fallback:{status}"
        if status.startswith("fallback:"):
            cons = self.problem.constraints
            try:
                U_free = self.exact.unconstrained(m, W, xd, self.u_prev)
            except (ValueError, np.linalg.LinAlgError, ArithmeticError):
                U_free = np.full((self.problem.N, NU), np.nan)  # the planner raises on it
            U = clip_inputs(U_free, cons.input_box, cons.rate_box, self.u_prev)
        self.u_prev = U[0].copy()
        if U is sol.u:
            mean, obj = sol.mean, sol.objective
        else:
            mean = planned_means(self.problem.maps, m, U)
            obj = self.exact.cq.objective(data, U) if note else float("nan")
        return ControlResult(U, status, mean, obj, sol, note)
