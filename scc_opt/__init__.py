"""scc_opt: joint control and sensing planning for closed-loop SCC UAV systems.

Data flow: :mod:`~scc_opt.model` -> :mod:`~scc_opt.inference` ->
:mod:`~scc_opt.planning` -> :mod:`~scc_opt.simulation` ->
:mod:`~scc_opt.experiments` -> :mod:`~scc_opt.cli`.
"""

from .errors import ConfigError
from .experiments import Experiment, load_experiment, run_experiment, summarize
from .inference import Belief, free_energy, gaussian_vfe, predict, update
from .model import (
    Dynamics,
    GoalPrior,
    Scenario,
    SensingModel,
    Trajectory,
    load_scenario,
)
from .planning import (
    Plan,
    Planner,
    PlannerSpec,
    load_planner,
    load_planner_spec,
    planner_types,
)
from .planning.control import ConstraintSet, ControlOptions, StageConstraint
from .planning.efe import EFEOptions, EFEPlanner
from .planning.onehot import OneHotOptions, OneHotPlanner
from .planning.sensing import CoupledSensing, SensingOptions, SensingResult
from .simulation import Run, simulate

__version__ = "0.1.0"

__all__ = [
    "Belief",
    "ConstraintSet",
    "ControlOptions",
    "CoupledSensing",
    "EFEOptions",
    "EFEPlanner",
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
]
