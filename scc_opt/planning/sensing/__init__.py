"""Sensing: the information model, relaxations, branch and bound and its integer envelope,
rules (design.md, "Coupled sensing", "Branch and bound" and "Sensing rules")."""

from .branch_bound import BranchAndBoundResult, branch_and_bound
from .coupling import Coupling
from .envelope import EnvelopeBound, envelope_bound, integer_bound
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
    "EnvelopeBound",
    "GoalPriorRule",
    "INTEGER_MODES",
    "RELAXATIONS",
    "SensingDecision",
    "SensingOptions",
    "SensingResult",
    "branch_and_bound",
    "envelope_bound",
    "integer_bound",
]
