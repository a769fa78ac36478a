r"""The ``onehot`` planner: the joint (u, k) step as one program (design.md, "The one-hot
joint program").

With the goal-prior sensing cost, choosing ``k_tau in {k_min..k_max}`` is a one-hot
``z_tau`` over the admissible values: ``sum_tau J_s(k_tau) = sum_tau c^T z_tau`` with
``sum z_tau = 1``. The program adds these to the control QP (cvxpy backend). Its simplex
relaxation is exact (a linear cost on a simplex has a vertex optimum) and is solved by
Clarabel; ``integer = "exact"`` solves the mixed-integer form with ``mip_solver``, which a
budget ``sum_tau k_tau <= budget`` needs (the relaxation can then split ``z``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import as_choice, as_int
from ..inference import Belief
from .base import Plan, PlannerOptions
from .control.backends.cvxpy_ import CvxpyBackend
from .control.loop import ControlLoop
from .control.options import ControlOptions
from .control.problem import ControlProblem
from .qp_planner import QPPlanner
from .registry import register
from .sensing.options import resolve_k_bounds

__all__ = ["OneHotOptions", "OneHotPlanner", "OneHotSensing"]


@dataclass(frozen=True)
class OneHotOptions(ControlOptions, PlannerOptions):
    """Control options plus ``k_min``, ``k_max``, ``budget``, ``integer`` (``"relaxed"``
    simplex, default, or ``"exact"``) and ``mip_solver`` (a cvxpy name, default ``"SCIP"``
    from the ``pyscipopt`` package). The control backend is always cvxpy."""

    backend: str = "cvxpy"
    k_min: int = 1
    k_max: int | None = None
    budget: int | None = None
    integer: str = "relaxed"
    mip_solver: str = "SCIP"

    def __post_init__(self):
        if self.backend != "cvxpy":
            raise ConfigError(
                "the one-hot joint program is a cvxpy program: backend must be 'cvxpy'",
                field="backend",
            )
        ControlOptions.__post_init__(self)
        s = object.__setattr__
        s(self, "k_min", as_int("k_min", self.k_min, minimum=1))
        if self.k_max is not None:
            s(self, "k_max", as_int("k_max", self.k_max, minimum=self.k_min))
        if self.budget is not None:
            s(self, "budget", as_int("budget", self.budget, minimum=1))
        s(self, "integer", as_choice("integer", self.integer, ("relaxed", "exact")))
        if not isinstance(self.mip_solver, str):
            raise ConfigError(f"expected a solver name, got {self.mip_solver!r}", "mip_solver")
        if self.budget is not None and self.integer != "exact":
            raise ConfigError(
                "with a budget the one-hot simplex relaxation is not exact"
                " (it can split z between two k): use integer = 'exact'",
                field="integer",
            )


class OneHotSensing:
    """The one-hot block the cvxpy backend attaches: variables ``Z`` (N, n_k), the cost
    ``sum Z c`` and the rows ``sum Z = 1`` (and ``Z >= 0``, the budget)."""

    def __init__(self, kvals, costs, budget, integer: bool, mip_solver: str):
        self.kvals, self.costs, self.budget = kvals, costs, budget
        self.integer, self.mip_solver = integer, mip_solver
        self.Z = None

    def attach(self, N: int):
        import cvxpy as cp  # imported when a one-hot program is built, not before

        self.Z = Z = cp.Variable((N, self.kvals.size), name="z", boolean=self.integer)
        cons = [cp.sum(Z, axis=1) == 1]
        if not self.integer:
            cons.append(Z >= 0)  # relaxation: the simplex (exact for a linear cost)
        if self.budget is not None:
            cons.append(cp.sum(Z @ self.kvals) <= self.budget)
        return cp.sum(Z @ self.costs), cons

    def decode(self):
        if self.Z is None or self.Z.value is None:
            return None
        return self.kvals[np.argmax(self.Z.value, axis=1)]


@register
class OneHotPlanner(QPPlanner):
    """The joint (u, k) program of the module docstring."""

    type_name = "onehot"
    Options = OneHotOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        o = self.options
        if o.objective == "risk-ambiguity":
            raise ConfigError(
                "not available with the one-hot program (its sensing cost is the nominal"
                " J_s(k)); use type = 'efe' or 'joint'",
                field="objective",
            )
        self.k_max = resolve_k_bounds(scenario, o.k_min, o.k_max, o.budget, o.horizon)
        import cvxpy as cp  # lazy: imported when a one-hot program is built

        if o.integer == "exact" and o.mip_solver not in cp.installed_solvers():
            raise ConfigError(
                f"mixed-integer solver {o.mip_solver!r} is not installed (installed:"
                f" {', '.join(cp.installed_solvers())}); `pip install pyscipopt` for SCIP",
                field="mip_solver",
            )
        kvals = np.arange(o.k_min, self.k_max + 1)
        costs = np.asarray(scenario.sensing_cost(kvals), dtype=float)
        self.joint = OneHotSensing(kvals, costs, o.budget, o.integer == "exact", o.mip_solver)
        copts = o.control_options()
        backend = CvxpyBackend(ControlProblem.build(scenario, copts), joint=self.joint)
        self.control = ControlLoop(scenario, copts, backend=backend)
        self._k_star = scenario.k_star(o.k_min, self.k_max)

    def plan(self, belief: Belief, step: int) -> Plan:
        step = self.check_inputs(belief, step)
        res = self.control.solve(belief, step)
        U, status, sol = res.U, res.status, res.solution
        k = sol.k if sol.k is not None else np.full(self.options.horizon, self._k_star)
        plan = Plan(
            u=U[0],
            k_next=k[0],
            u_sequence=U,
            k_sequence=k,
            status=status,
            objective=res.objective,
            solver=self.control.solver_name,
            solve_time_s=sol.solve_time_s,
            reported_solve_time_s=sol.reported_time_s,
            iterations=sol.iterations,
            bound=math.nan,
            info={"planned_mean": res.mean, "control_note": res.note},
        )
        return self.checked(plan, step)
