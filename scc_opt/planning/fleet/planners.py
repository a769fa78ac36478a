r"""Fleet planners: every UAV's control planner plus one allocation of the slot budget.

design.md, section "Fleet". A fleet planner is built once for a
:class:`~scc_opt.model.fleet.Fleet`: it builds the control planner named by its ``control``
option (any planner file, e.g. ``efe-n10``) once per UAV, and every slot

1. plans each UAV's input from its own belief (the control planner's own ``k`` is not
   used),
2. decides the allocation ``k_{t+1} = (k_{1,t+1}, .., k_{M,t+1})`` with
   ``sum_i k_{i,t+1} <= slot_budget`` (and ``k_i >= 1`` unless ``allow_skip``).

Types: ``fleet-equal`` (:func:`~.allocation.equal_split`), ``fleet-paper``
(:func:`~.allocation.paper_split` of the UAVs' ``k*``), ``fleet-coupled`` (the flat
program of :mod:`.program`, ``integer = "round"`` or ``"exact"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ...core import clock
from ...core.errors import ConfigError, PlanningError
from ...core.validation import as_choice, as_int, as_str
from ...model import NU, Fleet
from ..base import OPTIMAL_STATUSES, BasePlanner, PlannerOptions
from ..registry import planner_class, register
from ..sensing.options import check_deadline, check_search_limits
from ..specs import load_planner_spec
from .allocation import equal_split, paper_split
from .program import FLEET_INTEGER_MODES, FleetSensing

__all__ = [
    "FleetPlan",
    "FleetPlanner",
    "FleetEqual",
    "FleetPaper",
    "FleetCoupled",
]


@dataclass(frozen=True, eq=False)
class FleetPlan:
    """One slot's fleet plan.

    Attributes
    ----------
    u : ndarray, shape (M, 2)
        Inputs to apply now.
    k : ndarray, shape (M,)
        Subcarriers of the next slot's measurements (0 = not measured), ``sum <= budget``.
    k_schedule : ndarray, shape (M, N)
        Planned allocations of the next ``N`` slots (``k_schedule[:, 0] == k``).
    status : str
        ``"optimal"``, a UAV's non-optimal control status, or ``"sensing:<status>"``.
    plans : tuple of Plan
        The UAVs' control plans, (M,).
    objective, bound, gap : float
        The allocation program's value, certified bound and gap (NaN for the rules).
    nodes : int
    solve_time_s : float
        Solver time of the control plans and the allocation program.
    """

    u: np.ndarray
    k: np.ndarray
    k_schedule: np.ndarray
    status: str
    plans: tuple
    objective: float = math.nan
    bound: float = math.nan
    gap: float = math.nan
    nodes: int = 0
    solve_time_s: float = 0.0
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FleetOptions(PlannerOptions):
    """``control``: the control planner of every UAV (a planner name or file)."""

    control: str = "efe-n10"

    def __post_init__(self):
        as_str("control", self.control, max_len=4095)
        try:
            spec = load_planner_spec(self.control)
        except ConfigError as exc:  # the option that named it, then the file's own error
            raise ConfigError(str(exc), field="control") from None
        if planner_class(spec.type, spec.source).plans_for != "uav":
            raise ConfigError("expected a single-UAV control planner", field="control")


class FleetPlanner(BasePlanner):
    """Base class of the fleet planners (module docstring); subclasses implement
    :meth:`allocate`. A plugin adds a fleet planner by subclassing it (``plans_for =
    "fleet"``), as a single-UAV plugin subclasses :class:`~scc_opt.Planner`."""

    plans_for: ClassVar[str] = "fleet"
    Options = FleetOptions

    def __init__(self, fleet: Fleet, options=None, name=None):
        self.check_target(fleet, name)
        self.fleet = fleet
        self.options = options if options is not None else self.Options()
        self.name = name or self.type_name
        spec = load_planner_spec(self.options.control)
        self.controls = [spec.build(sc) for sc in fleet.uavs]
        self.horizon = max(p.horizon for p in self.controls)

    def reset(self, rngs=None) -> None:
        """Start a run; ``rngs`` are the UAVs' planner streams, (M,)."""
        for i, p in enumerate(self.controls):
            p.reset(None if rngs is None else rngs[i])

    def allocate(self, beliefs, plans, step) -> tuple[np.ndarray, dict]:  # pragma: no cover
        """``(k_schedule (M, N), diagnostics)``."""
        raise NotImplementedError

    def plan(self, beliefs, step: int) -> FleetPlan:
        """Plan slot ``step`` from the UAVs' posteriors ``beliefs`` (M,)."""
        fl = self.fleet
        if len(beliefs) != fl.M:
            raise ConfigError(f"expected {fl.M} beliefs, got {len(beliefs)}", "beliefs")
        plans = []
        for name, p, b in zip(fl.uav_names, self.controls, beliefs, strict=True):
            try:
                plans.append(p.plan(b, step))
            except PlanningError as exc:  # name the UAV whose control planner failed
                raise PlanningError(f"UAV {name!r}: {exc.reason}") from None
        plans = tuple(plans)
        ksched, diag = self.allocate(beliefs, plans, step)
        ksched = np.asarray(ksched, dtype=int)
        k = ksched[:, 0]
        status = "optimal"
        for p in plans:
            if p.status not in OPTIMAL_STATUSES:
                status = p.status
                break
        sens = diag.get("status", "optimal")
        if status == "optimal" and sens != "optimal":
            status = f"sensing:{sens}"
        u = np.stack([p.u for p in plans]).reshape(fl.M, NU)
        plan = FleetPlan(
            u=u,
            k=k,
            k_schedule=ksched,
            status=status,
            plans=plans,
            objective=diag.get("objective", math.nan),
            bound=diag.get("bound", math.nan),
            gap=diag.get("gap", math.nan),
            nodes=diag.get("nodes", 0),
            solve_time_s=sum(p.solve_time_s for p in plans) + diag.get("solve_time_s", 0.0),
            info=diag,
        )
        return self.checked(plan, step)

    def checked(self, plan: FleetPlan, step: int) -> FleetPlan:
        """Return ``plan`` if its allocation ``k`` (M,) lies in ``k_min..K`` within the slot
        budget; otherwise raise :class:`PlanningError`. (Each UAV's inputs were checked by its
        own control planner's :meth:`~scc_opt.Planner.checked`.)"""
        fl, k = self.fleet, plan.k
        if k.min() < fl.k_min or k.max() > fl.K or k.sum() > fl.slot_budget:
            raise PlanningError(
                f"planner {self.name!r} at step {step}: allocation {k.tolist()} outside"
                f" {fl.k_min}..{fl.K} or over the slot budget {fl.slot_budget}"
            )
        return plan

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, options={self.options!r})"


@register
class FleetEqual(FleetPlanner):
    """The slot budget split equally (:func:`~.allocation.equal_split`)."""

    type_name = "fleet-equal"

    def allocate(self, beliefs, plans, step):
        fl, N = self.fleet, self.horizon
        cols = [equal_split(fl.M, fl.slot_budget, fl.K, step + 1 + tau) for tau in range(N)]
        return np.stack(cols, axis=1), {}


@register
class FleetPaper(FleetPlanner):
    """The paper's ``k*`` per UAV, repaired to the budget (:func:`~.allocation.paper_split`)."""

    type_name = "fleet-paper"

    def __init__(self, fleet, options=None, name=None):
        super().__init__(fleet, options, name)
        self.k_star = np.array([sc.k_star(1, sc.sensing.K) for sc in self.fleet.uavs])
        k = paper_split(self.k_star, self.fleet.slot_budget, self.fleet.allow_skip)
        self._sched = np.repeat(k[:, None], self.horizon, axis=1)

    def allocate(self, beliefs, plans, step):
        return self._sched.copy(), {}


@dataclass(frozen=True)
class FleetCoupledOptions(FleetOptions):
    """``fleet-coupled`` options: ``control``; ``integer`` (``"round"`` | ``"exact"``),
    ``horizon`` (N of the allocation program; default the control planner's),
    ``node_limit``, ``time_limit_s``, ``sensing_tol`` (of ``exact``), ``deadline_ms`` (of
    ``exact``: a bound on the whole slot's plan, the UAVs' control plans included, in ms
    from its start; default None)."""

    integer: str = "round"
    horizon: int | None = None
    node_limit: int = 2000
    time_limit_s: float = 10.0
    sensing_tol: float = 1e-7
    deadline_ms: float | None = None

    def __post_init__(self):
        FleetOptions.__post_init__(self)
        s = object.__setattr__
        s(self, "integer", as_choice("integer", self.integer, FLEET_INTEGER_MODES))
        if self.horizon is not None:
            s(self, "horizon", as_int("horizon", self.horizon, minimum=1, maximum=500))
        limits = check_search_limits(self.node_limit, self.time_limit_s, self.sensing_tol)
        for name, value in zip(("node_limit", "time_limit_s", "sensing_tol"), limits, strict=True):
            s(self, name, value)
        s(self, "deadline_ms", check_deadline(self.deadline_ms))
        if self.deadline_ms is not None and self.integer != "exact":
            raise ConfigError("only read with integer = 'exact'", field="deadline_ms")


@register
class FleetCoupled(FleetPlanner):
    """One program over every UAV's schedule with a budget row per slot (:mod:`.program`).

    With a position-dependent channel the information coefficient of UAV ``i`` at planned
    slot ``tau`` is ``a_{i,tau} = a_i(mu_{i,tau})`` (``SensingModel.info_coeff``) along its
    control planner's planned mean ``mu_{i,1..N}`` (design.md, "Channel models").

    With ``deadline_ms`` the slot's plan (the UAVs' control plans, then the search) is
    bounded: the search returns its incumbent at the deadline (``sensing:deadline``); a
    deadline passed before the search starts gives the last allocation shifted by one slot,
    or before any, the equal split (``sensing:fallback:deadline``).
    """

    type_name = "fleet-coupled"
    Options = FleetCoupledOptions

    def __init__(self, fleet, options=None, name=None):
        super().__init__(fleet, options, name)
        o = self.options
        N = o.horizon or self.horizon
        self.horizon = N
        tq = [
            np.array(getattr(p, "terminal_Q", sc.goal.Q_goal))
            for p, sc in zip(self.controls, fleet.uavs, strict=True)
        ]
        self.program = FleetSensing(
            fleet.uavs,
            N,
            fleet.slot_budget,
            allow_skip=fleet.allow_skip,
            terminal_Qs=tq,
            integer=o.integer,
            node_limit=o.node_limit,
            time_limit_s=o.time_limit_s,
            tol=o.sensing_tol,
        )
        self._varying = [sc.sensing.varying for sc in fleet.uavs]
        self._deadline = None
        self._budget = clock.DeadlineBudget(o.deadline_ms)

    def plan(self, beliefs, step: int) -> FleetPlan:
        self._deadline = self._budget.start()  # deadline_ms less the reserve for what follows
        out = super().plan(beliefs, step)
        self._budget.finish()
        return out

    def _fallback(self, step):
        """The allocation when the deadline passed before the search: the last schedule
        shifted by one slot, or the equal split before any."""
        k = self.program.shift_previous()
        if k is None:
            fl = self.fleet
            cols = [
                equal_split(fl.M, fl.slot_budget, fl.K, step + 1 + tau)
                for tau in range(self.horizon)
            ]
            k = np.stack(cols, axis=1)
        return k, {"status": "fallback:deadline"}

    def reset(self, rngs=None):
        super().reset(rngs)
        self.program.reset()
        self._budget.reset()

    def _info_coeffs(self, plans):
        if not any(self._varying):
            return None
        out = []
        for sc, p, var in zip(self.fleet.uavs, plans, self._varying, strict=True):
            mu = p.info.get("planned_mean") if var else None
            if mu is None or not np.all(np.isfinite(mu)):
                out.append(sc.sensing.nominal_info_coeff)  # constant, or no usable trajectory
                continue
            mu = np.asarray(mu, dtype=float)
            idx = np.minimum(np.arange(self.horizon), len(mu) - 1)  # a shorter control horizon
            out.append(np.asarray(sc.sensing.info_coeff(mu[idx]), dtype=float))
        return out

    def allocate(self, beliefs, plans, step):
        deadline = self._deadline
        if clock.passed(deadline):
            return self._fallback(step)
        self.program.set_info_coeffs(self._info_coeffs(plans))
        with np.errstate(all="ignore"):
            res = self.program.solve([b.cov for b in beliefs], deadline=deadline)
        return res.k, {
            "status": res.status,
            "objective": res.objective,
            "bound": res.bound,
            "gap": res.gap,
            "nodes": res.nodes,
            "solve_time_s": res.solve_time_s,
            "per_uav_objective": res.per_uav,
        }
