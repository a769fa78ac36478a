"""Sensing: the information model, relaxations, branch and bound, rules (design.md,
"Coupled sensing" and "Sensing rules")."""

from .branch_bound import BranchAndBoundResult, branch_and_bound
from .coupling import Coupling
from .information import CovarianceObjective
from .options import INTEGER_MODES, RELAXATIONS, SensingOptions
from .program import CoupledSensing, SensingResult
from .rules import CoupledRule, GoalPriorRule, SensingDecision

__all__ = [
    "BranchAndBoundResult",
    "CoupledRule",
    "CoupledSensing",
    "Coupling",
    "CovarianceObjective",
    "GoalPriorRule",
    "INTEGER_MODES",
    "RELAXATIONS",
    "SensingDecision",
    "SensingOptions",
    "SensingResult",
    "branch_and_bound",
]
