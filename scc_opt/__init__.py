"""scc_opt: joint control and sensing planning for closed-loop SCC UAV systems.

The folders follow the data flow: :mod:`~scc_opt.model` -> :mod:`~scc_opt.inference` ->
:mod:`~scc_opt.planning` -> :mod:`~scc_opt.simulation` -> :mod:`~scc_opt.runner` ->
:mod:`~scc_opt.output` -> :mod:`~scc_opt.cli`, all over :mod:`~scc_opt.core` (errors,
validation, files). Each layer imports only the layers below it (``pyproject.toml``'s
import-linter contract).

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
    "ChannelMap": "model",
    "load_channel_map": "model",
    "ConfigError": "core.errors",
    "Experiment": "runner.experiment",
    "load_experiment": "runner.experiment",
    "run_experiment": "runner.executors",
    "summarize": "runner.summary",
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
    "Fleet": "model",
    "load_fleet": "model",
    "FleetRun": "simulation",
    "simulate_fleet": "simulation",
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
    from .core.errors import ConfigError
    from .inference import Belief, free_energy, gaussian_vfe, predict, update
    from .model import Dynamics, GoalPrior, Scenario, SensingModel, Trajectory, load_scenario
    from .model.channel import ChannelMap, load_channel_map
    from .model.fleet import Fleet, load_fleet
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
    from .runner.executors import run_experiment
    from .runner.experiment import Experiment, load_experiment
    from .runner.summary import summarize
    from .simulation.fleet import FleetRun, simulate_fleet
    from .simulation.single import Run, simulate
