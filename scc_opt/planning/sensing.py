r"""Coupled sensing over an N-step horizon: subcarriers chosen for their effect on control cost.

SPEC 4.2. With ``s = k^2`` the measurement information is linear in ``s``,

.. math::

    R(k)^{-1} = \operatorname{diag}(a s, 1/\sigma_\theta^2), \qquad
    J_s(k) = \alpha s - \beta \log s + \beta(\log\sigma_\theta^2 - \log a),

and the planned measurements at ``t+1..t+N`` produce the posterior covariances
(Kalman covariance recursion, information form)

.. math::

    P_0 = W, \qquad
    Y_\tau = (A P_{\tau-1} A^\top + Q)^{-1} + C^\top R^{-1}(s_\tau) C, \qquad
    P_\tau = Y_\tau^{-1}.

By LQG separation the expected control cost depends on the schedule only through
:math:`\sum_\tau \operatorname{tr}(\Gamma_\tau P_\tau)` with the weights of the backward
Riccati recursion of the planner's stage weights ``Qs, Rs`` and terminal weight ``Qf``:

.. math::

    S_{N+1} = Q_f, \quad
    L_\tau = (R_s + B^\top S_{\tau+1} B)^{-1} B^\top S_{\tau+1} A, \quad
    \Gamma_\tau = L_\tau^\top (B^\top S_{\tau+1} B + R_s) L_\tau = G_\tau^\top G_\tau, \quad
    S_\tau = Q_s + A^\top S_{\tau+1} (A - B L_\tau).

The sensing program is

.. math::

    \min_{k_\tau \in \{k_{min}..k_{max}\}} \; f(s) = \sum_{\tau=1}^N
    \left[\operatorname{tr}(\Gamma_\tau P_\tau(s)) + J_s(\sqrt{s_\tau})\right]
    \quad\text{s.t.}\quad \sum_\tau k_\tau \le b \ \text{(optional budget)},

``f`` is convex in ``s``. Two relaxation backends give certified lower bounds on a box
``s_\tau \in [k_{l,\tau}^2, k_{h,\tau}^2]`` (plus the secant relaxation of the budget):

* ``"riccati"`` -- projected Newton on the exact ``f`` (exact gradient by reverse mode,
  exact Hessian by complex-step differentiation of the gradient), with the budget handled by
  a Newton iteration on its multiplier. The bound is the convexity certificate
  :math:`f(\hat s) + \min_{s \in X} \nabla f(\hat s)^\top (s - \hat s)`, valid for any
  :math:`\hat s` (closed form on a box, a fractional knapsack with the budget).
* ``"clarabel"`` -- the LMI program of SPEC 4.2 solved by Clarabel through cvxpy (DPP, built
  once, congruence-scaled by :math:`Q^{1/2}`); bound = the larger of the certificate above
  at the conic solution and at that solution polished by the Newton iteration (the conic value
  itself is accurate only to the solver's tolerances, so it is not used as a bound; the
  certificate at the raw conic point loses about ``|grad f| x box width`` to the
  interior-point accuracy of ``s``).

On one-step-wide intervals the integer search replaces ``J_s`` by its chord through the two
admissible points (valid and tighter, see ``_chords``); ``integer = "relaxed"`` does not.

Integer schedules come from rounding + local search (``"round"``) or a best-first branch and
bound on the ``k``-intervals (``"exact"``).
"""

from __future__ import annotations

import heapq
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..model import NX, Scenario
from ..validation import as_choice, as_int, as_pd_matrix, as_positive

__all__ = ["SensingResult", "CoupledSensing", "INTEGER_MODES", "BOUND_BACKENDS"]

INTEGER_MODES = ("relaxed", "round", "exact")
BOUND_BACKENDS = ("riccati", "clarabel")

_DEFAULT_CLARABEL = {
    "tol_gap_abs": 1e-9,
    "tol_gap_rel": 1e-9,
    "tol_feas": 1e-9,
    "static_regularization_constant": 1e-10,
}
_CSTEP = 1e-20  # complex-step size (exact to rounding, no cancellation)


@dataclass(frozen=True, eq=False)
class SensingResult:
    """Result of :meth:`CoupledSensing.solve`.

    Attributes
    ----------
    k : ndarray, shape (N,)
        Planned subcarriers for ``t+1..t+N`` (int, or float for ``integer="relaxed"``).
    s : ndarray, shape (N,)
        ``k**2`` (the relaxed ``s`` for ``"relaxed"``).
    objective : float
        ``f(s)`` at the returned schedule (true cost, constants included).
    bound : float
        Certified lower bound on the optimum of the program solved (relaxation bound for
        ``"relaxed"`` and ``"round"``, branch-and-bound bound for ``"exact"``).
    gap : float
        ``objective - bound``.
    status : str
        ``"optimal"``, ``"node_limit"``, ``"time_limit"``, or a relaxation status such as
        ``"infeasible"``.
    nodes : int
        Relaxations solved (root included).
    solve_time_s : float
        Time inside the relaxation solves (Clarabel calls through cvxpy, or the riccati
        Newton solver).
    relaxed_s : ndarray, shape (N,)
        Root relaxation solution.
    fallbacks : int
        Clarabel relaxations that returned a non-optimal status and were replaced by the
        riccati backend.
    """

    k: np.ndarray
    s: np.ndarray
    objective: float
    bound: float
    gap: float
    status: str
    nodes: int
    solve_time_s: float
    relaxed_s: np.ndarray
    fallbacks: int = 0


def _box_certificate(f, g, s, lo, hi, c=None, r=None) -> float:
    r"""Lower bound :math:`f + \min_{x \in X} g^\top (x - s)`.

    ``X = {lo <= x <= hi}`` or, with ``c > 0`` and ``r``, ``X ∩ {c^T x <= r}`` (a fractional
    knapsack, solved exactly by sorting ``g_i / c_i``). Returns ``inf`` if ``X`` is empty.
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


class CoupledSensing:
    r"""The coupled N-step sensing program of SPEC 4.2.

    Parameters
    ----------
    scenario : Scenario
        Model (dynamics ``A, B, C, Q``; sensing ``a``, ``sigma_theta^2``, ``K``; goal
        ``alpha, beta``, default weights ``Q_goal, R_goal``).
    horizon : int
        ``N >= 1``, number of planned measurements (at ``t+1..t+N``).
    k_min, k_max : int
        Admissible subcarriers, ``1 <= k_min <= k_max <= K`` (``k_max`` default ``K``).
    budget : float, optional
        ``sum_tau k_tau <= budget``; must be ``>= N * k_min``.
    integer : {"exact", "round", "relaxed"}
        Integer handling (see module docstring).
    bound : {"riccati", "clarabel"}
        Relaxation backend (``"riccati"`` is the faster; both give the same bound).
    stage_Q, stage_R, terminal_Q : array_like, optional
        Planner weights ``Qs`` (4x4, default ``Q_goal``), ``Rs`` (2x2, default ``R_goal``),
        ``Qf`` (4x4, default ``Qs``).
    node_limit : int
        Maximum relaxations in branch and bound.
    time_limit_s : float
        Wall-clock limit of one :meth:`solve`.
    tol : float
        Optimality tolerance, absolute and relative: a node is pruned (and the search stops)
        when its bound is ``>= incumbent - tol * max(1, |incumbent|)``.
    clarabel_settings : dict, optional
        Clarabel settings passed through cvxpy (default ``tol_gap_abs = tol_gap_rel =
        tol_feas = 1e-9``).

    Attributes
    ----------
    gammas : ndarray, shape (N, 4, 4)
        ``Gamma_1..Gamma_N``.
    gamma_factors : ndarray, shape (N, 2, 4)
        ``G_tau`` with ``Gamma_tau = G_tau^T G_tau``.
    fallbacks : int
        Running count of Clarabel relaxations replaced by the riccati backend.

    Notes
    -----
    The cvxpy problem (attribute :attr:`problem`) is built once: at construction when
    ``bound="clarabel"``, otherwise on first use. Its variables are ``t in [0, 1]^N`` with
    ``s = lo + (hi - lo) t`` (``lo, hi`` Parameters), ``Y_tau`` (4x4) and ``Z_tau`` (2x2);
    the secant budget relaxation on a node ``[k_l, k_h]`` is then
    ``sum_tau k_{l,tau} + (k_{h,tau} - k_{l,tau}) t_tau <= budget``.
    """

    def __init__(
        self,
        scenario: Scenario,
        horizon: int,
        *,
        k_min: int = 1,
        k_max: int | None = None,
        budget: float | None = None,
        integer: str = "exact",
        bound: str = "riccati",
        stage_Q=None,
        stage_R=None,
        terminal_Q=None,
        node_limit: int = 200,
        time_limit_s: float = 5.0,
        tol: float = 1e-7,
        clarabel_settings: dict | None = None,
        chords: bool = True,
    ):
        if not isinstance(scenario, Scenario):
            raise ConfigError(
                f"expected a Scenario, got {type(scenario).__name__}", field="scenario"
            )
        self.scenario = scenario
        K = scenario.sensing.K
        self.N = N = as_int("horizon", horizon, minimum=1)
        self.k_min = as_int("k_min", k_min, minimum=1, maximum=K)
        self.k_max = K if k_max is None else as_int("k_max", k_max, minimum=1, maximum=K)
        if self.k_max < self.k_min:
            raise ConfigError(
                f"expected k_max >= k_min = {self.k_min}, got {self.k_max}", field="k_max"
            )
        if budget is not None:
            budget = as_positive("budget", budget)
            if budget < N * self.k_min:
                raise ConfigError(
                    f"infeasible budget: expected >= horizon * k_min = {N * self.k_min}, "
                    f"got {budget:g}",
                    field="budget",
                )
        self.budget = budget
        self.integer = as_choice("integer", integer, INTEGER_MODES)
        self.bound = as_choice("bound", bound, BOUND_BACKENDS)
        self.node_limit = as_int("node_limit", node_limit, minimum=1)
        self.time_limit_s = as_positive("time_limit_s", time_limit_s)
        self.tol = as_positive("tol", tol, allow_zero=True)
        if clarabel_settings is not None and not isinstance(clarabel_settings, dict):
            raise ConfigError("expected a dict of Clarabel settings", field="clarabel_settings")
        self.clarabel_settings = {**_DEFAULT_CLARABEL, **(clarabel_settings or {})}

        dyn, sen, goal = scenario.dynamics, scenario.sensing, scenario.goal
        self.A = np.array(dyn.A)
        self.B = np.array(dyn.B)
        self.Q = np.array(dyn.Q)
        self.a = float(sen.info_coeff)
        self.sigma_theta2 = float(sen.sigma_theta2)
        self.alpha = float(goal.alpha)
        self.beta = float(goal.beta)
        self.const = self.beta * (math.log(self.sigma_theta2) - math.log(self.a))
        Qs = goal.Q_goal if stage_Q is None else as_pd_matrix("stage_Q", stage_Q, NX)
        Rs = goal.R_goal if stage_R is None else as_pd_matrix("stage_R", stage_R, 2)
        Qf = Qs if terminal_Q is None else as_pd_matrix("terminal_Q", terminal_Q, NX)
        self.stage_Q, self.stage_R, self.terminal_Q = (np.array(m) for m in (Qs, Rs, Qf))
        self.gammas, self.gamma_factors = self._riccati_weights()
        self._Dmeas = np.diag([0.0, 1.0 / self.sigma_theta2, 0.0, 0.0])
        # relative certificate gap at which the riccati backend stops
        self._inner_rtol = max(1e-12, min(1e-9, 1e-2 * self.tol))
        self.fallbacks = 0
        if not isinstance(chords, bool):
            raise ConfigError(f"expected true or false, got {chords!r}", field="chords")
        self.chords = chords
        self._problem = None
        if self.bound == "clarabel":
            self._build_problem()

    # ------------------------------------------------------------------ weights
    def _riccati_weights(self):
        A, B = self.A, self.B
        Rs = self.stage_R
        S = self.terminal_Q.copy()
        gammas = np.empty((self.N, NX, NX))
        factors = np.empty((self.N, 2, NX))
        for tau in range(self.N - 1, -1, -1):
            H = Rs + B.T @ S @ B
            H = 0.5 * (H + H.T)
            L = np.linalg.solve(H, B.T @ S @ A)
            G = np.linalg.cholesky(H).T @ L
            factors[tau] = G
            gammas[tau] = G.T @ G
            S = self.stage_Q + A.T @ S @ (A - B @ L)
            S = 0.5 * (S + S.T)
        return gammas, factors

    # ------------------------------------------------------------------ checks
    def _check_W(self, W) -> np.ndarray:
        try:
            W = np.asarray(W, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError("expected a 4x4 covariance matrix", field="W") from None
        if W.shape != (NX, NX) or not np.all(np.isfinite(W)):
            raise ConfigError(f"expected a finite 4x4 matrix, got shape {W.shape}", field="W")
        W = 0.5 * (W + W.T)
        try:
            np.linalg.cholesky(W)
        except np.linalg.LinAlgError:
            raise ConfigError("expected a positive-definite covariance", field="W") from None
        return W

    def _check_s(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if s.shape != (self.N,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ConfigError(f"expected {self.N} positive numbers, got {s!r}", field="s")
        return s

    def _check_k_bounds(self, k_lo, k_hi):
        K = self.scenario.sensing.K
        kl = np.broadcast_to(np.asarray(self.k_min if k_lo is None else k_lo, float), (self.N,))
        kh = np.broadcast_to(np.asarray(self.k_max if k_hi is None else k_hi, float), (self.N,))
        if not np.all(np.isfinite(kl)) or np.any(kl < 1) or np.any(kl > K):
            raise ConfigError(f"expected values in [1, {K}]", field="k_lo")
        if not np.all(np.isfinite(kh)) or np.any(kh < kl) or np.any(kh > K):
            raise ConfigError(f"expected values in [k_lo, {K}]", field="k_hi")
        return kl.copy(), kh.copy()

    # ------------------------------------------------------------------ exact objective
    def _sep_terms(self, S, sep):
        """Separable sensing part per coordinate, (M, N): ``J(s)``, or on chord coordinates
        the chord of ``J`` through its two integer end points (see :meth:`_chords`)."""
        terms = self.alpha * S - self.beta * np.log(S) + self.const
        if sep is not None:
            mask, slope, icpt = sep
            terms = np.where(mask, icpt + slope * S, terms)
        return terms

    def _chords(self, kl, kh):
        r"""Chords of ``J`` on the coordinates whose interval is one step wide.

        On ``k in {k_l, k_l + 1}`` the chord through ``(k_l^2, J)`` and ``((k_l+1)^2, J)``
        equals ``J`` at both admissible points and is linear, so replacing ``J`` by it keeps a
        valid, convex relaxation while removing ``J``'s curvature (a much tighter bound
        than the continuous ``J``; the relaxed optimum then tends to sit at a vertex).
        Returns ``None`` if no interval is one step wide.
        """
        mask = (kh - kl) == 1
        if not mask.any():
            return None
        lo, hi = kl**2, kh**2
        jl = self.alpha * lo - self.beta * np.log(lo) + self.const
        jh = self.alpha * hi - self.beta * np.log(hi) + self.const
        slope = np.where(mask, (jh - jl) / np.where(mask, hi - lo, 1.0), 0.0)
        return mask, slope, jl - slope * lo

    def _forward(self, W, S, keep=False, sep=None):
        """Batched Kalman recursion; ``S`` (M, N) real or complex -> ``f`` (M,).

        Gain form, 2x2 innovation inverse in closed form:
        ``P = M - M C^T (C M C^T + R)^{-1} C M`` with ``M = A P A^T + Q``.
        """
        A, AT, Q = self.A, self.A.T, self.Q
        M = S.shape[0]
        P = np.broadcast_to(W, (M, NX, NX)).astype(S.dtype)
        f = self._sep_terms(S, sep).sum(axis=1)
        Ps = []
        rinv = 1.0 / (self.a * S)
        for tau in range(self.N):
            Mm = A @ P @ AT + Q
            s11 = Mm[:, 0, 0] + rinv[:, tau]
            s22 = Mm[:, 1, 1] + self.sigma_theta2
            s12 = 0.5 * (Mm[:, 0, 1] + Mm[:, 1, 0])
            det = s11 * s22 - s12 * s12
            Sinv = np.empty((M, 2, 2), dtype=S.dtype)
            Sinv[:, 0, 0] = s22 / det
            Sinv[:, 1, 1] = s11 / det
            Sinv[:, 0, 1] = Sinv[:, 1, 0] = -s12 / det
            MC = Mm[:, :, :2]
            P = Mm - MC @ Sinv @ MC.transpose(0, 2, 1)
            P = 0.5 * (P + P.transpose(0, 2, 1))
            f = f + (self.gammas[tau] * P).sum(axis=(1, 2))
            if keep:
                Ps.append(P)
        return f, Ps, None

    def _fg(self, W, S, sep=None):
        """Batched objective and gradient: ``S`` (M, N) -> ``f`` (M,), ``g`` (M, N).

        Uses ``dP_tau = T_tau dM_tau T_tau^T - a P_tau e_1 e_1^T P_tau ds_tau`` with
        ``T_tau = P_tau M_tau^{-1} = I - P_tau C^T R^{-1} C``.
        """
        f, Ps, _ = self._forward(W, S, keep=True, sep=sep)
        A, AT = self.A, self.A.T
        M = S.shape[0]
        g = np.empty_like(S)
        Pbar = np.zeros((M, NX, NX), dtype=S.dtype)
        eye = np.eye(NX)
        for tau in range(self.N - 1, -1, -1):
            Pbar = Pbar + self.gammas[tau]
            P = Ps[tau]
            p1 = P[:, :, 0]
            g[:, tau] = -self.a * (p1 * (Pbar @ p1[:, :, None])[:, :, 0]).sum(axis=1)
            if tau == 0:
                break
            T = np.broadcast_to(eye, (M, NX, NX)).astype(S.dtype)
            T[:, :, 0] -= p1 * (self.a * S[:, tau])[:, None]
            T[:, :, 1] -= P[:, :, 1] / self.sigma_theta2
            Pbar = AT @ (T.transpose(0, 2, 1) @ Pbar @ T) @ A
        if sep is None:
            g += self.alpha - self.beta / S
        else:
            g += np.where(sep[0], sep[1], self.alpha - self.beta / S)
        return f, g

    def _fgh(self, W, s, idx, sep=None):
        """``f``, ``g`` (N,) and the Hessian block ``H[idx][:, idx]`` by complex step."""
        if idx.size == 0:
            f, g = self._fg(W, s[None, :], sep)
            return float(f[0]), g[0], np.zeros((0, 0))
        S = np.tile(s.astype(complex), (idx.size, 1))
        S[np.arange(idx.size), idx] += 1j * _CSTEP
        f, g = self._fg(W, S, sep)
        H = g.imag[:, idx] / _CSTEP
        return float(f.real[0]), g.real[0].copy(), 0.5 * (H + H.T)

    def objective(self, W, s) -> float:
        r"""True cost :math:`f(s) = \sum_\tau \operatorname{tr}(\Gamma_\tau P_\tau(s)) + J_s`.

        Parameters
        ----------
        W : array_like, shape (4, 4)
            Current posterior covariance (SPD).
        s : array_like, shape (N,)
            ``k_tau^2`` for ``tau = 1..N`` (real, > 0).
        """
        W, s = self._check_W(W), self._check_s(s)
        return float(self._forward(W, s[None, :])[0][0])

    def gradient(self, W, s) -> np.ndarray:
        r"""Exact :math:`\nabla_s f`, shape (N,), by reverse mode through the recursion.

        .. math::

            \bar P_N = \Gamma_N, \quad
            \bar P_{\tau-1} = \Gamma_{\tau-1} + A^\top T_\tau^\top \bar P_\tau T_\tau A,
            \quad
            \frac{\partial f}{\partial s_\tau} = -a\, (P_\tau e_1)^\top \bar P_\tau
            (P_\tau e_1) + \alpha - \frac{\beta}{s_\tau},

        with :math:`T_\tau = P_\tau M_\tau^{-1} = I - P_\tau C^\top R^{-1}(s_\tau) C` and
        :math:`M_\tau = A P_{\tau-1} A^\top + Q` (from :math:`dP = -P\,dY\,P`,
        :math:`d(M^{-1}) = -M^{-1} dM\, M^{-1}`).
        """
        W, s = self._check_W(W), self._check_s(s)
        return self._fg(W, s[None, :])[1][0]

    def covariances(self, W, s) -> np.ndarray:
        """Posterior covariances ``P_1..P_N``, shape (N, 4, 4)."""
        W, s = self._check_W(W), self._check_s(s)
        return np.stack([P[0] for P in self._forward(W, s[None, :], keep=True)[1]])

    # ------------------------------------------------------------------ riccati backend
    def _newton_box(self, W, s0, lo, hi, lin=None, max_iter=80, sep=None):
        """Projected Newton for ``min f(s) + lin's`` on ``lo <= s <= hi``.

        Returns ``(s, f, g, H_free, free)`` with ``f, g`` of ``f`` alone (no ``lin``).
        """
        N = self.N
        lin = np.zeros(N) if lin is None else lin
        fixed = hi <= lo
        nonfixed = np.flatnonzero(~fixed)
        s = np.clip(s0, lo, hi)
        ls = 0.5 ** np.arange(31)
        for _ in range(max_iter):
            f, g, Hn = self._fgh(W, s, nonfixed, sep)
            fl, gl = f + lin @ s, g + lin
            far = np.where(gl > 0, lo, hi)
            gap = float(gl @ (s - far))
            H = np.zeros((N, N))
            H[np.ix_(nonfixed, nonfixed)] = Hn
            free = ~fixed
            if gap <= self._inner_rtol * (1.0 + abs(fl)):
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
            f1 = self._forward(W, full[None, :], sep=sep)[0][0] + lin @ full
            pred = float((full - s) @ gl)
            if f1 <= fl + 1e-4 * pred:
                s = full
                continue
            if abs(pred) <= 1e-14 * (1.0 + abs(fl)):
                break  # at rounding level
            cand = np.clip(s[None, :] + ls[1:, None] * d[None, :], lo, hi)
            fc = self._forward(W, cand, sep=sep)[0] + cand @ lin
            armijo = fc <= fl + 1e-4 * ((cand - s) @ gl)
            if armijo.any():
                j = int(np.argmax(armijo))
            else:
                j = int(np.argmin(fc))
                if fc[j] >= fl:
                    break
            s = cand[j]
        else:  # max_iter reached right after a step: f, g, H belong to the previous point
            f, g, Hn = self._fgh(W, s, nonfixed, sep)
            gl = g + lin
            H = np.zeros((N, N))
            H[np.ix_(nonfixed, nonfixed)] = Hn
        free = ~fixed & ~((s <= lo) & (gl > 0)) & ~((s >= hi) & (gl < 0))
        fi = np.flatnonzero(free)
        Hf = H[np.ix_(fi, fi)]
        return s, f, g, Hf, free

    def _riccati_relax(self, W, kl, kh, s0=None):
        """Riccati backend on the node ``[kl, kh]``; returns ``(s, bound, status)``."""
        lo, hi = kl**2, kh**2
        # chords tighten integer searches; "relaxed" asks for the continuous relaxation itself
        sep = self._chords(kl, kh) if self.chords and self.integer != "relaxed" else None
        if s0 is None:
            s0 = np.full(self.N, self.beta / self.alpha)
        if self.budget is None:
            s, f, g, _, _ = self._newton_box(W, s0, lo, hi, sep=sep)
            return s, _box_certificate(f, g, s, lo, hi), "optimal"
        c = 1.0 / (kl + kh)
        r = self.budget - float(np.sum(kl - c * kl**2))
        if r < c @ lo - 1e-12 * max(1.0, abs(r)):
            return np.clip(s0, lo, hi), math.inf, "infeasible"
        s, f, g, Hf, free = self._newton_box(W, s0, lo, hi, sep=sep)
        viol = c @ s - r
        mu, mu_lo, mu_hi = 0.0, 0.0, math.inf
        for _ in range(60):
            if viol <= 1e-10 * max(1.0, abs(r)):
                if mu == 0.0:
                    break
                lb = _box_certificate(f, g, s, lo, hi, c, r)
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
            s, f, g, Hf, free = self._newton_box(W, s, lo, hi, lin=mu * c, sep=sep)
            viol = c @ s - r
        return s, _box_certificate(f, g, s, lo, hi, c, r), "optimal"

    # ------------------------------------------------------------------ clarabel backend
    @property
    def problem(self):
        """The cvxpy relaxation (built on first access unless ``bound="clarabel"``)."""
        if self._problem is None:
            self._build_problem()
        return self._problem

    def _build_problem(self):
        import cvxpy as cp

        N, A = self.N, self.A
        # congruence scaling by T = Q^{1/2}: Y~ = T Y T, so that Q^{-1} -> I
        lam, V = np.linalg.eigh(self.Q)
        T = (V * np.sqrt(lam)) @ V.T
        self._scale_T = T
        Qi = np.eye(NX)
        QiA = np.linalg.solve(T, A @ T)  # T Q^-1 A T = T^-1 A T
        AQA = QiA.T @ QiA
        AQA = 0.5 * (AQA + AQA.T)
        E11 = np.outer(T[:, 0], T[:, 0])  # T e1 e1' T
        Dmeas = T @ self._Dmeas @ T
        Y0 = cp.Parameter((NX, NX), PSD=True, name="Y0")
        lo = cp.Parameter(N, nonneg=True, name="s_lo")
        width = cp.Parameter(N, nonneg=True, name="s_width")
        t = cp.Variable(N, name="t")
        s = lo + cp.multiply(width, t)
        Ys = [cp.Variable((NX, NX), symmetric=True, name=f"Y{i + 1}") for i in range(N)]
        Zs = [cp.Variable((2, 2), symmetric=True, name=f"Z{i + 1}") for i in range(N)]
        cons = [t >= 0, t <= 1]
        prev = Y0
        for i in range(N):
            top = Qi + Dmeas + self.a * s[i] * E11 - Ys[i]
            lmi = cp.bmat([[top, QiA], [QiA.T, prev + AQA]])
            cons.append(0.5 * (lmi + lmi.T) >> 0)
            G = self.gamma_factors[i] @ T  # G Y^-1 G' = (G T) Y~^-1 (G T)'
            epi = cp.bmat([[Zs[i], G], [G.T, Ys[i]]])
            cons.append(0.5 * (epi + epi.T) >> 0)
            prev = Ys[i]
        params = {"Y0": Y0, "lo": lo, "width": width}
        if self.budget is not None:
            cw = cp.Parameter(N, nonneg=True, name="k_width")
            rhs = cp.Parameter(name="budget_rhs")
            cons.append(cw @ t <= rhs)
            params.update(cw=cw, rhs=rhs)
        obj = (
            sum(cp.trace(Z) for Z in Zs)
            + self.alpha * cp.sum(s)
            - self.beta * cp.sum(cp.log(s))
            + N * self.const
        )
        self._problem = cp.Problem(cp.Minimize(obj), cons)
        self._params, self._t = params, t

    def relax_conic(self, W, k_lo=None, k_hi=None):
        """Solve the LMI relaxation with Clarabel.

        Parameters
        ----------
        W : array_like, shape (4, 4)
        k_lo, k_hi : array_like, shape (N,) or scalar, optional
            Node ``k``-interval (default ``[k_min, k_max]``).

        Returns
        -------
        s : ndarray, shape (N,) or None
            Relaxed ``s`` (``None`` if the solver returned no solution).
        value : float
            Conic optimal value (uncertified: accurate to the solver tolerances).
        status : str
            cvxpy status (``"solver_error"`` if Clarabel failed).
        solve_time : float
            Wall time of ``problem.solve``.
        """
        import cvxpy as cp

        W = self._check_W(W)
        kl, kh = self._check_k_bounds(k_lo, k_hi)
        prob, p = self.problem, self._params
        T = self._scale_T
        Y0 = T @ np.linalg.solve(W, T)
        p["Y0"].value = 0.5 * (Y0 + Y0.T)
        p["lo"].value = kl**2
        p["width"].value = kh**2 - kl**2
        if self.budget is not None:
            p["cw"].value = kh - kl
            p["rhs"].value = self.budget - float(kl.sum())
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # an inaccurate status is handled below
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                prob.solve(solver=cp.CLARABEL, **self.clarabel_settings)
            status = str(prob.status)
        except cp.SolverError:
            status = "solver_error"
        dt = time.perf_counter() - t0
        if status not in ("optimal", "optimal_inaccurate") or self._t.value is None:
            return None, math.nan, status, dt
        t = np.clip(self._t.value, 0.0, 1.0)
        s = kl**2 + (kh**2 - kl**2) * t
        return s, float(prob.value), status, dt

    # ------------------------------------------------------------------ relaxation
    def relax(self, W, k_lo=None, k_hi=None, backend=None, s0=None):
        r"""Certified lower bound on the node ``k_tau in [k_lo_tau, k_hi_tau]`` (real ``k``).

        Parameters
        ----------
        W : array_like, shape (4, 4)
            Current posterior covariance.
        k_lo, k_hi : array_like, shape (N,) or scalar, optional
            Node bounds (default ``[k_min, k_max]``); ``s`` ranges over ``[k_lo^2, k_hi^2]``.
        backend : {"riccati", "clarabel"}, optional
            Default: the instance's ``bound``.
        s0 : array_like, shape (N,), optional
            Warm start (riccati backend).

        Returns
        -------
        s : ndarray, shape (N,)
            Relaxed solution.
        bound : float
            :math:`f(\hat s) + \min_{s \in X} \nabla f(\hat s)^\top (s - \hat s)`, with ``X``
            the box and (with a budget) the secant budget
            :math:`\sum_\tau k_{l,\tau} + (s_\tau - k_{l,\tau}^2)/(k_{l,\tau} + k_{h,\tau})
            \le b`; ``inf`` on an infeasible node. With ``backend="clarabel"``, the larger
            of that certificate at the conic solution and at the conic solution polished by
            the Newton iteration (both valid).
        status : str
            ``"optimal"``, ``"infeasible"``, or ``"<clarabel status>_riccati_fallback"``.
        solve_time : float
            Seconds inside the solver.
        """
        W = self._check_W(W)
        kl, kh = self._check_k_bounds(k_lo, k_hi)
        backend = self.bound if backend is None else as_choice("backend", backend, BOUND_BACKENDS)
        if s0 is not None:
            s0 = self._check_s(s0)
        return self._relax(W, kl, kh, backend, s0)

    def _relax(self, W, kl, kh, backend, s0):
        if self.budget is not None and kl.sum() > self.budget + 1e-12 * self.budget:
            return np.clip(kl**2, kl**2, kh**2), math.inf, "infeasible", 0.0
        if backend == "clarabel" and np.any(kh > kl):
            s, value, status, dt = self.relax_conic(W, kl, kh)
            if status == "optimal":
                f, g = self._fg(W, s[None, :])
                lo, hi = kl**2, kh**2
                if self.budget is None:
                    lb = _box_certificate(f[0], g[0], s, lo, hi)
                else:
                    c = 1.0 / (kl + kh)
                    r = self.budget - float(np.sum(kl - c * kl**2))
                    lb = _box_certificate(f[0], g[0], s, lo, hi, c, r)
                # only convexity certificates are certified bounds (the conic value less the
                # solver's gap tolerance can exceed the true minimum); the one at the conic
                # point loses |grad f| x width to the interior-point accuracy of s, so also
                # polish s by the Newton iteration started there and keep the larger one
                t0 = time.perf_counter()
                s_p, lb_p, st_p = self._riccati_relax(W, kl, kh, s)
                dt += time.perf_counter() - t0
                if st_p == "optimal" and lb_p > lb:
                    return s_p, lb_p, "optimal", dt
                return s, lb, "optimal", dt
            self.fallbacks += 1
            t0 = time.perf_counter()
            s, lb, st = self._riccati_relax(W, kl, kh, s0)
            return s, lb, f"{status}_riccati_fallback", dt + time.perf_counter() - t0
        t0 = time.perf_counter()
        s, lb, st = self._riccati_relax(W, kl, kh, s0)
        return s, lb, st, time.perf_counter() - t0

    # ------------------------------------------------------------------ integer search
    def _f_int(self, W, ks):
        """Exact ``f`` for integer schedules ``ks`` (M, N) -> (M,)."""
        return self._forward(W, np.asarray(ks, float) ** 2)[0]

    def _budget_int(self):
        return math.inf if self.budget is None else math.floor(self.budget + 1e-9)

    def _round_repair(self, W, s, kl, kh):
        """Round ``sqrt(s)`` into ``[kl, kh]`` and repair the budget greedily."""
        k = np.clip(np.rint(np.sqrt(s)), kl, kh).astype(int)
        cap = self._budget_int()
        while k.sum() > cap:
            idx = np.flatnonzero(k > kl)
            if idx.size == 0:
                return None
            cand = np.repeat(k[None, :], idx.size, axis=0)
            cand[np.arange(idx.size), idx] -= 1
            k = cand[int(np.argmin(self._f_int(W, cand)))]
        return k

    def _local_search(self, W, k, fk, max_rounds=200):
        """Best-improvement search over ``+-1`` moves and (with a budget) pair swaps."""
        N, cap = self.N, self._budget_int()
        eye = np.eye(N, dtype=int)
        moves = np.vstack([eye, -eye])
        if self.budget is not None and N > 1:
            i, j = np.where(~np.eye(N, dtype=bool))
            moves = np.vstack([moves, eye[i] - eye[j]])
        for _ in range(max_rounds):
            cand = k[None, :] + moves
            ok = (cand >= self.k_min).all(1) & (cand <= self.k_max).all(1) & (cand.sum(1) <= cap)
            cand = cand[ok]
            if cand.shape[0] == 0:
                break
            fc = self._f_int(W, cand)
            j = int(np.argmin(fc))
            if fc[j] >= fk - 1e-14 * max(1.0, abs(fk)):
                break
            k, fk = cand[j], float(fc[j])
        return k, fk

    def _tol_abs(self, incumbent):
        return self.tol * max(1.0, abs(incumbent))

    def solve(self, W) -> SensingResult:
        """Plan ``k_{t+1..t+N}`` from the posterior covariance ``W`` (4, 4); never raises on
        solver trouble (see ``status`` and ``fallbacks``)."""
        W = self._check_W(W)
        t_start = time.perf_counter()
        fb0 = self.fallbacks
        N = self.N
        kl0 = np.full(N, float(self.k_min))
        kh0 = np.full(N, float(self.k_max))
        s_root, root_lb, root_status, solve_time = self._relax(W, kl0, kh0, self.bound, None)
        nodes = 1

        def result(k, fk, bound, status, nodes, solve_time, s=None):
            if s is None:  # an integer schedule
                k = np.asarray(k, dtype=int)
                s = (k**2).astype(float)
            return SensingResult(
                k=k,
                s=s,
                objective=fk,
                bound=bound,
                gap=fk - bound,
                status=status,
                nodes=nodes,
                solve_time_s=solve_time,
                relaxed_s=s_root.copy(),
                fallbacks=self.fallbacks - fb0,
            )

        if self.integer == "relaxed":
            f = float(self._forward(W, s_root[None, :])[0][0])
            return result(
                np.sqrt(s_root), f, root_lb, root_status, nodes, solve_time, s=s_root.copy()
            )
        k = self._round_repair(W, s_root, kl0, kh0)
        fk = float(self._f_int(W, k[None, :])[0])
        k, fk = self._local_search(W, k, fk)

        if self.integer == "round":
            status = "optimal" if root_status == "optimal" else root_status
            return result(k, fk, min(root_lb, fk), status, nodes, solve_time)

        # best-first branch and bound over k-intervals
        best_k, best_f = k, fk
        pruned_lb = math.inf
        heap = []
        counter = 0
        if root_lb < best_f - self._tol_abs(best_f):
            heap.append((root_lb, counter, kl0, kh0, s_root))
        else:
            pruned_lb = root_lb
        status = "optimal"
        while heap:
            lb, _, kl, kh, s = heap[0]
            if lb >= best_f - self._tol_abs(best_f):
                break
            if nodes >= self.node_limit:
                status = "node_limit"
                break
            if time.perf_counter() - t_start > self.time_limit_s:
                status = "time_limit"
                break
            heapq.heappop(heap)
            kr = np.sqrt(s)
            freev = np.flatnonzero(kh > kl)
            frac = kr[freev] - np.floor(kr[freev])
            score = np.minimum(frac, 1 - frac) + 1e-9 * (kh[freev] - kl[freev])
            tau = int(freev[int(np.argmax(score))])
            m = int(np.clip(math.floor(kr[tau] + 1e-12), kl[tau], kh[tau] - 1))
            if self.chords and kh[tau] - kl[tau] > 1:
                # three-way: the one-step interval around sqrt(s) gets the chord bound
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
                if np.all(ckl == ckh):
                    kk = ckl.astype(int)
                    if kk.sum() > self._budget_int():
                        continue
                    fc = float(self._f_int(W, kk[None, :])[0])
                    nodes += 1
                    if fc < best_f:
                        best_k, best_f = kk, fc
                    else:
                        pruned_lb = min(pruned_lb, fc)
                    continue
                cs, clb, cst, dt = self._relax(W, ckl, ckh, self.bound, s)
                nodes += 1
                solve_time += dt
                if not math.isfinite(clb):
                    continue
                kk = self._round_repair(W, cs, ckl, ckh)
                if kk is not None:
                    fc = float(self._f_int(W, kk[None, :])[0])
                    if fc < best_f:
                        best_k, best_f = kk, fc
                if clb < best_f - self._tol_abs(best_f):
                    counter += 1
                    heapq.heappush(heap, (clb, counter, ckl, ckh, cs))
                else:
                    pruned_lb = min(pruned_lb, clb)
        open_lb = min((h[0] for h in heap), default=math.inf)
        bound = min(best_f, pruned_lb, open_lb)
        return result(best_k, best_f, bound, status, nodes, solve_time)
