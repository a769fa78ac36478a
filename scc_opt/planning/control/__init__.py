"""The N-step control QP: prediction maps, constraints as data, assembly, backends.

design.md, sections "The N-step control QP", "Constraints" and "Backends".
"""

from .backends import BACKENDS
from .constraints import CONSTRAINT_BUILDERS, ConstraintSet, StageConstraint, clip_inputs
from .options import ControlOptions
from .prediction import PredictionMaps, planned_means, prediction_maps
from .problem import ControlProblem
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
