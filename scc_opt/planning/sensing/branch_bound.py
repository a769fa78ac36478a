"""A best-first branch and bound over integer boxes ``k in [kl, kh]`` with linear coupling.

design.md, section "Branch and bound". The search is generic: it sees the schedule as a
flat integer vector and is handed

* ``relax(kl, kh, s_warm) -> (s, bound, status, seconds)``: a certified lower bound of the
  node (``inf`` if infeasible) and its relaxed point ``s = k^2``;
* ``evaluate(K) -> f``: the exact objective of integer schedules (M, n);
* ``repair(s, kl, kh) -> k or None``: an integer point of the node from ``s``;
* ``coupling``: rows checked at the leaves.

Branching picks the coordinate whose relaxed ``sqrt(s)`` is most fractional. With
``three_way``, an interval wider than one step is split into the one-step interval around
``sqrt(s)`` (where the caller's relaxation can use chords) and the two remainders.
A node is pruned, and the search stops, when its bound is ``>= incumbent - tol *
max(1, |incumbent|)``. The returned bound is the least of the incumbent, the pruned bounds
and the open bounds: a certified lower bound even at a node or time limit or at the
``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time, status ``"deadline"``).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np

from ...core import clock
from .coupling import Coupling

__all__ = ["BranchAndBoundResult", "branch_and_bound"]


@dataclass(frozen=True, eq=False)
class BranchAndBoundResult:
    """``k`` (n,) int, its objective, the certified ``bound``, status, nodes, solver time."""

    k: np.ndarray
    objective: float
    bound: float
    status: str
    nodes: int
    solve_time_s: float


def branch_and_bound(
    kl0,
    kh0,
    root,
    incumbent,
    relax,
    evaluate,
    repair,
    coupling: Coupling | None,
    *,
    tol: float,
    node_limit: int,
    time_limit_s: float,
    t_start: float,
    three_way: bool = True,
    nodes: int = 1,
    solve_time: float = 0.0,
    branch_score=None,
    branch_split=None,
    deadline: float | None = None,
    cutoff: bool = False,
) -> BranchAndBoundResult:
    """Search from the root ``(s_root, bound_root)`` and ``incumbent = (k, f)``.
    ``branch_score(s, kl, kh) -> (n,)``, if given, replaces the most-fractional rule: the
    free coordinate of the largest score is branched. ``branch_split(s, kl, kh, j) ->
    point or None``, if given and not None, splits coordinate ``j`` into ``[kl_j, point]``
    and ``[point + 1, kh_j]`` instead. ``deadline``, if given, stops the search (status
    ``"deadline"``) once :func:`~scc_opt.core.clock.now` reaches it, checked before every
    node as the limits are; children of a node whose expansion meets the deadline are kept
    unrelaxed with their parent's bound. With ``cutoff``, ``relax`` is called as ``relax(kl, kh, s,
    cutoff)``: a node whose bound reaches ``cutoff`` (the incumbent less the tolerance) is
    pruned, so the relaxation may stop there with any certified bound at least that."""

    def tol_abs(inc):
        return tol * max(1.0, abs(inc))

    s_root, root_lb = root
    best_k, best_f = incumbent
    pruned_lb = math.inf
    heap = []
    counter = 0
    if root_lb < best_f - tol_abs(best_f):
        heap.append((root_lb, counter, kl0, kh0, s_root))
    else:
        pruned_lb = root_lb
    status = "optimal"
    while heap:
        lb, _, kl, kh, s = heap[0]
        if lb >= best_f - tol_abs(best_f):
            break
        if nodes >= node_limit:
            status = "node_limit"
            break
        if time.perf_counter() - t_start > time_limit_s:
            status = "time_limit"
            break
        if clock.passed(deadline):
            status = "deadline"
            break
        heapq.heappop(heap)
        kr = np.sqrt(s)
        freev = np.flatnonzero(kh > kl)
        frac = kr[freev] - np.floor(kr[freev])
        score = np.minimum(frac, 1 - frac) + 1e-9 * (kh[freev] - kl[freev])
        if branch_score is not None:
            score = np.asarray(branch_score(s, kl, kh), dtype=float)[freev] + 1e-12 * score
        tau = int(freev[int(np.argmax(score))])
        m = int(np.clip(math.floor(kr[tau] + 1e-12), kl[tau], kh[tau] - 1))
        cut = None if branch_split is None else branch_split(s, kl, kh, tau)
        if cut is not None and kl[tau] <= cut < kh[tau]:
            children = [(kl[tau], int(cut)), (int(cut) + 1, kh[tau])]
        elif three_way and kh[tau] - kl[tau] > 1:
            children = [(m, m + 1)]
            if m - 1 >= kl[tau]:
                children.append((kl[tau], m - 1))
            if m + 2 <= kh[tau]:
                children.append((m + 2, kh[tau]))
        else:
            children = [(kl[tau], m), (m + 1, kh[tau])]
        for lo_k, hi_k in children:
            ckl, ckh = kl.copy(), kh.copy()
            ckl[tau], ckh[tau] = lo_k, hi_k
            if np.all(ckl == ckh):  # a leaf: evaluate exactly
                kk = ckl.astype(int)
                if coupling is not None and not coupling.feasible(kk[None, :])[0]:
                    continue
                fc = float(evaluate(kk[None, :])[0])
                nodes += 1
                if fc < best_f:
                    best_k, best_f = kk, fc
                else:
                    pruned_lb = min(pruned_lb, fc)
                continue
            if clock.passed(deadline):
                # no time to relax it: the child keeps its parent's bound (a valid one, the
                # child's set lies in the parent's), so the certificate stands
                counter += 1
                heapq.heappush(heap, (lb, counter, ckl, ckh, s))
                continue
            if cutoff:
                cs, clb, _, dt = relax(ckl, ckh, s, best_f - tol_abs(best_f))
            else:
                cs, clb, _, dt = relax(ckl, ckh, s)
            nodes += 1
            solve_time += dt
            if not math.isfinite(clb):
                continue
            kk = repair(cs, ckl, ckh)
            if kk is not None:
                fc = float(evaluate(kk[None, :])[0])
                if fc < best_f:
                    best_k, best_f = kk, fc
            if clb < best_f - tol_abs(best_f):
                counter += 1
                heapq.heappush(heap, (clb, counter, ckl, ckh, cs))
            else:
                pruned_lb = min(pruned_lb, clb)
    open_lb = min((h[0] for h in heap), default=math.inf)
    bound = min(best_f, pruned_lb, open_lb)
    return BranchAndBoundResult(best_k, best_f, bound, status, nodes, solve_time)
