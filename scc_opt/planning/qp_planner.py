"""What the QP planners (``efe``, ``onehot``) share: a control loop and subcarrier bounds.

design.md, sections "Planner protocol" and "Planner outputs".
"""

from __future__ import annotations

import numpy as np

from ..core import clock
from .base import Planner

__all__ = ["QPPlanner"]


class QPPlanner(Planner):
    """A planner with a :class:`~scc_opt.planning.control.loop.ControlLoop` in
    ``self.control`` and bounds ``options.k_min .. self.k_max`` (set by the subclass)."""

    control = None
    k_max: int = 0
    _budget = None

    @property
    def budget(self) -> clock.DeadlineBudget:
        """The plan deadline and its learned reserve (:class:`~.clock.DeadlineBudget`)."""
        if self._budget is None:
            self._budget = clock.DeadlineBudget(getattr(self.options, "deadline_ms", None))
        return self._budget

    @property
    def qp(self):
        """The control backend (``.problem`` is the cvxpy Problem for ``cvxpy``)."""
        return self.control.backend

    @property
    def _u_prev(self) -> np.ndarray:
        return self.control.u_prev

    @property
    def k_bounds(self) -> tuple[int, int]:
        return self.options.k_min, self.k_max

    def use_map(self, scenario, belief=None) -> None:
        """:meth:`Planner.use_map` for the control loop and the rule too."""
        self.scenario = scenario
        self.control.use_map(scenario)
        rule = getattr(self, "rule", None)
        if rule is not None:
            rule.use_map(scenario, belief)

    def reset(self, rng=None):
        super().reset(rng)
        self.control.reset()
        self.budget.reset()
