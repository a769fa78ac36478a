"""Rounding and repair of a relaxed schedule, and a local search (design.md, "Integer
schedules").

``evaluate(K)`` maps integer schedules (M, N) to their exact objective (M,).
"""

from __future__ import annotations

import numpy as np

from ...core import clock
from .coupling import Coupling

__all__ = ["round_repair", "local_search"]


def round_repair(evaluate, s, kl, kh, coupling: Coupling | None):
    """Round ``sqrt(s)`` into ``[kl, kh]``; while a coupling row is violated, lower by one
    the coordinate (of the violated rows) whose decrement costs least. None if impossible."""
    k = np.clip(np.rint(np.sqrt(s)), kl, kh).astype(int)
    if coupling is None:
        return k
    while True:
        bad = coupling.violated(k)
        if bad.size == 0:
            return k
        idx = np.flatnonzero((k > kl) & np.any(coupling.rows[bad] > 0, axis=0))
        if idx.size == 0:
            return None
        cand = np.repeat(k[None, :], idx.size, axis=0)
        cand[np.arange(idx.size), idx] -= 1
        k = cand[int(np.argmin(evaluate(cand)))]


def local_search(
    evaluate, k, fk, k_min, k_max, coupling: Coupling | None, max_rounds=200, deadline=None
):
    """Best-improvement search over ``+-1`` moves and (with coupling) pair swaps; no round
    starts once the ``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time) has
    passed, so a plan at its deadline keeps the schedule it has (design.md, "Statuses and
    fallback")."""
    N = k.size
    eye = np.eye(N, dtype=int)
    moves = np.vstack([eye, -eye])
    if coupling is not None and N > 1:
        i, j = np.where(~np.eye(N, dtype=bool))
        moves = np.vstack([moves, eye[i] - eye[j]])
    for _ in range(max_rounds):
        if clock.passed(deadline):
            break
        cand = k[None, :] + moves
        ok = (cand >= k_min).all(1) & (cand <= k_max).all(1)
        if coupling is not None:
            ok &= coupling.feasible(cand)
        cand = cand[ok]
        if cand.shape[0] == 0:
            break
        fc = evaluate(cand)
        j = int(np.argmin(fc))
        if fc[j] >= fk - 1e-14 * max(1.0, abs(fk)):
            break
        k, fk = cand[j], float(fc[j])
    return k, fk
