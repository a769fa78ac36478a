r"""The integer envelope of the sensing cost: a bound that sees that ``k`` is an integer.

design.md, section "Branch and bound: the integer envelope". Split the objective of the
coupled program as :math:`f(s) = c(s) + \sum_\tau J_\tau(s_\tau)`, with ``c`` the convex
covariance part (and the epistemic term, if any) and
:math:`J_\tau(s) = \alpha s - \beta \log s + \text{const}_\tau` the separable sensing part.
For any point ``s`` and every integer schedule ``k`` in the box ``[k_l, k_h]``, convexity of
``c`` gives :math:`c(k^2) \ge c(s) + \nabla c(s)^\top (k^2 - s)`, hence

.. math::

    \min_{k \in [k_l, k_h] \cap \mathbb{Z}^N} f(k^2) \;\ge\; B(s) = c(s) - \nabla c(s)^\top s
    + \sum_\tau \min_{k_\tau \in \{k_{l,\tau}, \dots, k_{h,\tau}\}}
      \big(\nabla c(s)_\tau k_\tau^2 + J_\tau(k_\tau^2)\big),

a separable minimisation over the integers of each slot, done by enumeration (at most ``K``
values). ``B(s)`` holds at any ``s`` and is never below the box certificate of the continuous
relaxation at the same point (``J`` is convex, so its integer minimum is above its
linearisation's). Maximised over ``s`` it equals the minimum of ``c`` plus the convex
envelope of the integer points of each ``J_tau`` (their piecewise-linear interpolation in
``s``): the tightest relaxation that keeps ``c`` and treats the slots separably.

:func:`envelope_bound` returns the best ``B`` over a few points: the relaxation's point, the
integer minimisers' squares ``(k^*)^2`` in turn (a fixed point of that map satisfies the
envelope's optimality conditions, so there ``B = f((k^*)^2)``: the node is solved), and, if
those alternate, the minimum of ``c`` plus the chords over the one-step intervals between the
last two (projected Newton with chords, :func:`~.newton.newton_box`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ...core import clock
from .information import CovarianceObjective
from .newton import newton_box

__all__ = ["EnvelopeBound", "integer_bound", "envelope_bound"]


class EnvelopeBound(NamedTuple):
    """``bound``: the best ``B`` found; ``s`` (N,): the point to branch on (see
    :func:`envelope_bound`); ``found``: how that point was found, ``"fixed-point"`` (``s``
    is the square of an integer schedule at which ``B = f``: the node is solved),
    ``"chords"`` (the minimum of ``c`` plus the chords between alternating minimisers),
    ``"cutoff"`` (the bound reached the caller's cutoff there) or ``"start"`` (none of
    these: ``s`` is the start)."""

    bound: float
    s: np.ndarray
    found: str


def integer_bound(obj: CovarianceObjective, W, s, kl, kh):
    r"""``B(s)`` (module docstring) and the slot-wise integer minimisers ``k^*`` (N,).

    Parameters
    ----------
    obj : CovarianceObjective
    W : ndarray, shape (4, 4)
    s : ndarray, shape (N,)
        Any point with ``s > 0``.
    kl, kh : ndarray, shape (N,)
        Integer bounds of the node (floats holding integers), ``1 <= kl <= kh``.
    """
    f, g = obj.fg(W, s[None, :])
    gc = g[0] - (obj.alpha - obj.beta / s)  # grad c = grad f - J'(s)
    c = float(f[0]) - float(obj.J(s[None, :])[0].sum())
    ks = np.arange(1.0, float(kh.max()) + 1.0)[:, None]  # (K, 1)
    vals = gc[None, :] * ks**2 + obj.J(np.broadcast_to(ks**2, (ks.size, obj.N)))
    vals = np.where((ks >= kl[None, :]) & (ks <= kh[None, :]), vals, np.inf)
    j = np.argmin(vals, axis=0)
    kstar = np.clip(ks[j, 0], kl, kh)  # in the node even where a NaN took the argmin
    return c - float(gc @ s) + float(vals[j, np.arange(obj.N)].sum()), kstar


def envelope_bound(
    obj: CovarianceObjective,
    W,
    s,
    kl,
    kh,
    rtol: float,
    iters: int = 4,
    deadline=None,
    cutoff: float = math.inf,
) -> EnvelopeBound:
    """The best :func:`integer_bound` over the points the module docstring lists, starting
    at ``s`` (N,) clipped to ``[kl^2, kh^2]``; at most ``iters`` fixed-point steps, none
    after the ``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time). Every value
    returned is a certified lower bound of the node's integer minimum. The point returned
    is the fixed point, else the minimum of ``c`` plus the chords, else ``s``. Once a bound
    reaches ``cutoff`` (a node the search prunes there), it is returned at once (found
    ``"cutoff"``, the point where it was reached)."""
    lo, hi = kl**2, kh**2
    s0 = np.clip(np.asarray(s, dtype=float), lo, hi)
    best, x = -math.inf, s0
    ks: list[np.ndarray] = []  # the integer minimisers, in turn
    for _ in range(iters):
        b, kstar = integer_bound(obj, W, x, kl, kh)
        best = max(best, b)
        if best >= cutoff:
            return EnvelopeBound(best, x, "cutoff")
        if np.array_equal(kstar**2, x):
            return EnvelopeBound(best, x, "fixed-point")  # B = f(x) here
        ks.append(kstar)
        x = kstar**2
        if len(ks) >= 3 and np.array_equal(ks[-1], ks[-3]):
            break  # a 2-cycle: it would only repeat
        if clock.passed(deadline):
            return EnvelopeBound(best, s0, "start")
    if len(ks) < 2:
        return EnvelopeBound(best, s0, "start")
    # the minimisers alternate: the envelope's minimum lies between the last two; on those
    # one-step intervals the envelope is the chord, and c + chords is smooth there
    plo, phi = np.minimum(ks[-1], ks[-2]), np.maximum(ks[-1], ks[-2])
    if np.any(phi - plo > 1):
        return EnvelopeBound(best, s0, "start")
    sp = newton_box(obj, W, x, plo**2, phi**2, rtol, sep=obj.chords(plo, phi), deadline=deadline)[0]
    best = max(best, integer_bound(obj, W, sp, kl, kh)[0])
    return EnvelopeBound(best, sp, "chords")
