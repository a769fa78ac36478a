"""Clarabel settings in one place (design.md, section "Statuses and fallback").

Two spellings of the same settings: a ``clarabel.DefaultSettings`` for the direct API and a
keyword dict for ``cvxpy.Problem.solve(solver=CLARABEL, **kwargs)``.
"""

from __future__ import annotations

__all__ = ["clarabel_kwargs", "clarabel_settings", "SENSING_CLARABEL"]

#: Settings of the conic sensing relaxation (tighter than Clarabel's defaults).
SENSING_CLARABEL = {
    "tol_gap_abs": 1e-9,
    "tol_gap_rel": 1e-9,
    "tol_feas": 1e-9,
    "static_regularization_constant": 1e-10,
}


def clarabel_kwargs(tol: float, max_iter: int | None = None) -> dict:
    """``tol_gap_abs = tol_gap_rel = tol_feas = tol`` (and ``max_iter``) as a dict."""
    out = {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
    if max_iter is not None:
        out["max_iter"] = max_iter
    return out


def clarabel_settings(tol: float, max_iter: int, *, for_update: bool = True):
    """A quiet ``clarabel.DefaultSettings``; ``for_update`` disables presolve, which
    Clarabel's ``update()`` of the problem data requires."""
    import clarabel  # lazy: a planner that never builds a Clarabel program does not load it

    st = clarabel.DefaultSettings()
    st.verbose = False
    if for_update:
        st.presolve_enable = False
    for k, v in clarabel_kwargs(tol, max_iter).items():
        setattr(st, k, v)
    return st
