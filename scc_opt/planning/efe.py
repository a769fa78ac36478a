r"""The ``efe`` planner: an N-step control QP composed with a sensing rule.

design.md, sections "The N-step control QP", "Sensing rules" and "Statuses and fallback".

Each step: the control backend solves the QP for ``u_{t..t+N-1}`` from the belief; the rule
(goal-prior or coupled) plans ``k_{t+1..t+N}`` from the covariance; they share no variable.

Statuses and fallback. ``optimal``: the backend solved the QP. ``inaccurate``: the solver
returned ``optimal_inaccurate`` and the point violates no constraint by more than
:data:`~scc_opt.planning.control.solution.INACCURATE_MAX_VIOLATION` (1e-6); that point is
applied. Anything else gives ``fallback:<status>``: ``u`` is the unconstrained optimum of
the same objective, clipped step by step to the input box and to ``u_{t-1} +- rate`` (so
the actuator and rate limits still hold; the state constraints may not). A coupled rule
that stops short of optimal turns an ``optimal`` control status into ``sensing:<status>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError
from ..inference import Belief
from .base import Plan, PlannerOptions
from .control import make_control_loop
from .control.options import ControlOptions
from .qp_planner import QPPlanner
from .registry import register
from .sensing.options import SensingOptions, resolve_k_bounds
from .sensing.rules import make_rule

__all__ = ["EFEOptions", "EFEPlanner"]


@dataclass(frozen=True)
class EFEOptions(ControlOptions, SensingOptions, PlannerOptions):
    """Options of the ``efe`` planner: :class:`ControlOptions` and :class:`SensingOptions`
    (flat TOML keys; see those classes)."""

    formulation: str | None = None  # removed: the one-hot program is the "onehot" type

    def __post_init__(self):
        if self.formulation is not None:
            raise ConfigError(
                "the one-hot joint program is its own planner type: use type = 'onehot'",
                field="formulation",
            )
        ControlOptions.__post_init__(self)
        SensingOptions.__post_init__(self)
        if self.sensing == "joint":
            raise ConfigError(
                "the schedule planned together with the trajectory is its own planner type:"
                " use type = 'joint'",
                field="sensing",
            )
        self.check_unused()

    @property
    def control(self) -> ControlOptions:
        return self.control_options()

    @property
    def sensing_rule(self) -> SensingOptions:
        return self.sensing_options()


@register
class EFEPlanner(QPPlanner):
    """N-step EFE / certainty-equivalent QP planner with a goal-prior or coupled rule."""

    type_name = "efe"
    Options = EFEOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        o = self.options
        self.k_max = resolve_k_bounds(scenario, o.k_min, o.k_max, o.budget, o.horizon)
        self.control = make_control_loop(scenario, o.control)
        self.rule = make_rule(scenario, o.sensing_rule, o.horizon, self.k_max, self.terminal_Q)

    @property
    def terminal_Q(self) -> np.ndarray:
        return self.control.problem.Qs[-1]

    def plan(self, belief: Belief, step: int) -> Plan:
        step = self.check_inputs(belief, step)
        deadline = self.budget.start()  # deadline_ms less the reserve for what follows
        with np.errstate(all="ignore"):  # overflow shows as a (fallback) status, not a warning
            res = self.control.solve(belief, step, silence=False)
            dec = self.rule.decide(belief.cov, res.mean, deadline=deadline)
        U, status, sol = res.U, res.status, res.solution
        if status == "optimal" and dec.status != "optimal":
            status = f"sensing:{dec.status}"
        info = {"planned_mean": res.mean, "control_note": res.note}
        if dec.info:
            info.update(dec.info)
        plan = Plan(
            U[0],
            dec.k[0],
            U,
            dec.k,
            status,
            objective=res.objective,
            solver=self.control.solver_name,
            solve_time_s=sol.solve_time_s + dec.solve_time_s,
            update_time_s=sol.update_time_s,
            reported_solve_time_s=sol.reported_time_s,
            iterations=sol.iterations,
            bound=dec.bound,
            gap=dec.gap,
            nodes=dec.nodes,
            info=info,
        )
        out = self.checked(plan, step)
        self.budget.finish()
        return out
