"""Fleet planning: several UAVs sharing one base station's subcarriers (design.md, "Fleet").

* :mod:`.objective` -- one UAV's coupled sensing objective with skipped slots;
* :mod:`.relaxations` -- certified bounds of a node of that program (in ``k``, in ``s``,
  by slot prices);
* :mod:`.program` -- the flat program over every UAV's schedule, one budget row per slot
  (rounding, local search, branch and bound);
* :mod:`.allocation` -- the equal and the paper's (proportionally repaired) splits;
* :mod:`.planners` -- the planner types ``fleet-equal``, ``fleet-paper``, ``fleet-coupled``.
"""

from .planners import (
    FleetCoupled,
    FleetEqual,
    FleetPaper,
    FleetPlan,
    FleetPlanner,
)
from .program import FleetSensing, FleetSensingResult, slot_coupling

__all__ = [
    "FleetCoupled",
    "FleetEqual",
    "FleetPaper",
    "FleetPlan",
    "FleetPlanner",
    "FleetSensing",
    "FleetSensingResult",
    "slot_coupling",
]
