r"""Convexity certificates: certified lower bounds from one gradient (design.md, "Coupled
sensing: relaxations and their certificate").

For convex ``f`` and any point ``s``, :math:`f(s) + \min_{x \in X} \nabla f(s)^\top (x - s)
\le \min_X f`. On a box the minimiser is a vertex; with one knapsack row it is the
fractional knapsack, solved exactly by sorting.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["linear_lower_bound"]


def linear_lower_bound(f, g, s, lo, hi, c=None, r=None) -> float:
    r"""Lower bound :math:`f + \min_{x \in X} g^\top (x - s)`.

    ``X = {lo <= x <= hi}`` or, with ``c > 0`` and ``r``, ``X ∩ {c^T x <= r}`` (a fractional
    knapsack, solved exactly by sorting ``g_i / c_i``). Returns ``inf`` if ``X`` is empty.
    All vectors have shape (N,).
    """
    if c is None:
        x = np.where(g > 0, lo, hi)
        return float(f + g @ (x - s))
    room = r - c @ lo
    if room < -1e-12 * max(1.0, abs(r)):
        return math.inf
    x = lo.copy()
    room = max(room, 0.0)
    neg = np.flatnonzero(g < 0)
    for i in neg[np.argsort(g[neg] / c[neg], kind="stable")]:
        if room <= 0:
            break
        step = min(hi[i] - lo[i], room / c[i])
        x[i] += step
        room -= c[i] * step
    return float(f + g @ (x - s))
