"""The N-step control QP: prediction maps, constraints as data, assembly, backends.

design.md, sections "The N-step control QP", "Constraints" and "Backends".
"""

from .backends import BACKENDS
from .constraints import CONSTRAINT_BUILDERS, ConstraintSet, StageConstraint, clip_inputs
from .loop import ControlLoop
from .options import ControlOptions
from .prediction import PredictionMaps, planned_means, prediction_maps
from .problem import ControlProblem
from .risk_ambiguity import RiskAmbiguityLoop
from .solution import INACCURATE_MAX_VIOLATION, QPSolution

__all__ = [
    "BACKENDS",
    "CONSTRAINT_BUILDERS",
    "ConstraintSet",
    "ControlOptions",
    "ControlProblem",
    "INACCURATE_MAX_VIOLATION",
    "PredictionMaps",
    "QPSolution",
    "StageConstraint",
    "clip_inputs",
    "planned_means",
    "prediction_maps",
]


def make_control_loop(scenario, copts: ControlOptions, backend=None) -> ControlLoop:
    """The control loop of ``copts.objective`` (design.md, "The N-step control QP" and
    "Risk + ambiguity"): :class:`RiskAmbiguityLoop` for ``"risk-ambiguity"``, else
    :class:`ControlLoop` (``"efe"``, ``"ce"``). A new objective's loop is added here."""
    if copts.objective == "risk-ambiguity":
        return RiskAmbiguityLoop(scenario, copts, backend)
    return ControlLoop(scenario, copts, backend)
