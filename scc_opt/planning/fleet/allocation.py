r"""Rule-based splits of a slot budget among UAVs (design.md, "Fleet").

* :func:`equal_split` -- ``k_i = floor(b / M)`` and the remainder ``r = b - M floor(b/M)``
  one each to ``r`` UAVs chosen round-robin by slot: UAV ``i`` gets the extra one in slot
  ``t`` when ``(i - t) mod M < r`` (so every UAV gets it equally often). Capped at ``K``.
* :func:`paper_split` -- the paper's ``k*_i`` per UAV when ``sum_i k*_i <= b``. Otherwise
  scaled down proportionally, ``x_i = k*_i b / sum_j k*_j``, floored but at least
  ``k_lo`` (1; 0 with allow_skip only when ``b < M``), the leftover given one each to the
  largest remainders ``x_i - floor(x_i)`` (ties: lower index first) without exceeding
  ``k*_i``, and, if the floor of 1 left it over budget, the largest ``k_i`` (ties: higher
  index first) lowered by one until it fits.
"""

from __future__ import annotations

import numpy as np

__all__ = ["equal_split", "paper_split"]


def equal_split(M: int, budget: int, K: int, slot: int) -> np.ndarray:
    """Equal split of ``budget`` over ``M`` UAVs in ``slot``, (M,) int (module docstring)."""
    q, r = divmod(int(budget), M)
    extra = (np.arange(M) - slot) % M < r
    return np.minimum(q + extra.astype(int), K)


def paper_split(k_star: np.ndarray, budget: int, allow_skip: bool) -> np.ndarray:
    """Proportional repair of the paper's ``k*`` (M,) to ``sum <= budget`` (module doc)."""
    k_star = np.asarray(k_star, dtype=int)
    M = k_star.size
    total = int(k_star.sum())
    if total <= budget:
        return k_star.copy()
    k_lo = 0 if (allow_skip and budget < M) else 1
    x = k_star * budget / total
    k = np.maximum(np.floor(x).astype(int), k_lo)
    left = budget - int(k.sum())
    if left > 0:
        rem = x - np.floor(x)
        for i in np.argsort(-rem, kind="stable"):
            if left == 0:
                break
            if k[i] < k_star[i]:
                k[i] += 1
                left -= 1
    while k.sum() > budget:
        cand = np.flatnonzero(k > k_lo)
        order = cand[::-1]
        i = order[int(np.argmax(k[order]))]
        k[i] -= 1
    return k
