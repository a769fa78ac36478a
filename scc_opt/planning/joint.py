r"""The ``joint`` planner: the trajectory chosen for the sensing quality it will meet.

design.md, section "Joint planning (SCP)". With ``s = k^2``, the planned means
``mu_tau(U) = Phi_tau m + G_tau U`` and the information coefficients ``a_tau = a(mu_tau(U))``,
the plan minimises, in the units of the reported cost ``J = J_c + J_s``,

.. math::

    F(U, s) = 2 J_{ce}(U) + \sum_{\tau=1}^N \Big[ \operatorname{tr}(\Gamma_\tau
        P_\tau(s, a(\mu(U)))) + \alpha s_\tau - \beta\log(a(\mu_\tau(U))\, s_\tau)
        + \beta\log\sigma_\theta^2 \Big],

``J_ce(U) = sum_tau 1/2 |mu_tau - x_des|^2_{Q_tau} + 1/2 u' R_goal u`` (the
certainty-equivalent / risk-ambiguity QP's objective, doubled to the units of ``J``),
``P_tau`` the Kalman posterior covariances with ``R(s_tau, a_tau)^{-1} = diag(a_tau s_tau,
1/sigma_theta^2)`` and ``Gamma_tau`` the LQG weights of the coupled program
(:class:`~scc_opt.planning.sensing.information.CovarianceObjective`). ``F`` is convex in ``s``
for fixed ``U`` and not convex in ``U`` (through ``a(mu(U))``).

Sequential convex programming, from ``(U^0, k^0)`` = the risk-ambiguity control plan and the
coupled schedule along its trajectory:

1. control block: with ``s`` fixed, ``f(s, a)`` is linearised in ``U`` around ``U^j``,
   ``c = sum_tau G_tau' (df/da_tau) grad a(mu_tau)`` with
   ``df/da_tau = (s_tau / a_tau)(df/ds_tau - alpha)`` (``P`` depends on ``a_tau s_tau`` only),
   and the QP ``min 2 J_ce(U) + c'U`` s.t. the planner's constraints and the trust region
   ``|U - U^j|_inf <= Delta`` is solved by DAQP; the step is accepted only if the exact
   ``F`` decreases (else ``Delta`` shrinks by 4, at most :data:`MAX_SHRINKS` times);
   ``Delta`` doubles after a step that reached the region's edge with a ratio of actual to
   predicted decrease above 3/4;
   With ``scp_model = "gauss-newton"`` the model also carries the curvature of ``f``
   through ``a``: ``P`` depends on ``a_tau s_tau`` only, so ``d^2 f/da^2 = diag(s/a) H_s
   diag(s/a)`` with ``H_s`` the Hessian of ``f`` in ``s`` (PSD: ``f`` is convex in
   ``s``), and with ``B = diag(s/a) D G`` (``D`` the rows ``grad a(mu_tau)'``) the QP's
   Hessian gains ``M = B' H_s B`` (PSD, so the QP stays convex); the dropped term
   ``sum_tau (df/da_tau) G_tau' nabla^2 a(mu_tau) G_tau`` is what Gauss-Newton leaves out.
   With ``scp_model = "newton"`` that term is kept too (``nabla^2 a`` by central
   differences of ``grad a``, which is continuous: the map's spline is bicubic) and the
   QP's Hessian ``2 H_ce + M_GN + sum_tau ...`` is projected onto the PSD cone (its
   eigenvalues clipped at ``1e-10`` of the largest), so the QP stays convex. The trust
   region and the acceptance test are unchanged, so the objective still never increases;
2. sensing block: the coupled program along ``mu(U^{j+1})`` (integer ``k``, the planner's
   ``integer`` mode), accepted only if the exact ``F`` decreases; skipped when the control
   block kept ``U`` (``k`` is then already the program's answer there).

With a constant channel ``a`` does not depend on ``U``, the blocks share no variable and
the start is the answer (no iteration; ``scp_status = "constant_channel"``).

The exact ``F`` is the Kalman/Riccati recursion (:meth:`CovarianceObjective.forward` with
``a_tau = a(mu_tau(U))``) plus ``2 J_ce``, so the recorded objective never increases. It
stops when an iteration lowers ``F`` by less than ``scp_tol * max(1, |F|)`` or after
``scp_max_iter`` iterations. ``Plan.info``: ``scp_iterations``, ``scp_objective`` (``F``
after each iteration, the start first), ``scp_status`` (``"converged"``, ``"max_iter"``,
``"skipped:<status>"`` when the start is a fallback, ``"fallback:<reason>"``).

``Plan.objective`` is the exact ``F`` at the plan (the control program's objective when the
SCP was skipped or failed). Fallback: a start whose control or sensing status is not optimal
is returned as it is (the coupled planner's answer, ``scp_status = "skipped:..."``); an
iterate that is not finite, whose ``k`` leaves ``[k_min, k_max]`` or whose objective is not
finite is never accepted, so
the plan is the last accepted iterate (at worst the start) and ``u`` is always finite.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import daqp
import numpy as np

from ..core import clock
from ..core.errors import ConfigError
from ..core.validation import as_bool, as_int, as_positive
from ..inference import Belief, clamp_to_grid, information_gain_grad
from ..model.channel import polar_to_xy
from .base import Plan, PlannerOptions
from .control.options import ControlOptions
from .control.prediction import planned_means
from .control.risk_ambiguity import RiskAmbiguityLoop
from .qp_planner import QPPlanner
from .registry import register
from .sensing.options import SensingOptions, resolve_k_bounds
from .sensing.rules import make_rule

__all__ = ["JointOptions", "JointPlanner", "SCPResult", "MAX_SHRINKS", "SCP_MODELS"]

#: Trust-region reductions tried per control block before the block gives up.
MAX_SHRINKS = 4
#: The state entries the channel reads, ``(rho, psi)``.
NX_POS = 2
#: The control block's models of ``f`` in ``U`` (``scp_model``).
SCP_MODELS = ("linear", "gauss-newton", "newton")


@dataclass(frozen=True)
class JointOptions(ControlOptions, SensingOptions, PlannerOptions):
    """Options of the ``joint`` planner: :class:`ControlOptions` (``objective`` must be
    ``"risk-ambiguity"``), :class:`SensingOptions` (``sensing`` must be ``"joint"``; the
    coupled-only options configure the sensing block), and

    scp_tol : float, default 1e-6
        Stop when an iteration lowers ``F`` by less than ``scp_tol * max(1, |F|)``.
    scp_max_iter : int, default 20
        Largest number of SCP iterations (0: the start alone).
    trust_region : float, default 1.0
        Initial half-width ``Delta`` of the box trust region on ``U`` [input units].
    scp_model : {"linear", "gauss-newton", "newton"}, default "linear"
        The control block's model of ``f`` in ``U``: its linearisation, that plus the
        Gauss-Newton curvature ``B' H_s B``, or plus the full second-order term, the model's
        Hessian projected onto the PSD cone (module docstring).
    scp_warm_start : bool, default false
        Also start from the previous plan shifted by one step (its last input and ``k``
        repeated), and keep the start with the lower exact ``F``; and start each sensing
        block's relaxation from the current schedule.
    """

    objective: str = "risk-ambiguity"
    sensing: str = "joint"
    scp_tol: float = 1e-6
    scp_max_iter: int = 20
    trust_region: float = 1.0
    scp_model: str = "linear"
    scp_warm_start: bool = False

    def __post_init__(self):
        ControlOptions.__post_init__(self)
        SensingOptions.__post_init__(self)
        if self.objective != "risk-ambiguity":
            raise ConfigError(
                "the joint planner plans the risk-ambiguity objective; expected"
                f" 'risk-ambiguity', got {self.objective!r}",
                field="objective",
            )
        if self.sensing != "joint":
            raise ConfigError(f"expected 'joint', got {self.sensing!r}", field="sensing")
        if self.channel_aware is False:
            raise ConfigError(
                "the joint planner always plans along the trajectory (use type = 'efe' with"
                " sensing = 'coupled' for the blind baseline)",
                field="channel_aware",
            )
        s = object.__setattr__
        s(self, "scp_tol", as_positive("scp_tol", self.scp_tol, allow_zero=True))
        s(self, "scp_max_iter", as_int("scp_max_iter", self.scp_max_iter, minimum=0, maximum=1000))
        tr = as_positive("trust_region", self.trust_region)
        if tr > 1e6:
            raise ConfigError(f"expected at most 1e6, got {tr:g}", field="trust_region")
        s(self, "trust_region", tr)
        s(self, "scp_warm_start", as_bool("scp_warm_start", self.scp_warm_start))
        if self.scp_model not in SCP_MODELS:
            raise ConfigError(
                f"expected one of {', '.join(SCP_MODELS)}, got {self.scp_model!r}",
                field="scp_model",
            )


@dataclass(frozen=True, eq=False)
class SCPResult:
    """The SCP's answer: ``U`` (N, 2), ``k`` (N,) int, ``objective`` (the exact ``F``),
    ``history`` (``F`` after each iteration, the start first), ``iterations``,
    ``status`` (``"converged"`` or ``"max_iter"``), ``sensing_objective`` (the ``f`` part
    at the answer), ``qp_solves``, ``sensing_solves`` and ``decision`` (the sensing block's
    last accepted :class:`~scc_opt.planning.sensing.rules.SensingDecision`, None if the
    start's schedule was kept)."""

    U: np.ndarray
    k: np.ndarray
    objective: float
    history: tuple
    iterations: int
    status: str
    sensing_objective: float
    qp_solves: int
    sensing_solves: int
    decision: object = None


@register
class JointPlanner(QPPlanner):
    """Trajectory and sensing schedule planned together by SCP (module docstring)."""

    type_name = "joint"
    Options = JointOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        o = self.options
        if scenario.sensing.aoa_scales_with_snr and scenario.sensing.varying:
            raise ConfigError(
                "the joint planner linearises the ranging information a(x) only; an angle"
                " variance that scales with the SNR is not supported",
                field="aoa_scales_with_snr",
            )
        self.k_max = resolve_k_bounds(scenario, o.k_min, o.k_max, o.budget, o.horizon)
        self.control = RiskAmbiguityLoop(scenario, o.control_options())
        # the rule is handed the plan's deadline at every call (it bounds the SCP too)
        sopts = dataclasses.replace(o.sensing_options(), sensing="coupled", deadline_ms=None)
        self.rule = make_rule(scenario, sopts, o.horizon, self.k_max, self.control.problem.Qs[-1])
        self.program = self.rule.program
        self.cq = self.control.exact.cq  # the certainty-equivalent condensed QP
        self._daqp = daqp
        sens = scenario.sensing
        self._grad_scale = sens.nominal_info_coeff / sens.snr  # grad a = a0 grad gamma / gamma0
        self._prev = None  # the last plan's (U, k), for scp_warm_start
        self._memo_store = {}  # channel evaluations within one plan (_memo)

    # ------------------------------------------------------------------ exact objective
    def _memo(self, kind, key_arrays, compute):
        """``compute()``, remembered within a plan: the SCP evaluates the channel at the same
        ``U`` in its objective, its sensing block and the next control block (keys: the
        arrays' bytes and the scenario, whose map a learning base station replaces between
        plans; cleared at every plan). Callers do not modify what it returns."""
        key = (kind, id(self.scenario)) + tuple(np.asarray(x).tobytes() for x in key_arrays)
        hit = self._memo_store.get(key)
        if hit is None:
            hit = self._memo_store[key] = compute()
        return hit

    def _channel(self, m, U):
        def compute():
            mu = planned_means(self.control.problem.maps, m, U)
            return mu, np.asarray(self.scenario.sensing.info_coeff(mu), dtype=float)

        return self._memo("channel", (m, U), compute)

    def _snr_grad(self, mu):
        return self._memo("snr_grad", (mu,), lambda: self.scenario.sensing.snr_grad(mu))

    def _channel_model(self, a):
        """The sensing objective with the channel ``a`` (N,), without the epistemic term
        (what ``with_channel`` copies is the same for every model of the plan but that
        term, so it is remembered per ``a``)."""
        return self._memo(
            "model", (a,), lambda: self.program.objective_model.with_channel(a).with_epistemic(None)
        )

    def _model(self, mu, a):
        """The sensing objective along ``mu`` (N, 4): ``a(mu)`` and, if epistemic, the
        information gain about the map at ``mu``'s positions (design.md, "Channel-map
        learning")."""
        return self._channel_model(a).with_epistemic(self.rule.map_information(mu))

    def exact_objective(self, m, W, data, U, k) -> tuple[float, float]:
        """``(F, f)``: the exact joint objective at ``U`` (N, 2), ``k`` (N,) and its sensing
        part ``f`` (the recursion along ``a(mu(U))``, minus ``2 w I`` when epistemic);
        ``data`` the step's condensed CE QP."""
        mu, a = self._channel(m, U)
        s = np.asarray(k, dtype=float) ** 2
        f = float(self._model(mu, a).forward(W, s[None, :])[0][0])
        return 2.0 * self.cq.objective(data, U) + f, f

    def _epistemic_grad(self, mu, k) -> np.ndarray | None:
        r"""``d(-2 w I)/d mu_tau`` (N, 4) through the positions ``p = (rho cos psi, rho sin
        psi)`` (``dI/dp`` of :func:`~scc_opt.inference.information_gain_grad`, zero across a
        grid edge where the position is clamped), or None when not epistemic."""
        b = self.rule.map_belief
        if b is None or not np.all(np.isfinite(mu)):
            return None
        X, Y = polar_to_xy(mu)
        xy = np.column_stack([X, Y])
        xyc = clamp_to_grid(b, xy)
        sd = self.scenario.sensing.snr_reading_std_db
        _, dp, _ = information_gain_grad(b, xyc, np.asarray(k, dtype=float), sd)
        dp = np.where(xyc == xy, dp, 0.0)
        c, sn = np.cos(mu[:, 1]), np.sin(mu[:, 1])
        out = np.zeros_like(mu)
        out[:, 0] = dp[:, 0] * c + dp[:, 1] * sn  # dX/drho = cos psi, dY/drho = sin psi
        out[:, 1] = mu[:, 0] * (-dp[:, 0] * sn + dp[:, 1] * c)  # dX/dpsi, dY/dpsi
        return -2.0 * self.rule.epistemic_weight * out

    def linear_term(self, m, W, U, k) -> np.ndarray:
        r"""``c`` (2N,): the gradient in ``U`` of ``f(s, a(mu(U)))`` at ``U`` (module
        docstring)."""
        mu, a = self._channel(m, U)
        s = np.asarray(k, dtype=float) ** 2
        model = self._channel_model(a)  # the a-part: no epistemic term
        _, g = model.fg(W, s[None, :])
        dfda = s / a * (g[0] - model.alpha)  # (N,)
        grad_a = self._grad_scale * self._snr_grad(mu)  # (N, 4)
        d = dfda[:, None] * grad_a
        epi = self._epistemic_grad(mu, k)
        if epi is not None:
            d = d + epi
        return self.cq.G.T @ d.ravel()

    def _second_order_parts(self, m, W, U, k):
        """``(mu, s, a, dfda, M_GN)`` at ``(U, k)``: one complex-step pass gives ``f``'s
        gradient and Hessian in ``s`` (the ``a``-part of ``f``; module docstring)."""
        mu, a = self._channel(m, U)
        s = np.asarray(k, dtype=float) ** 2
        model = self._channel_model(a)
        N = s.size
        _, g, Hs = model.fgh(W, s, np.arange(N))
        dfda = s / a * (g - model.alpha)  # (N,)
        grad_a = self._grad_scale * self._snr_grad(mu)  # (N, 4)
        Ja = np.einsum("ti,tij->tj", grad_a, self.cq.G.reshape(N, grad_a.shape[1], -1))
        B = (s / a)[:, None] * Ja  # (N, 2N)
        Mc = B.T @ Hs @ B
        return mu, s, a, dfda, 0.5 * (Mc + Mc.T)

    def curvature(self, m, W, U, k) -> np.ndarray:
        r"""``M = B' H_s B`` (2N, 2N), the Gauss-Newton curvature of ``f(s, a(mu(U)))`` in
        ``U`` (module docstring): ``H_s`` the Hessian of the ``a``-part of ``f`` in ``s``
        (complex step), ``B = diag(s/a) D G``. PSD up to rounding (symmetrised)."""
        return self._second_order_parts(m, W, U, k)[-1]

    def second_order(self, m, W, U, k) -> np.ndarray:
        r"""The Hessian of ``f(s, a(mu(U)))`` in ``U`` (2N, 2N) at fixed ``s = k^2``:
        ``M_GN + sum_tau (df/da_tau) G_tau' nabla^2 a(mu_tau) G_tau`` (module docstring;
        ``nabla^2 a`` by central differences of ``grad a`` in ``(rho, psi)``)."""
        mu, s, a, dfda, M_gn = self._second_order_parts(m, W, U, k)
        sens = self.scenario.sensing
        N = s.size
        Ha = np.zeros((N, NX_POS, NX_POS))  # nabla^2 a in (rho, psi): the channel's arguments
        hs, pts = [], []
        for i in range(NX_POS):
            h = 1e-5 * (1.0 + np.abs(mu[:, i]))
            e = np.zeros_like(mu)
            e[:, i] = h
            hs.append(h)
            pts += [mu + e, mu - e]
        # one call for the 2 NX_POS shifted trajectories (pointwise: the same values)
        grads = sens.snr_grad(np.concatenate(pts))[:, :NX_POS].reshape(2 * NX_POS, N, NX_POS)
        for i, h in enumerate(hs):
            gp, gm = grads[2 * i], grads[2 * i + 1]
            Ha[:, :, i] = self._grad_scale * (gp - gm) / (2.0 * h[:, None])
        Ha = 0.5 * (Ha + Ha.transpose(0, 2, 1))
        G = self.cq.G.reshape(N, -1, self.cq.G.shape[1])[:, :NX_POS, :]  # (N, 2, 2N)
        T = np.einsum("t,tai,tab,tbj->ij", dfda, G, Ha, G)
        return M_gn + 0.5 * (T + T.T)

    def newton_curvature(self, m, W, U, k, H2) -> np.ndarray | None:
        r"""The ``scp_model = "newton"`` curvature: ``Mc`` (2N, 2N) with ``H2 + Mc`` the PSD
        projection of ``H2 +`` :meth:`second_order` (``H2 = 2 H_ce``; eigenvalues clipped
        at ``1e-8`` of the largest, so that the QP's condition number is at most ``1e8``:
        at ``1e-10`` DAQP's solutions exceeded the corridor rows by up to ``4e-5``), or None
        if that is not finite or not positive."""
        P = H2 + self.second_order(m, W, U, k)
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        if not np.all(np.isfinite(w)) or w[-1] <= 0:
            return None
        Pp = (V * np.maximum(w, 1e-8 * w[-1])) @ V.T
        return 0.5 * (Pp + Pp.T) - H2

    def _better_start(self, m, W, data, U, k):
        """``(U0, k0, fresh)``: the coupled start ``(U, k)`` or, if it is feasible and its
        exact ``F`` lower, the previous plan shifted (``fresh`` False: its ``k`` is not the
        sensing block's answer there)."""
        cand = self._shifted_start()
        if cand is None:
            return U, k, True
        Uc, kc = cand
        if data.b.size and (data.A @ Uc.ravel() - data.b).max() > 1e-9:
            return U, k, True
        Fc, _ = self.exact_objective(m, W, data, Uc, kc)
        F0, _ = self.exact_objective(m, W, data, U, k)
        if math.isfinite(Fc) and Fc < F0:
            return Uc, kc, False
        return U, k, True

    def reset(self, rng=None):
        super().reset(rng)
        self._prev = None
        self._memo_store = {}

    def _shifted_start(self):
        """The previous plan shifted by one step, ``(U, k)``, or None (the first step, a
        shape or range that does not fit)."""
        prev = self._prev
        if prev is None:
            return None
        U, k = prev
        U = np.vstack([U[1:], U[-1:]])
        k = np.concatenate([k[1:], k[-1:]])
        if not (np.all(np.isfinite(U)) and self._in_range(k)):
            return None
        return U, k.astype(int)

    # ------------------------------------------------------------------ blocks
    def _qp(self, data, c, U0, delta, Mc=None):
        """DAQP on ``min U'HU + (2f + c)'U + 1/2 (U - U0)'Mc(U - U0)`` s.t. ``A U <= b``,
        ``|U - U0|_inf <= delta`` (``Mc`` the second-order curvature, or None: linear)."""
        u0 = U0.ravel()
        n, mrows = u0.size, data.b.size
        A = data.A if mrows else np.zeros((0, n))
        bu = np.concatenate([u0 + delta, data.b])
        bl = np.concatenate([u0 - delta, np.full(mrows, -1e30)])
        sense = np.zeros(n + mrows, dtype=np.int32)
        P, q = 2.0 * data.H, 2.0 * data.f + c
        if Mc is not None:
            P, q = P + Mc, q - Mc @ u0
        # the control backend's primal tolerance (DAQP's default, 1e-6, let the rows be
        # exceeded by up to 9e-7)
        x, _, flag, _ = self._daqp.solve(P, q, A, bu, bl, sense, primal_tol=1e-11)
        if int(flag) not in (1, 2):
            return None
        x = np.asarray(x, dtype=float)
        return x.reshape(U0.shape) if np.all(np.isfinite(x)) else None

    def _decide(self, W, mean, deadline):
        """The rule's decision, with the plan's deadline if it has one."""
        if deadline is None:
            return self.rule.decide(W, mean)
        return self.rule.decide(W, mean, deadline=deadline)

    def _in_range(self, k) -> bool:
        k = np.asarray(k)
        return bool(k.min() >= self.options.k_min and k.max() <= self.k_max)

    def scp(
        self, m, W, data, U0, k0, fresh: bool = False, max_iter=None, deadline=None
    ) -> SCPResult:
        """Run the SCP of the module docstring from ``(U0, k0)``; ``data`` the step's
        condensed CE QP (constraints included); ``fresh`` if ``k0`` is the sensing block's
        answer at ``U0`` already (its first solve is then skipped); ``max_iter`` default
        ``scp_max_iter``. ``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time),
        checked before every iteration, every trust-region shrink and the sensing block, and
        passed to the sensing block, stops the SCP at the last accepted iterate (status
        ``"deadline"``)."""
        o = self.options
        U, k = np.array(U0, dtype=float), np.asarray(k0, dtype=int).copy()
        F, f = self.exact_objective(m, W, data, U, k)
        hist = [F]
        delta = o.trust_region
        status, nqp, nsens, accepted = "max_iter", 0, 0, None
        for _ in range(o.scp_max_iter if max_iter is None else max_iter):
            if clock.passed(deadline):
                status = "deadline"
                break
            F_start = F
            # control block
            c = self.linear_term(m, W, U, k)
            Mc = None
            if o.scp_model != "linear" and np.all(np.isfinite(c)):
                if o.scp_model == "newton":
                    Mc = self.newton_curvature(m, W, U, k, 2.0 * data.H)
                else:
                    Mc = self.curvature(m, W, U, k)
                if Mc is not None and not np.all(np.isfinite(Mc)):
                    Mc = None  # the linear model, as without the option
            late = False
            if np.all(np.isfinite(c)):
                u = U.ravel()
                model0 = u @ data.H @ u + (2.0 * data.f + c) @ u
                for shrink in range(MAX_SHRINKS + 1):
                    if shrink and clock.passed(deadline):
                        late = True  # no time for a smaller trust region: U stays
                        break
                    Uc = self._qp(data, c, U, delta, Mc)
                    nqp += 1
                    if Uc is None:
                        delta *= 0.25
                        continue
                    uc = Uc.ravel()
                    pred = model0 - (uc @ data.H @ uc + (2.0 * data.f + c) @ uc)
                    if Mc is not None:
                        du = uc - u
                        pred -= 0.5 * du @ Mc @ du
                    Fc, fc = self.exact_objective(m, W, data, Uc, k)
                    if math.isfinite(Fc) and Fc < F:
                        edge = np.abs(uc - u).max() >= 0.999 * delta
                        if edge and pred > 0 and (F - Fc) >= 0.75 * pred:
                            delta *= 2.0
                        U, F, f = Uc, Fc, fc
                        fresh = False
                        break
                    delta *= 0.25
            # sensing block (skipped while k is already the program's answer at this U)
            if late or (not fresh and clock.passed(deadline)):
                hist.append(F)  # the control block's iterate, k kept: a valid one
                status = "deadline"
                break
            if not fresh:
                mu, _ = self._channel(m, U)
                if o.scp_warm_start:  # the relaxation starts from the current schedule
                    self.program.root_start = np.asarray(k, dtype=float) ** 2
                dec = self._decide(W, mu, deadline)
                nsens += 1
                fresh = True
                if not dec.status.startswith("fallback") and self._in_range(dec.k):
                    Fk, fk = self.exact_objective(m, W, data, U, dec.k)
                    if math.isfinite(Fk) and Fk < F:
                        k, F, f = np.asarray(dec.k, dtype=int).copy(), Fk, fk
                        accepted = dec
                elif dec.status == "fallback:deadline":  # the block could not run
                    hist.append(F)
                    status = "deadline"
                    break
            hist.append(F)
            if F_start - F <= o.scp_tol * max(1.0, abs(F)):
                status = "converged"
                break
        return SCPResult(U, k, F, tuple(hist), len(hist) - 1, status, f, nqp, nsens, accepted)

    # ------------------------------------------------------------------ plan
    def plan(self, belief: Belief, step: int) -> Plan:
        step = self.check_inputs(belief, step)
        o = self.options
        t0 = time.perf_counter()
        self._memo_store = {}
        deadline = self.budget.start()  # deadline_ms less the reserve for what follows
        m, W = belief.mean, belief.cov
        u_prev = self.control.u_prev.copy()
        res = self.control.solve(belief, step)
        with np.errstate(all="ignore"):
            dec = self._decide(W, res.mean, deadline)
        status = res.status
        if status == "optimal" and dec.status != "optimal":
            status = f"sensing:{dec.status}"
        info = {"planned_mean": res.mean, "control_note": res.note, **dec.info}
        U, k, objective = res.U, dec.k, res.objective
        if status != "optimal":
            info.update(scp_iterations=0, scp_objective=[], scp_status=f"skipped:{status}")
        else:
            xd = self.control.desired.window(step)
            try:
                with np.errstate(all="ignore"):
                    data = self.cq.fill(m, W, xd, u_prev)
                    # a constant channel: the blocks share no variable, the start is the answer
                    iters = o.scp_max_iter if self.scenario.sensing.varying else 0
                    U0, k0, fresh = U, k, True
                    if o.scp_warm_start and iters:
                        U0, k0, fresh = self._better_start(m, W, data, U, k)
                        info["scp_start"] = "shifted" if U0 is not U else "coupled"
                    r = self.scp(m, W, data, U0, k0, fresh=fresh, max_iter=iters, deadline=deadline)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError, ConfigError) as exc:
                info.update(
                    scp_iterations=0,
                    scp_objective=[],
                    scp_status=f"fallback:{type(exc).__name__}",
                )
            else:
                if math.isfinite(r.objective) and np.all(np.isfinite(r.U)):
                    U, k, objective = r.U, r.k, r.objective
                    info["planned_mean"] = planned_means(self.control.problem.maps, m, U)
                    info["sensing_objective"] = r.sensing_objective
                    scp_status = r.status if self.scenario.sensing.varying else "constant_channel"
                    if r.decision is not None:
                        dec = r.decision
                    # the best iterate so far, not the SCP's end (or a search stopped inside)
                    if r.status == "deadline" or dec.status == "deadline":
                        status = "deadline"
                else:
                    scp_status = "fallback:nonfinite"
                info.update(
                    scp_iterations=r.iterations,
                    scp_objective=list(r.history),
                    scp_status=scp_status,
                    scp_qp_solves=r.qp_solves,
                    scp_sensing_solves=r.sensing_solves,
                )
        self.control.u_prev = np.asarray(U[0], dtype=float).copy()
        self._prev = (np.array(U, dtype=float), np.asarray(k, dtype=int).copy())
        plan = Plan(
            u=U[0],
            k_next=k[0],
            u_sequence=U,
            k_sequence=np.asarray(k, dtype=int),
            status=status,
            objective=objective,
            solver="scp:daqp+coupled",
            solve_time_s=time.perf_counter() - t0,
            update_time_s=res.solution.update_time_s,
            iterations=int(info["scp_iterations"]),
            bound=dec.bound,
            gap=dec.gap,
            nodes=dec.nodes,
            info=info,
        )
        out = self.checked(plan, step)
        self.budget.finish()
        return out
