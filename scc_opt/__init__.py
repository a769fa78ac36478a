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
    PlannerOptions,
    PlannerSpec,
    load_planner,
    load_planner_spec,
    planner_types,
)
from .planning.qp import EFEOptions, EFEPlanner
from .planning.sensing import CoupledSensing, SensingResult
from .simulation import Run, simulate

__version__ = "0.1.0"

__all__ = [
    "Belief",
    "CoupledSensing",
    "EFEOptions",
    "EFEPlanner",
    "SensingResult",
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
]
