"""Planners: the protocol, the closed forms, the convex programs and their configs."""

from . import closed_form, efe, fleet, joint, onehot  # noqa: F401  (registers the planner types)
from .base import Plan, Planner, PlannerOptions
from .registry import planner_types
from .specs import PlannerSpec, load_planner, load_planner_spec

__all__ = [
    "Plan",
    "Planner",
    "PlannerOptions",
    "PlannerSpec",
    "load_planner",
    "load_planner_spec",
    "planner_types",
]
