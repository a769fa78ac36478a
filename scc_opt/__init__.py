"""scc_opt: joint control and sensing planning for closed-loop SCC UAV systems.

Data flow: :mod:`~scc_opt.model` -> :mod:`~scc_opt.inference` ->
:mod:`~scc_opt.planning` -> :mod:`~scc_opt.simulation` ->
:mod:`~scc_opt.experiments` -> :mod:`~scc_opt.cli`.

The public names below are imported lazily, on first use (PEP 562), so that
``import scc_opt.cli`` (the ``scc-opt`` command) starts without importing
numpy, scipy and cvxpy; the command imports them once it handles Ctrl-C.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> submodule that defines it
_EXPORTS = {
    "ChannelMap": "channel",
    "load_channel_map": "channel",
    "ConfigError": "errors",
    "Experiment": "experiments",
    "load_experiment": "experiments",
    "run_experiment": "experiments",
    "summarize": "experiments",
    "Belief": "inference",
    "free_energy": "inference",
    "gaussian_vfe": "inference",
    "predict": "inference",
    "update": "inference",
    "Dynamics": "model",
    "GoalPrior": "model",
    "Scenario": "model",
    "SensingModel": "model",
    "Trajectory": "model",
    "load_scenario": "model",
    "Plan": "planning",
    "Planner": "planning",
    "PlannerOptions": "planning",
    "PlannerSpec": "planning",
    "load_planner": "planning",
    "load_planner_spec": "planning",
    "planner_types": "planning",
    "ConstraintSet": "planning.control",
    "ControlOptions": "planning.control",
    "StageConstraint": "planning.control",
    "EFEOptions": "planning.efe",
    "EFEPlanner": "planning.efe",
    "JointOptions": "planning.joint",
    "JointPlanner": "planning.joint",
    "OneHotOptions": "planning.onehot",
    "OneHotPlanner": "planning.onehot",
    "CoupledSensing": "planning.sensing",
    "SensingOptions": "planning.sensing",
    "SensingResult": "planning.sensing",
    "Run": "simulation",
    "simulate": "simulation",
    "Fleet": "fleet",
    "load_fleet": "fleet",
    "FleetRun": "fleet_simulation",
    "simulate_fleet": "fleet_simulation",
}

__all__ = [
    "Belief",
    "ConstraintSet",
    "ControlOptions",
    "CoupledSensing",
    "EFEOptions",
    "EFEPlanner",
    "JointOptions",
    "JointPlanner",
    "OneHotOptions",
    "OneHotPlanner",
    "SensingOptions",
    "SensingResult",
    "StageConstraint",
    "ConfigError",
    "Dynamics",
    "Experiment",
    "GoalPrior",
    "Plan",
    "Planner",
    "PlannerOptions",
    "PlannerSpec",
    "Run",
    "Scenario",
    "SensingModel",
    "Trajectory",
    "free_energy",
    "gaussian_vfe",
    "load_experiment",
    "load_planner",
    "load_planner_spec",
    "load_scenario",
    "planner_types",
    "predict",
    "run_experiment",
    "simulate",
    "summarize",
    "update",
    "Fleet",
    "FleetRun",
    "load_fleet",
    "simulate_fleet",
    "ChannelMap",
    "load_channel_map",
]


def __getattr__(name: str):
    """Import a public name on first access (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later accesses skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs: the eager imports
    from .channel import ChannelMap, load_channel_map
    from .errors import ConfigError
    from .experiments import Experiment, load_experiment, run_experiment, summarize
    from .fleet import Fleet, load_fleet
    from .fleet_simulation import FleetRun, simulate_fleet
    from .inference import Belief, free_energy, gaussian_vfe, predict, update
    from .model import Dynamics, GoalPrior, Scenario, SensingModel, Trajectory, load_scenario
    from .planning import (
        Plan,
        Planner,
        PlannerOptions,
        PlannerSpec,
        load_planner,
        load_planner_spec,
        planner_types,
    )
    from .planning.control import ConstraintSet, ControlOptions, StageConstraint
    from .planning.efe import EFEOptions, EFEPlanner
    from .planning.joint import JointOptions, JointPlanner
    from .planning.onehot import OneHotOptions, OneHotPlanner
    from .planning.sensing import CoupledSensing, SensingOptions, SensingResult
    from .simulation import Run, simulate
