r"""The conic (LMI + exponential cone) relaxation of the coupled sensing program.

design.md, section "Coupled sensing: relaxations and their certificate". In information form
``Y_tau = P_tau^{-1}``, with the congruence scaling ``T = Q^{1/2}`` (``Y~ = T Y T``):

.. math::

    \begin{bmatrix} I + D + a_\tau s_\tau T e_k e_k^\top T - \tilde Y_\tau & T^{-1}AT \\
    (T^{-1}AT)^\top & \tilde Y_{\tau-1} + (T^{-1}AT)^\top T^{-1}AT \end{bmatrix} \succeq 0,
    \qquad
    \begin{bmatrix} Z_\tau & G_\tau T \\ (G_\tau T)^\top & \tilde Y_\tau \end{bmatrix}
    \succeq 0,

minimising :math:`\sum_\tau \operatorname{tr} Z_\tau + \alpha s_\tau - \beta\log s_\tau`
(the log by the exponential cone). Built once with cvxpy Parameters (DPP); per node only the
box ``s = lo + width * t``, ``t in [0, 1]^N``, ``Y~_0`` and the budget row change. The conic
value is accurate only to the solver's tolerances, so the certified bound is a convexity
certificate at the returned point (see :mod:`~.program`).
"""

from __future__ import annotations

import math
import time
import warnings
from typing import NamedTuple

import numpy as np

from ...model import NX
from .information import CovarianceObjective

__all__ = ["ConicRelaxation", "ConicResult"]


class ConicResult(NamedTuple):
    """``s`` (N,) or None, the conic ``value`` (uncertified), cvxpy ``status``, wall time
    (a named tuple)."""

    s: np.ndarray | None
    value: float
    status: str
    solve_time_s: float


class ConicRelaxation:
    """The LMI program above for one :class:`CovarianceObjective` and factors ``G_tau``."""

    def __init__(
        self,
        obj: CovarianceObjective,
        factors: np.ndarray,
        budget: float | None,
        settings: dict,
    ):
        import cvxpy as cp  # lazy: only relaxation = "clarabel" builds a cvxpy program

        self.obj, self.budget, self.settings = obj, budget, settings
        N, A = obj.N, obj.A
        lam, V = np.linalg.eigh(obj.Q)
        T = (V * np.sqrt(lam)) @ V.T  # T = Q^{1/2}: Y~ = T Y T, so that Q^{-1} -> I
        self.T = T
        Qi = np.eye(NX)
        QiA = np.linalg.solve(T, A @ T)  # T Q^-1 A T = T^-1 A T
        AQA = QiA.T @ QiA
        AQA = 0.5 * (AQA + AQA.T)
        Ek = np.outer(T[:, obj.ik], T[:, obj.ik])  # T e_k e_k' T
        Dunit = T @ obj.D_unit @ T  # T e_j e_j' T, scaled by 1 / sigma_f2_tau per step
        Y0 = cp.Parameter((NX, NX), PSD=True, name="Y0")
        lo = cp.Parameter(N, nonneg=True, name="s_lo")
        width = cp.Parameter(N, nonneg=True, name="s_width")
        # a_tau s_tau = a_tau lo_tau + (a_tau width_tau) t_tau: products of parameters are
        # not DPP, so the channel enters as the scaled box (design.md, "Channel models")
        alo = cp.Parameter(N, nonneg=True, name="a_s_lo")
        awidth = cp.Parameter(N, nonneg=True, name="a_s_width")
        dinv = cp.Parameter(N, nonneg=True, name="inv_fixed_variance")
        cst = cp.Parameter(name="const")
        t = cp.Variable(N, name="t")
        s = lo + cp.multiply(width, t)
        a_s = alo + cp.multiply(awidth, t)
        Ys = [cp.Variable((NX, NX), symmetric=True, name=f"Y{i + 1}") for i in range(N)]
        Zs = [cp.Variable((2, 2), symmetric=True, name=f"Z{i + 1}") for i in range(N)]
        cons = [t >= 0, t <= 1]
        prev = Y0
        for i in range(N):
            top = Qi + dinv[i] * Dunit + a_s[i] * Ek - Ys[i]
            lmi = cp.bmat([[top, QiA], [QiA.T, prev + AQA]])
            cons.append(0.5 * (lmi + lmi.T) >> 0)
            G = factors[i] @ T  # G Y^-1 G' = (G T) Y~^-1 (G T)'
            epi = cp.bmat([[Zs[i], G], [G.T, Ys[i]]])
            cons.append(0.5 * (epi + epi.T) >> 0)
            prev = Ys[i]
        params = {"Y0": Y0, "lo": lo, "width": width, "alo": alo, "awidth": awidth}
        params.update(dinv=dinv, const=cst)
        if budget is not None:
            cw = cp.Parameter(N, nonneg=True, name="k_width")
            rhs = cp.Parameter(name="budget_rhs")
            cons.append(cw @ t <= rhs)
            params.update(cw=cw, rhs=rhs)
        cost = (
            sum(cp.trace(Z) for Z in Zs)
            + obj.alpha * cp.sum(s)
            - obj.beta * cp.sum(cp.log(s))
            + cst
        )
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self._params, self._t = params, t

    def solve(self, W, kl, kh) -> ConicResult:
        """Solve on the node ``k in [kl, kh]`` from the covariance ``W`` (4, 4)."""
        import cvxpy as cp  # lazy: only relaxation = "clarabel" builds a cvxpy program

        prob, p, T = self.problem, self._params, self.T
        Y0 = T @ np.linalg.solve(W, T)
        p["Y0"].value = 0.5 * (Y0 + Y0.T)
        obj, N = self.obj, self.obj.N
        a = np.broadcast_to(np.asarray(obj.a, float), (N,))
        p["lo"].value = kl**2
        p["width"].value = kh**2 - kl**2
        p["alo"].value = a * kl**2
        p["awidth"].value = a * (kh**2 - kl**2)
        p["dinv"].value = 1.0 / np.broadcast_to(np.asarray(obj.sigma_f2, float), (N,))
        p["const"].value = float(np.sum(obj.const) if np.ndim(obj.const) else N * obj.const)
        if self.budget is not None:
            p["cw"].value = kh - kl
            p["rhs"].value = self.budget - float(kl.sum())
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # an inaccurate status is handled by the caller
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                prob.solve(solver=cp.CLARABEL, **self.settings)
            status = str(prob.status)
        except cp.SolverError:
            status = "solver_error"
        dt = time.perf_counter() - t0
        if status not in ("optimal", "optimal_inaccurate") or self._t.value is None:
            return ConicResult(None, math.nan, status, dt)
        t = np.clip(self._t.value, 0.0, 1.0)
        s = kl**2 + (kh**2 - kl**2) * t
        return ConicResult(s, float(prob.value), status, dt)
