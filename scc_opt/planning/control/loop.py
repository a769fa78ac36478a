"""The control half of a QP planner: backend, fallback rule and the last applied input.

design.md, section "Statuses and fallback".
"""

from __future__ import annotations

import numpy as np

from ...inference import Belief
from ...model import NU
from .backends import BACKENDS, ClarabelBackend
from .constraints import clip_inputs
from .options import ControlOptions
from .problem import ControlProblem
from .solution import INACCURATE_MAX_VIOLATION

__all__ = ["ControlLoop", "DesiredTable"]


class DesiredTable:
    """``x_des(step+1 .. step+N)`` (N, 4) from a table built once (grown on demand)."""

    def __init__(self, scenario, horizon: int):
        self.scenario, self.N = scenario, horizon
        self._xd = scenario.desired(np.arange(scenario.steps + horizon + 2))

    def window(self, step: int) -> np.ndarray:
        N = self.N
        if step + N + 1 > self._xd.shape[0]:
            self._xd = self.scenario.desired(np.arange(2 * (step + N + 1)))
        return self._xd[step + 1 : step + N + 1]


class ControlLoop:
    """The control half shared by the QP planners: backend, fallback, last input."""

    def __init__(self, scenario, copts: ControlOptions, backend=None):
        self.problem = ControlProblem.build(scenario, copts)
        self.backend = backend if backend is not None else BACKENDS[copts.backend](self.problem)
        # the unconstrained fallback always uses the sparse assembly
        self._fallback = (
            self.backend
            if isinstance(self.backend, ClarabelBackend)
            else ClarabelBackend(self.problem)
        )
        self.solver_name = (
            "clarabel"
            if isinstance(self.backend, ClarabelBackend)
            else f"cvxpy+{self.backend.solver}"
        )
        self.desired = DesiredTable(scenario, copts.horizon)
        self.u_prev = np.zeros(NU)

    def reset(self):
        self.backend.reset()  # a run must not depend on the runs before it
        self.u_prev = np.zeros(NU)

    def solve(self, belief: Belief, step: int):
        """Solve and apply the fallback rules; returns ``(U (N, 2), status, solution)``."""
        xd = self.desired.window(step)
        m, W = belief.mean, belief.cov
        sol = self.backend.solve(m, W, xd, self.u_prev)
        status, U = sol.status, sol.u
        finite = bool(np.all(np.isfinite(U)))
        if status == "optimal_inaccurate" and finite and sol.violation <= INACCURATE_MAX_VIOLATION:
            status = "inaccurate"  # reduced tolerances met and feasible: apply it
        elif status != "optimal" or not finite:
            cons = self.problem.constraints
            U = clip_inputs(
                self._fallback.unconstrained(m, W, xd, self.u_prev),
                cons.input_box,
                cons.rate_box,
                self.u_prev,
            )
            status = f"fallback:{status}"
        self.u_prev = U[0].copy()
        return U, status, sol
