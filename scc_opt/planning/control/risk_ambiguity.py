r"""The ``risk-ambiguity`` objective of the N-step control planners (design.md, "Risk +
ambiguity").

The standard expected free energy of a policy with Gaussian preferences
``x_tau ~ N(x_des(tau), Q_tau^-1)`` and control prior ``u ~ N(0, R_goal^-1)`` is risk plus
ambiguity; with the predicted state ``x_tau ~ N(mu_tau, Sigma_tau)`` and the measurement
entropy taken at the planned mean,

.. math::

    G(U) = \sum_{\tau=1}^N \Big[ \tfrac12 (\mu_\tau - x^{des}_\tau)^\top Q_\tau
           (\mu_\tau - x^{des}_\tau) + \tfrac12 \operatorname{tr}(Q_\tau \Sigma_\tau)
           + \tfrac12 \log\det R(k_\tau, \mu_\tau) \Big]
           + \sum_{\tau=0}^{N-1} \tfrac12 u_\tau^\top R_{goal} u_\tau \; + \text{const},

(the ``1/2`` weights of ``certainty_equivalent``; the Gaussian normalisers are dropped),
``mu_tau = Phi_tau m + G_tau U`` and ``Sigma_tau`` the open-loop predicted covariances
``Sigma_1 = A W A' + Q``, ``Sigma_{tau+1} = A Sigma_tau A' + Q`` (constant in ``U``).

``log det R(k, x) = -log(a(x) k^2) + log sigma_theta^2(x)``: ``k`` only moves a constant, and
with a constant channel ``G`` is ``certainty_equivalent`` plus a constant. With a varying
channel the ambiguity depends on ``U`` through ``a(mu(U))`` and is not convex; the control QP
linearises it around the unconstrained certainty-equivalent trajectory ``bar mu``:

.. math::

    \tfrac12\log\det R(k, \mu_\tau) \approx \text{const} + g_\tau^\top \mu_\tau, \qquad
    g_\tau = -\tfrac12 (1 + \chi) \frac{\nabla\gamma(\bar\mu_\tau)}{\gamma(\bar\mu_\tau)},

(``chi = 1`` when the angle variance scales with the SNR, else 0). A linear term in the mean
is a shift of the desired states, ``x_des' = x_des - Q_tau^{-1} g_tau``, so every backend
solves it as the certainty-equivalent QP unchanged. The reported objective is the exact
``G(U)`` at the returned plan, its ambiguity at the goal-prior ``k*``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...core.errors import ConfigError
from ...inference import Belief
from .loop import ControlLoop, ControlResult
from .prediction import planned_means

__all__ = [
    "RiskAmbiguityLoop",
    "predicted_covariances",
    "ambiguity",
    "ambiguity_grad",
]


def predicted_covariances(A, Q, W, N: int) -> np.ndarray:
    """Open-loop ``Sigma_1..Sigma_N`` (N, 4, 4): ``Sigma_{tau+1} = A Sigma_tau A' + Q``,
    ``Sigma_0 = W``."""
    out = np.empty((N,) + np.shape(W))
    S = np.asarray(W, dtype=float)
    for t in range(N):
        S = A @ S @ A.T + Q
        out[t] = S
    return out


def ambiguity(sensing, mean, k) -> float:
    r""":math:`\sum_\tau \tfrac12\log\det R(k_\tau, \mu_\tau)`; ``mean`` (N, 4), ``k`` scalar
    or (N,)."""
    ks = np.broadcast_to(np.asarray(k, dtype=float), (mean.shape[0],))
    return 0.5 * float(np.sum(sensing.log_det_R(ks, mean)))


def ambiguity_grad(sensing, mean) -> np.ndarray:
    r""":math:`\nabla_{\mu_\tau} \tfrac12\log\det R(k, \mu_\tau)` (N, 4) (independent of
    ``k``): ``-1/2 (1 + chi) grad gamma / gamma``."""
    if not sensing.varying:
        return np.zeros(np.shape(mean))
    chi = 1.0 if sensing.aoa_scales_with_snr else 0.0
    g = np.asarray(sensing.snr_at(mean), dtype=float)
    return -0.5 * (1.0 + chi) * sensing.snr_grad(mean) / g[:, None]


class RiskAmbiguityLoop(ControlLoop):
    """:class:`ControlLoop` for ``objective = "risk-ambiguity"`` (module docstring).

    The problem is built as ``certainty_equivalent`` (its ``efe`` flag is false); each step
    shifts the desired states by the linearised ambiguity and reports the exact ``G(U)``.

    Raises
    ------
    ConfigError
        ``rho_corridor`` or ``psi_corridor`` with a varying channel and a backend other
        than DAQP: the corridor is measured from the unshifted desired states, which only
        the condensed (DAQP) data carry apart from the cost's.
    """

    def __init__(self, scenario, copts, backend=None):
        super().__init__(scenario, copts, backend)
        self.scenario = scenario
        self.sensing = scenario.sensing
        self._corridor = any(
            getattr(copts, name) is not None for name in ("rho_corridor", "psi_corridor")
        )
        if self.sensing.varying and self._corridor and self.exact is not self.backend:
            raise ConfigError(
                f"backend = {copts.backend!r} with objective = 'risk-ambiguity', a corridor and"
                " a varying channel; use backend = 'daqp' (the corridor is measured from the"
                " desired states the linearised ambiguity shifts, and only the condensed"
                " data keep the two apart)",
                field="backend",
            )
        self.k_ref = scenario.k_star()
        d = self.problem
        self._Qs = np.stack(d.Qs)  # (N, 4, 4)
        self._Qsi = np.linalg.inv(self._Qs)

    def use_map(self, scenario) -> None:
        """The linearised ambiguity reads the channel: take it from ``scenario`` (the base
        station's current view of a learned map; design.md, "Channel-map learning")."""
        self.scenario = scenario
        self.sensing = scenario.sensing

    def risk_constant(self, W) -> float:
        r""":math:`\sum_\tau \tfrac12\operatorname{tr}(Q_\tau\Sigma_\tau)`."""
        d = self.problem
        Sig = predicted_covariances(d.A, d.Q, W, d.N)
        return 0.5 * float(np.einsum("tij,tji->", self._Qs, Sig))

    def objective_at(self, m, W, xd, U, k=None) -> float:
        """The exact ``G(U)`` (module docstring) at ``U`` (N, 2); ``k`` default ``k*``."""
        d = self.problem
        U = np.asarray(U, dtype=float).reshape(d.N, -1)
        mu = planned_means(d.maps, m, U)
        e = mu - xd
        risk = 0.5 * float(np.einsum("ti,tij,tj->", e, self._Qs, e))
        prior = 0.5 * float(np.einsum("ti,ij,tj->", U, d.Rg, U))
        amb = ambiguity(self.sensing, mu, self.k_ref if k is None else k)
        return risk + self.risk_constant(W) + amb + prior

    def shifted_desired(self, m, W, xd) -> np.ndarray:
        """``x_des - Q_tau^{-1} g_tau`` with ``g`` at the unconstrained CE trajectory."""
        if not self.sensing.varying:
            return xd
        U_ce = self.exact.unconstrained(m, W, xd, self.u_prev)
        mu = planned_means(self.problem.maps, m, U_ce)
        if not np.all(np.isfinite(mu)):
            return xd
        g = ambiguity_grad(self.sensing, mu)
        return xd - np.einsum("tij,tj->ti", self._Qsi, g)

    def solve(self, belief: Belief, step: int, *, silence: bool = True) -> ControlResult:
        """As :meth:`ControlLoop.solve`, on the shifted desired states (module docstring);
        the objective reported is ``G`` at the plan."""
        if not silence:
            return self._solve_ra(belief, step)
        with np.errstate(all="ignore"):
            return self._solve_ra(belief, step)

    def _solve_ra(self, belief: Belief, step: int) -> ControlResult:
        xd = self.desired.window(step)
        m, W = belief.mean, belief.cov
        try:
            xs = self.shifted_desired(m, W, xd)
        except (ValueError, np.linalg.LinAlgError, ArithmeticError):
            xs = xd
        # the corridors stay measured from x_des, not from the shifted states
        rows = xd if (self._corridor and xs is not xd) else None
        res = self._solve(m, W, xs, rows)
        obj = self.objective_at(m, W, xd, res.U) if np.all(np.isfinite(res.U)) else float("nan")
        return dataclasses.replace(res, objective=obj)
