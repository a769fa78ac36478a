r"""The Newton ("riccati") relaxation of the coupled sensing program.

design.md, section "Coupled sensing: relaxations and their certificate". Projected Newton on
the exact convex ``f`` over the box ``s in [k_l^2, k_h^2]`` (exact gradient by reverse mode,
exact Hessian by complex-step differentiation of the gradient); a subcarrier budget enters
through its secant relaxation :math:`\sum_\tau k_{l,\tau} + (s_\tau - k_{l,\tau}^2)/(k_{l,\tau}
+ k_{h,\tau}) \le b`, handled by a safeguarded Newton iteration on its multiplier. The bound
is the convexity certificate of :func:`~.certificate.linear_lower_bound` at the point found.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ...core import clock
from .certificate import linear_lower_bound
from .information import Chords, CovarianceObjective

__all__ = ["Relaxation", "newton_box", "newton_relax", "budget_secant"]


class Relaxation(NamedTuple):
    """A relaxation's answer on a node (a named tuple: unpacks as ``s, bound, status,
    solve_time_s``).

    Attributes
    ----------
    s : ndarray, shape (N,)
        Relaxed ``s``.
    bound : float
        Certified lower bound of the node (``inf`` if infeasible).
    status : str
        ``"optimal"``, ``"infeasible"`` or ``"<conic status>_riccati_fallback"``.
    solve_time_s : float
    """

    s: np.ndarray
    bound: float
    status: str
    solve_time_s: float = 0.0


def budget_secant(kl, kh, budget):
    """Secant of ``sum k <= budget`` on ``[kl, kh]`` in ``s``: ``c @ s <= r``."""
    c = 1.0 / (kl + kh)
    r = budget - float(np.sum(kl - c * kl**2))
    return c, r


def newton_box(
    obj: CovarianceObjective, W, s0, lo, hi, rtol, lin=None, max_iter=80, sep=None, deadline=None
):
    """Projected Newton for ``min f(s) + lin's`` on ``lo <= s <= hi``.

    Returns ``(s, f, g, H_free, free)`` with ``f, g`` of ``f`` alone (no ``lin``); stops when
    the box certificate's gap is below ``rtol * (1 + |f|)``, or at ``deadline`` (an absolute
    :func:`~scc_opt.core.clock.now` time) with ``f, g`` at the current point (the
    certificate is valid at any point, only less tight).
    """
    N = obj.N
    lin = np.zeros(N) if lin is None else lin
    fixed = hi <= lo
    nonfixed = np.flatnonzero(~fixed)
    s = np.clip(s0, lo, hi)
    ls = 0.5 ** np.arange(31)
    for _ in range(max_iter):
        f, g, Hn = obj.fgh(W, s, nonfixed, sep)
        fl, gl = f + lin @ s, g + lin
        far = np.where(gl > 0, lo, hi)
        gap = float(gl @ (s - far))
        H = np.zeros((N, N))
        H[np.ix_(nonfixed, nonfixed)] = Hn
        free = ~fixed
        if gap <= rtol * (1.0 + abs(fl)):
            break
        if clock.passed(deadline):
            break
        hd = np.maximum(np.diag(H), 1e-300)
        pg = np.abs(s - np.clip(s - gl / hd, lo, hi))
        eps = np.minimum(1e-3 * (hi - lo), pg)
        active = fixed | ((s - lo <= eps) & (gl > 0)) | ((hi - s <= eps) & (gl < 0))
        free = ~active
        d = np.zeros(N)
        fi = np.flatnonzero(free)
        if fi.size:
            Hff = H[np.ix_(fi, fi)]
            try:
                d[fi] = -np.linalg.solve(Hff, gl[fi])
            except np.linalg.LinAlgError:
                d[fi] = -np.linalg.lstsq(Hff, gl[fi], rcond=None)[0]
        ai = np.flatnonzero(active & ~fixed)
        d[ai] = -gl[ai] / hd[ai]
        full = np.clip(s + d, lo, hi)
        f1 = obj.forward(W, full[None, :], sep=sep)[0][0] + lin @ full
        pred = float((full - s) @ gl)
        if f1 <= fl + 1e-4 * pred:
            s = full
            continue
        if abs(pred) <= 1e-14 * (1.0 + abs(fl)):
            break  # at rounding level
        cand = np.clip(s[None, :] + ls[1:, None] * d[None, :], lo, hi)
        fc = obj.forward(W, cand, sep=sep)[0] + cand @ lin
        armijo = fc <= fl + 1e-4 * ((cand - s) @ gl)
        if armijo.any():
            j = int(np.argmax(armijo))
        else:
            j = int(np.argmin(fc))
            if fc[j] >= fl:
                break
        s = cand[j]
    else:  # max_iter reached right after a step: f, g, H belong to the previous point
        f, g, Hn = obj.fgh(W, s, nonfixed, sep)
        gl = g + lin
        H = np.zeros((N, N))
        H[np.ix_(nonfixed, nonfixed)] = Hn
    free = ~fixed & ~((s <= lo) & (gl > 0)) & ~((s >= hi) & (gl < 0))
    fi = np.flatnonzero(free)
    Hf = H[np.ix_(fi, fi)]
    return s, f, g, Hf, free


def newton_relax(
    obj: CovarianceObjective,
    W,
    kl,
    kh,
    rtol: float,
    budget: float | None = None,
    s0=None,
    sep: Chords | None = None,
    deadline: float | None = None,
):
    """The relaxation on the node ``[kl, kh]`` -> :class:`Relaxation` (no timing); at the
    ``deadline`` the Newton iterations stop where they are (status ``"deadline"``, the
    certificate at that point)."""
    stopped = deadline is not None
    lo, hi = kl**2, kh**2
    if s0 is None:
        s0 = np.full(obj.N, obj.beta / obj.alpha)
    if budget is None:
        s, f, g, _, _ = newton_box(obj, W, s0, lo, hi, rtol, sep=sep, deadline=deadline)
        status = "deadline" if stopped and clock.now() >= deadline else "optimal"
        return Relaxation(s, linear_lower_bound(f, g, s, lo, hi), status)
    c, r = budget_secant(kl, kh, budget)
    if r < c @ lo - 1e-12 * max(1.0, abs(r)):
        return Relaxation(np.clip(s0, lo, hi), math.inf, "infeasible")
    s, f, g, Hf, free = newton_box(obj, W, s0, lo, hi, rtol, sep=sep, deadline=deadline)
    viol = c @ s - r
    mu, mu_lo, mu_hi = 0.0, 0.0, math.inf
    for _ in range(60):
        if stopped and clock.now() >= deadline:
            break
        if viol <= 1e-10 * max(1.0, abs(r)):
            if mu == 0.0:
                break
            lb = linear_lower_bound(f, g, s, lo, hi, c, r)
            if viol >= -1e-10 * max(1.0, abs(r)) or f - lb <= 1e-11 * (1 + abs(f)):
                break
        if viol > 0:
            mu_lo = mu
        else:
            mu_hi = mu
        cf = c[free]
        curv = float(cf @ np.linalg.lstsq(Hf, cf, rcond=None)[0]) if cf.size else 0.0
        mu_new = mu + viol / curv if curv > 0 else math.nan
        if not (mu_lo < mu_new < mu_hi):
            if math.isinf(mu_hi):
                mu_new = max(2.0 * mu, mu + abs(g).max() / c.min(), 1e-12)
            else:
                mu_new = 0.5 * (mu_lo + mu_hi)
        mu = mu_new
        s, f, g, Hf, free = newton_box(
            obj, W, s, lo, hi, rtol, lin=mu * c, sep=sep, deadline=deadline
        )
        viol = c @ s - r
    status = "deadline" if stopped and clock.now() >= deadline else "optimal"
    return Relaxation(s, linear_lower_bound(f, g, s, lo, hi, c, r), status)
