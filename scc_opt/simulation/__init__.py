"""Closed loops: the true system, the filter and a planner, step by step.

design.md, section "Simulation". :func:`simulate` flies one UAV (:class:`Run`);
:func:`simulate_fleet` flies a fleet on one slot budget (:class:`FleetRun`). Both draw
their noise from documented per-seed streams, so runs are paired across planners.
"""

from .fleet import FleetRun, simulate_fleet
from .single import Run, simulate, simulate_flights

__all__ = ["Run", "simulate", "simulate_flights", "FleetRun", "simulate_fleet"]
