"""The result of one control-QP solve, whatever the backend (design.md, "Statuses")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["QPSolution", "CLARABEL_STATUS", "INACCURATE_MAX_VIOLATION"]

#: Clarabel status -> our status (cvxpy's names where they exist)
CLARABEL_STATUS = {
    "Solved": "optimal",
    "PrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostSolved": "optimal_inaccurate",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "max_iterations",
    "MaxTime": "time_limit",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "insufficient_progress",
}

#: Largest constraint violation with which an ``AlmostSolved`` point is still applied.
INACCURATE_MAX_VIOLATION = 1e-6


@dataclass(eq=False, slots=True)
class QPSolution:
    """Raw result of one QP solve (built every step: slotted, read-only by convention).

    Attributes
    ----------
    u : ndarray, shape (N, 2)
        Planned inputs (NaN when the solver returned no point).
    mean : ndarray, shape (N, 4)
        Planned means ``mu_1..mu_N`` at ``u``.
    status : str
        ``"optimal"`` or the solver's non-optimal status (our names).
    objective : float
        The original objective at ``u``, constants included.
    solve_time_s : float
        Wall time of the solver call proper.
    iterations : int
    update_time_s : float
        Wall time of the data update (Clarabel ``update``), 0 where none.
    reported_time_s : float
        The solver's self-reported time (cvxpy backend), NaN where none.
    violation : float
        Largest constraint violation of the returned point (0 if not computed).
    k : ndarray, shape (N,), optional
        Subcarriers, when the program also chose ``k`` (the one-hot joint program).
    duals : ndarray, optional
        Multipliers (>= 0) of the inequality rows, in the documented row order (None where
        the backend does not report them).
    """

    u: np.ndarray
    mean: np.ndarray
    status: str
    objective: float
    solve_time_s: float
    iterations: int
    update_time_s: float = 0.0
    reported_time_s: float = math.nan
    violation: float = math.nan
    k: np.ndarray | None = None
    duals: np.ndarray | None = None
