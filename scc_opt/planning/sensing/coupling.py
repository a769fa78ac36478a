"""Linear coupling rows of an integer schedule: ``rows @ k <= rhs`` (design.md, "Branch and
bound").

A per-horizon subcarrier budget is one row of ones; a fleet's per-slot budgets would be one
row per slot over the flat vector of every UAV's schedule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Coupling"]


@dataclass(frozen=True, eq=False)
class Coupling:
    """``rows`` (R, n) non-negative, ``rhs`` (R,); integer caps ``floor(rhs + 1e-9)``."""

    rows: np.ndarray
    rhs: np.ndarray

    @classmethod
    def budget(cls, n: int, budget: float | None) -> Coupling | None:
        """One row of ones (``sum k <= budget``), or None without a budget."""
        if budget is None:
            return None
        return cls(np.ones((1, n)), np.array([float(budget)]))

    @property
    def caps(self) -> np.ndarray:
        return np.floor(self.rhs + 1e-9)

    @property
    def single_budget(self) -> float | None:
        """The budget if this is one row of ones, else None."""
        if self.rows.shape[0] == 1 and np.all(self.rows == 1):
            return float(self.rhs[0])
        return None

    def feasible(self, K: np.ndarray) -> np.ndarray:
        """Which schedules ``K`` (M, n) satisfy every row, (M,) bool."""
        return np.all(K @ self.rows.T <= self.caps, axis=1)

    def violated(self, k: np.ndarray) -> np.ndarray:
        """Indices of the rows ``k`` (n,) violates."""
        return np.flatnonzero(self.rows @ k > self.caps)


def cap_of(coupling: Coupling | None) -> float:
    """The single budget's integer cap (``inf`` without coupling)."""
    if coupling is None:
        return math.inf
    return float(coupling.caps.min())
