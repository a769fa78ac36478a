"""The planner protocol and the :class:`Plan` result (the registry is :mod:`.registry`).

A planner is built once for a :class:`~scc_opt.model.Scenario` (any convex
program is constructed at that time) and then called every closed-loop step:

``plan(belief, step) -> Plan`` returns the input ``u_t`` to apply now and the
number of subcarriers ``k_{t+1}`` for the next measurement, plus the planned
sequences and solver diagnostics.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..core.errors import ConfigError, PlanningError
from ..core.validation import as_int
from ..inference import Belief
from ..model import NU, Fleet, Scenario

__all__ = ["Plan", "BasePlanner", "Planner", "PlannerOptions", "OPTIMAL_STATUSES", "PLANS_FOR"]

#: Statuses that count as a successful plan.
OPTIMAL_STATUSES = ("optimal", "closed_form")
#: Largest closed-loop step a planner accepts.
MAX_STEP = 10**9
_U_SHAPE = (NU,)


@dataclass(frozen=True, eq=False, init=False)
class Plan:
    """Result of one planning step (design.md, "Planner protocol").

    Attributes
    ----------
    u : ndarray, shape (2,)
        Input to apply now.
    k_next : int
        Subcarriers for the next measurement.
    u_sequence : ndarray, shape (N, 2)
        Planned inputs over the horizon (``u_sequence[0] == u``).
    k_sequence : ndarray, shape (N,)
        Planned subcarriers for the next ``N`` measurements (``k_sequence[0] == k_next``).
    status : str
        ``"closed_form"``, ``"optimal"``, or a non-optimal solver status; a
        status starting with ``"fallback:"`` means ``u`` came from the
        documented fallback.
    objective : float
        The control program's objective at the returned plan (NaN if unavailable); for
        coupled planners the sensing program's value is ``info["sensing_objective"]``.
    solver : str
        What produced the plan (``"closed-form"``, ``"clarabel"``, ``"cvxpy+CLARABEL"``...).
    solve_time_s : float
        Wall time spent in the solver call(s) proper, in seconds.
    update_time_s : float
        Wall time of the solver's data update (Clarabel ``update``), 0 where none.
    reported_solve_time_s : float
        The solver's self-reported time (cvxpy backend), NaN where none.
    iterations : int
        Solver iterations of the control program (0 for closed forms).
    bound : float
        Certified lower bound of the (integer) sensing program (NaN where not applicable).
    gap : float
        Sensing objective minus ``bound`` (NaN where not applicable).
    nodes : int
        Branch-and-bound nodes (0 if none).
    """

    u: np.ndarray
    k_next: int
    u_sequence: np.ndarray
    k_sequence: np.ndarray
    status: str
    objective: float = math.nan
    solver: str = "closed-form"
    solve_time_s: float = 0.0
    update_time_s: float = 0.0
    reported_solve_time_s: float = math.nan
    iterations: int = 0
    bound: float = math.nan
    gap: float = math.nan
    nodes: int = 0
    info: dict[str, Any] = field(default_factory=dict)

    def __init__(
        self,
        u,
        k_next,
        u_sequence,
        k_sequence,
        status,
        *,
        objective=math.nan,
        solver="closed-form",
        solve_time_s=0.0,
        update_time_s=0.0,
        reported_solve_time_s=math.nan,
        iterations=0,
        bound=math.nan,
        gap=math.nan,
        nodes=0,
        info=None,
    ):
        # u, k_next, the sequences and the status by position; the rest by keyword only.
        # The fields' order and defaults, written out: a plan is built every step, and one
        # update of the instance dict costs half of the 15 frozen setattr calls of the
        # generated __init__ (tests/test_planner_guards.py keeps the two in step)
        u = np.asarray(u, dtype=float)
        if u.shape != _U_SHAPE:  # a view only where needed
            u = u.reshape(NU)
        useq = np.asarray(u_sequence, dtype=float)
        if useq.ndim != 2 or useq.shape[1] != NU:
            useq = useq.reshape(-1, NU)
        kseq = np.asarray(k_sequence)
        if kseq.ndim != 1 or kseq.size < 1:
            raise ValueError("k_sequence must be a non-empty 1-D array")
        kn = int(k_next)
        if kn != k_next or type(k_next) is bool:  # 3.5, "8" or True are not a count
            raise ValueError(f"k_next must be an integer, got {k_next!r}")
        self.__dict__.update(
            u=u,
            k_next=kn,
            u_sequence=useq,
            k_sequence=kseq,
            status=status,
            objective=objective,
            solver=solver,
            solve_time_s=solve_time_s,
            update_time_s=update_time_s,
            reported_solve_time_s=reported_solve_time_s,
            iterations=iterations,
            bound=bound,
            gap=gap,
            nodes=nodes,
            info={} if info is None else info,
        )

    @property
    def ok(self) -> bool:
        """True when the status is optimal (or a closed form)."""
        return self.status in OPTIMAL_STATUSES


@dataclass(frozen=True)
class PlannerOptions:
    """Base class of the planners' option dataclasses (subclass per planner).

    Options are frozen and parsed once per planner spec: every planner built from a spec
    shares the one options object, so a planner must never change its options."""

    @classmethod
    def parse(cls, options: dict[str, Any], source: str | None = None):
        """Validate a dict of options; unknown keys are errors that list the valid ones."""
        names = {f.name for f in dataclasses.fields(cls)}
        for key in options:
            if key not in names:
                valid = ", ".join(sorted(names)) or "(none)"
                raise ConfigError(
                    f"unknown planner option; valid options are: {valid}",
                    field=key,
                    source=source,
                )
        try:
            return cls(**options)
        except ConfigError as exc:
            raise exc.located(source) if source else exc from None


#: What a planner type plans for: one UAV (:class:`Planner`) or a fleet on one slot budget
#: (:class:`~scc_opt.planning.fleet.FleetPlanner`).
PLANS_FOR = ("uav", "fleet")


class BasePlanner(ABC):
    """What every registered planner type declares (design.md, "Planner protocol").

    Class attributes
    ----------------
    type_name : str
        The ``type`` of its planner files.
    Options : type
        Its :class:`PlannerOptions` dataclass (the planner file's other keys).
    plans_for : {"uav", "fleet"}
        What it is built for: a :class:`~scc_opt.model.Scenario` or a
        :class:`~scc_opt.model.Fleet`. :meth:`check_target` enforces it, once, for the
        constructor, the planner specs and the experiment files alike.
    """

    type_name: ClassVar[str] = ""
    Options: ClassVar[type[PlannerOptions]] = PlannerOptions
    plans_for: ClassVar[str] = "uav"

    @classmethod
    def check_target(cls, target, name: str | None = None) -> None:
        """Raise :class:`ConfigError` (field ``planner``) unless ``target`` is what this type
        plans for: a :class:`Scenario` for ``"uav"``, a :class:`Fleet` for ``"fleet"``."""
        fleet = isinstance(target, Fleet)
        label = f"planner {name!r} (type {cls.type_name!r})" if name else f"{cls.__name__}"
        if cls.plans_for == "fleet" and not fleet:
            raise ConfigError(
                f"{label} plans for a fleet: it needs a fleet experiment (a [fleet] table or"
                " fleet = <file>), or a Fleet to be built for",
                field="planner",
            )
        if cls.plans_for == "uav" and fleet:
            raise ConfigError(
                f"{label} plans for one UAV; a fleet needs a fleet planner (e.g."
                " fleet-coupled), whose 'control' names the UAVs' planner",
                field="planner",
            )
        if not fleet and not isinstance(target, Scenario):
            raise ConfigError(
                f"expected a Scenario or a Fleet, got {type(target).__name__}", field="scenario"
            )

    @abstractmethod
    def plan(self, belief, step: int):
        """Plan at closed-loop ``step``."""

    @abstractmethod
    def checked(self, plan, step: int):
        """Return ``plan`` if it is finite and in range, else raise :class:`PlanningError`."""


class Planner(BasePlanner):
    """Base class of every single-UAV planner.

    Subclasses set ``type_name`` and ``Options`` and implement :meth:`plan`.
    """

    plans_for: ClassVar[str] = "uav"

    def __init__(self, scenario: Scenario, options: PlannerOptions | None = None, name=None):
        if type(scenario) is not Scenario:  # the common case costs one type check
            self.check_target(scenario, name)
        self.options = options if options is not None else self.Options()
        #: ``channel = "learned"`` (design.md, "Channel-map learning"): what the base station
        #: knows of the map ("learned", "prior" or "oracle"); None for the other channels.
        #: The planner never sees the true map unless it is the oracle: it is built on the
        #: prior-mean map and told each step's posterior by :meth:`use_map`.
        self.map_knowledge = None
        if scenario.sensing.channel == "learned":
            self.map_knowledge = getattr(self.options, "map_knowledge", "learned")
            oracle = self.map_knowledge == "oracle"
            scenario = scenario.known_map() if oracle else scenario.believed()
        self.scenario = scenario
        self.name = name or self.type_name
        self._rng = np.random.default_rng(0)

    def use_map(self, scenario: Scenario, belief=None) -> None:
        """Plan the next steps over ``scenario``: the base station's view of a learned
        map (:meth:`~scc_opt.model.Scenario.believed` of the posterior mean), with the
        map belief itself (a :class:`~scc_opt.inference.MapBelief`, for the epistemic
        term). Called by the closed loop before each plan when :attr:`map_knowledge` is
        ``"learned"`` (design.md, "Channel-map learning")."""
        self.scenario = scenario

    @property
    def horizon(self) -> int:
        """Planning horizon ``N`` (1 for one-step planners)."""
        return int(getattr(self.options, "horizon", 1))

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Start a new run; ``rng`` is the planner's own random stream."""
        self._rng = rng if rng is not None else np.random.default_rng(0)

    @abstractmethod
    def plan(self, belief: Belief, step: int) -> Plan:
        """Plan at closed-loop ``step`` from the current posterior ``belief``."""

    @property
    def k_bounds(self) -> tuple[int, int]:
        """``(k_min, k_max)`` every returned ``k`` lies in (default ``(1, K)``)."""
        return 1, self.scenario.sensing.K

    def check_inputs(self, belief, step) -> int:
        """Validate ``plan``'s arguments: a :class:`Belief` and an integer step in
        ``[0, MAX_STEP]``; returns the step as an int."""
        if not isinstance(belief, Belief):
            raise ConfigError(f"expected a Belief, got {type(belief).__name__}", "belief")
        if type(step) is int and 0 <= step <= MAX_STEP:  # the closed loop's case
            return step
        return as_int("step", step, minimum=0, maximum=MAX_STEP)

    def checked(self, plan: Plan, step: int) -> Plan:
        """Return ``plan`` if ``u`` is finite and every ``k`` an integer in
        :attr:`k_bounds`; otherwise raise :class:`~scc_opt.core.errors.PlanningError` (design.md,
        "Statuses and fallback")."""
        # a sum is finite only if every term is (summed as Python floats: no reductions)
        if not math.isfinite(sum(plan.u.tolist()) + sum(plan.u_sequence.ravel().tolist())):
            raise PlanningError(
                f"planner {self.name!r} at step {step}: no finite input, even from the"
                f" fallback ({plan.status}); the belief is outside the range the model can"
                " plan for"
            )
        k, (lo, hi) = plan.k_sequence, self.k_bounds
        kl = k.tolist()  # a few Python ints: min/max without two numpy reductions
        if k.dtype.kind not in "iu" or plan.k_next != kl[0] or min(kl) < lo or max(kl) > hi:
            raise PlanningError(
                f"planner {self.name!r} at step {step}: subcarriers {k!r} outside {lo}..{hi}"
            )
        return plan

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, options={self.options!r})"
