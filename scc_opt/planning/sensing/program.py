r"""The coupled N-step sensing program: a small facade over the sensing modules.

design.md, section "Coupled sensing". With ``s = k^2`` and the LQG weights ``Gamma_tau``,

.. math::

    \min_{k_\tau \in \{k_{min}..k_{max}\}} \; f(s) = \sum_{\tau=1}^N
    \left[\operatorname{tr}(\Gamma_\tau P_\tau(s)) + J(s_\tau)\right]
    \quad\text{s.t.}\quad \sum_\tau k_\tau \le b \ \text{(optional budget)}.

* :mod:`.information` -- ``f``, its gradient and Hessian, chords;
* :mod:`.newton` and :mod:`.conic` -- the two relaxations (``relaxation = "riccati"`` or
  ``"clarabel"``), each giving a certified bound (:mod:`.certificate`);
* :mod:`.rounding` -- rounding, repair, local search (``integer = "round"``);
* :mod:`.branch_bound` -- the certified search (``integer = "exact"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ...core import clock
from ...core.errors import ConfigError
from ...core.validation import as_bool, as_choice, as_int, as_pd_matrix
from ...model import NU, NX, Scenario
from ..riccati import finite_horizon_weights
from ..solver_settings import SENSING_CLARABEL
from .branch_bound import branch_and_bound
from .certificate import linear_lower_bound
from .conic import ConicRelaxation
from .coupling import Coupling
from .envelope import envelope_bound
from .information import CovarianceObjective
from .newton import Relaxation, budget_secant, newton_relax
from .options import RELAXATIONS, SensingOptions, resolve_k_bounds
from .rounding import local_search, round_repair

__all__ = ["SensingResult", "CoupledSensing"]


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
        Certified lower bound on the optimum of the program solved.
    gap : float
        ``objective - bound``.
    status : str
        ``"optimal"``, ``"node_limit"``, ``"time_limit"``, ``"deadline"``, or a relaxation
        status.
    nodes : int
        Relaxations solved (root included).
    solve_time_s : float
        Time inside the relaxation solves.
    relaxed_s : ndarray, shape (N,)
        Root relaxation solution.
    fallbacks : int
        Clarabel relaxations replaced by the riccati relaxation.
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


class CoupledSensing:
    r"""The coupled N-step sensing program (module docstring).

    Parameters
    ----------
    scenario : Scenario
    horizon : int
        ``N >= 1``, planned measurements at ``t+1..t+N``.
    options : SensingOptions, optional
        The parsed sensing options (:class:`~.options.SensingOptions`, the same defaults and
        limits as the planner files): ``k_min``, ``k_max`` (default ``K``), ``budget``
        (``sum_tau k_tau <= budget``, at least ``N * k_min``), ``integer``
        (``"round"`` by default, ``"exact"`` or ``"relaxed"``), ``relaxation``
        (``"riccati"`` or ``"clarabel"``), ``node_limit``, ``time_limit_s`` (wall-clock
        limit of one :meth:`solve`) and ``sensing_tol`` (optimality tolerance of the integer
        search, absolute and relative). The rule's own keys (``sensing``,
        ``channel_aware``) are not read here.
    stage_Q, stage_R, terminal_Q : array_like, optional
        Planner weights ``Qs`` (4x4, default ``Q_goal``), ``Rs`` (2x2, default ``R_goal``),
        ``Qf`` (4x4, default ``Qs``).
    clarabel_settings : dict, optional
    chords : bool
        Chord-strengthened relaxations on one-step intervals.
    envelope : bool
        With ``integer = "exact"``, every node's bound is also the integer envelope's
        (:func:`~.envelope.envelope_bound`), which knows that ``k`` is an integer; a child
        node runs the envelope alone where it finds its minimum or the search's cutoff
        (design.md, "Branch and bound: the integer envelope"). Off, the search is the one
        without it (for comparisons).
    info_coeff : float or array_like of shape (N,), optional
        ``a_tau`` (default: the model's constant).
    **overrides
        Keys of :class:`~.options.SensingOptions` replacing those of ``options``
        (``CoupledSensing(sc, 4, integer="exact")``), validated by it.

    Attributes
    ----------
    gammas : ndarray, shape (N, 4, 4)
    gamma_factors : ndarray, shape (N, 2, 4)
    fallbacks : int
        Running count of Clarabel relaxations replaced by the riccati relaxation.
    """

    def __init__(
        self,
        scenario: Scenario,
        horizon: int,
        options: SensingOptions | None = None,
        *,
        stage_Q=None,
        stage_R=None,
        terminal_Q=None,
        clarabel_settings: dict | None = None,
        chords: bool = True,
        envelope: bool = True,
        info_coeff=None,
        **overrides,
    ):
        if not isinstance(scenario, Scenario):
            raise ConfigError(
                f"expected a Scenario, got {type(scenario).__name__}", field="scenario"
            )
        self.scenario = scenario
        opts = options if options is not None else SensingOptions()
        if not isinstance(opts, SensingOptions):
            raise ConfigError(
                f"expected SensingOptions, got {type(opts).__name__}", field="options"
            )
        if overrides:
            opts = opts.replace(**overrides)
        self.options = opts
        self.N = N = as_int("horizon", horizon, minimum=1)
        self.k_min = opts.k_min
        self.k_max = resolve_k_bounds(scenario, opts.k_min, opts.k_max, opts.budget, N)
        self.budget = opts.budget
        self.coupling = Coupling.budget(N, opts.budget)
        self.integer = opts.integer
        self.relaxation = opts.relaxation
        self.node_limit = opts.node_limit
        self.time_limit_s = opts.time_limit_s
        self.tol = opts.sensing_tol
        if clarabel_settings is not None and not isinstance(clarabel_settings, dict):
            raise ConfigError("expected a dict of Clarabel settings", field="clarabel_settings")
        self.clarabel_settings = {**SENSING_CLARABEL, **(clarabel_settings or {})}
        self.chords = as_bool("chords", chords)
        self.envelope = as_bool("envelope", envelope)

        goal = scenario.goal
        Qs = goal.Q_goal if stage_Q is None else as_pd_matrix("stage_Q", stage_Q, NX)
        Rs = goal.R_goal if stage_R is None else as_pd_matrix("stage_R", stage_R, NU)
        Qf = Qs if terminal_Q is None else as_pd_matrix("terminal_Q", terminal_Q, NX)
        self.stage_Q, self.stage_R, self.terminal_Q = (np.array(m) for m in (Qs, Rs, Qf))
        dyn = scenario.dynamics
        w = finite_horizon_weights(
            np.array(dyn.A), np.array(dyn.B), self.stage_Q, self.stage_R, self.terminal_Q, N
        )
        self.gammas, self.gamma_factors = w.gammas, w.factors
        self.objective_model = CovarianceObjective(scenario, self.gammas, info_coeff)
        self._default_model = self.objective_model
        # relative certificate gap at which the Newton relaxation stops
        self._inner_rtol = max(1e-12, min(1e-9, 1e-2 * self.tol))
        # the envelope's chord step: its bound holds at any point; a Newton gap of the
        # search's tolerance loses at most that much of a node's bound, so a node within
        # the tolerance of the cutoff may stay open (one more node), never a wrong answer
        self._envelope_rtol = max(self._inner_rtol, self.tol)
        self.fallbacks = 0
        #: ``s`` (N,) the next :meth:`solve`'s root relaxation starts from (then cleared),
        #: or None for ``beta / alpha``: a caller that solves along a slowly changing
        #: channel (the joint planner's SCP) hands it the last schedule. The relaxation is
        #: convex, so the start changes its iterations, not its answer or certificate.
        self.root_start = None
        self._conic = None
        if self.relaxation == "clarabel":
            self._build_conic()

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
    def objective(self, W, s) -> float:
        r"""True cost :math:`f(s)`; ``W`` (4, 4) SPD, ``s`` (N,) positive."""
        W, s = self._check_W(W), self._check_s(s)
        return float(self.objective_model.forward(W, s[None, :])[0][0])

    def gradient(self, W, s) -> np.ndarray:
        r"""Exact :math:`\nabla_s f`, shape (N,), by reverse mode through the recursion.

        .. math::

            \bar P_N = \Gamma_N, \quad
            \bar P_{\tau-1} = \Gamma_{\tau-1} + A^\top T_\tau^\top \bar P_\tau T_\tau A,
            \quad
            \frac{\partial f}{\partial s_\tau} = -a_\tau (P_\tau e_k)^\top \bar P_\tau
            (P_\tau e_k) + \alpha - \frac{\beta}{s_\tau},

        with :math:`T_\tau = I - P_\tau C^\top R^{-1}(s_\tau) C`.
        """
        W, s = self._check_W(W), self._check_s(s)
        return self.objective_model.fg(W, s[None, :])[1][0]

    def covariances(self, W, s) -> np.ndarray:
        """Posterior covariances ``P_1..P_N``, shape (N, 4, 4)."""
        W, s = self._check_W(W), self._check_s(s)
        return np.stack([P[0] for P in self.objective_model.forward(W, s[None, :], True)[1]])

    # ------------------------------------------------------------------ conic relaxation
    def _build_conic(self):
        self._conic = ConicRelaxation(
            self.objective_model, self.gamma_factors, self.budget, self.clarabel_settings
        )

    @property
    def problem(self):
        """The cvxpy conic relaxation (built on first access unless it is the relaxation)."""
        if self._conic is None:
            self._build_conic()
        return self._conic.problem

    def relax_conic(self, W, k_lo=None, k_hi=None):
        """Solve the conic relaxation with Clarabel -> :class:`~.conic.ConicResult`
        (``s`` or None, the uncertified value, status, seconds)."""
        W = self._check_W(W)
        kl, kh = self._check_k_bounds(k_lo, k_hi)
        if self._conic is None:
            self._build_conic()
        return self._conic.solve(W, kl, kh)

    # ------------------------------------------------------------------ relaxation
    def relax(self, W, k_lo=None, k_hi=None, backend=None, s0=None):
        r"""Certified lower bound on the node ``k_tau in [k_lo_tau, k_hi_tau]`` (real ``k``).

        Returns a :class:`~.newton.Relaxation` ``(s, bound, status, solve_time_s)``: the
        relaxed ``s`` (N,), the convexity
        certificate (``inf`` on an infeasible node), ``"optimal"``, ``"infeasible"`` or
        ``"<clarabel status>_riccati_fallback"``, and the seconds inside the solver.
        ``backend`` defaults to :attr:`relaxation`.
        """
        W = self._check_W(W)
        kl, kh = self._check_k_bounds(k_lo, k_hi)
        backend = self.relaxation if backend is None else as_choice("backend", backend, RELAXATIONS)
        if s0 is not None:
            s0 = self._check_s(s0)
        return self._relax_continuous(W, kl, kh, backend, s0)

    def _newton(self, W, kl, kh, s0, deadline=None):
        # chords tighten integer searches; "relaxed" asks for the continuous relaxation itself
        obj = self.objective_model
        sep = obj.chords(kl, kh) if self.chords and self.integer != "relaxed" else None
        if deadline is None:
            return newton_relax(obj, W, kl, kh, self._inner_rtol, self.budget, s0, sep)
        return newton_relax(obj, W, kl, kh, self._inner_rtol, self.budget, s0, sep, deadline)

    def _relax(self, W, kl, kh, backend, s0, deadline=None, cutoff=math.inf):
        if s0 is not None and self._envelope_first:
            # a child node, from its parent's point: the envelope alone, unless it finds
            # neither its minimum nor the cutoff (design.md, "Branch and bound: the integer
            # envelope")
            t0 = time.perf_counter()
            env = envelope_bound(
                self.objective_model,
                W,
                s0,
                kl,
                kh,
                self._envelope_rtol,
                deadline=deadline,
                cutoff=cutoff,
            )
            if env.found != "start" and math.isfinite(env.bound):  # -inf: no bound here
                return Relaxation(env.s, env.bound, "optimal", time.perf_counter() - t0)
        r = self._relax_continuous(W, kl, kh, backend, s0, deadline)
        return self._tighten(W, kl, kh, r, deadline)

    @property
    def _uses_envelope(self) -> bool:
        return self.envelope and self.integer == "exact"

    @property
    def _envelope_first(self) -> bool:
        return self._uses_envelope and self.budget is None

    def _tighten(self, W, kl, kh, r: Relaxation, deadline=None) -> Relaxation:
        """The node's relaxation ``r`` with the integer envelope's bound (``integer =
        "exact"``; design.md, "Branch and bound: the integer envelope") and its point to
        branch on (without a budget: the envelope ignores the budget row)."""
        if not (self._uses_envelope and math.isfinite(r.bound)) or clock.passed(deadline):
            return r
        t0 = time.perf_counter()
        env = envelope_bound(
            self.objective_model, W, r.s, kl, kh, self._envelope_rtol, deadline=deadline
        )
        dt = r.solve_time_s + time.perf_counter() - t0
        if not math.isfinite(env.bound):  # no bound from the envelope here (say, NaN)
            return Relaxation(r.s, r.bound, r.status, dt)
        s = r.s if self.budget is not None else env.s
        return Relaxation(s, max(r.bound, env.bound), r.status, dt)

    def _relax_continuous(self, W, kl, kh, backend, s0, deadline=None):
        if self.budget is not None and kl.sum() > self.budget + 1e-12 * self.budget:
            return Relaxation(kl**2, math.inf, "infeasible", 0.0)
        if backend == "clarabel" and np.any(kh > kl):
            s, _, status, dt = self.relax_conic(W, kl, kh)
            if status == "optimal":
                f, g = self.objective_model.fg(W, s[None, :])
                lo, hi = kl**2, kh**2
                if self.budget is None:
                    lb = linear_lower_bound(f[0], g[0], s, lo, hi)
                else:
                    c, r = budget_secant(kl, kh, self.budget)
                    lb = linear_lower_bound(f[0], g[0], s, lo, hi, c, r)
                # only convexity certificates are certified bounds; polish s by the Newton
                # iteration started at the conic point and keep the larger certificate
                t0 = time.perf_counter()
                s_p, lb_p, st_p, _ = self._newton(W, kl, kh, s, deadline)
                dt += time.perf_counter() - t0
                if st_p == "optimal" and lb_p > lb:
                    return Relaxation(s_p, lb_p, "optimal", dt)
                return Relaxation(s, lb, "optimal", dt)
            self.fallbacks += 1
            t0 = time.perf_counter()
            s, lb, st, _ = self._newton(W, kl, kh, s0, deadline)
            return Relaxation(s, lb, f"{status}_riccati_fallback", dt + time.perf_counter() - t0)
        t0 = time.perf_counter()
        s, lb, st, _ = self._newton(W, kl, kh, s0, deadline)
        return Relaxation(s, lb, st, time.perf_counter() - t0)

    # ------------------------------------------------------------------ integer search
    def set_channel(self, info_coeff=None, aoa_variance=None, epistemic=None) -> None:
        """Plan the next :meth:`solve` calls with these ``a_tau`` (N,) (and angle variances);
        ``None`` for both restores the construction-time channel. ``epistemic`` (a
        :class:`~.information.MapInformation`) adds the information gain about the map
        (design.md, "Channel-map learning"); None: none. Like a cvxpy Parameter, only the
        data change: the weights and the conic program are kept."""
        if info_coeff is None and aoa_variance is None:
            model = self._default_model
        else:
            model = self._default_model.with_channel(info_coeff, aoa_variance)
        if epistemic is not None:
            if self._conic is not None and self.relaxation == "clarabel":
                raise ConfigError(
                    "the conic relaxation has no information-gain term (use 'riccati')",
                    field="relaxation",
                )
            model = model.with_epistemic(epistemic)
        self.objective_model = model
        if self._conic is not None:
            self._conic.obj = model

    def solve(self, W, info_coeff=None, aoa_variance=None, deadline=None) -> SensingResult:
        """Plan ``k_{t+1..t+N}`` from the posterior covariance ``W`` (4, 4); never raises on
        solver trouble (see ``status`` and ``fallbacks``).

        ``info_coeff`` (N,) and ``aoa_variance`` (N,), if given, are the channel along the
        planned trajectory for this solve (:meth:`set_channel`); otherwise the channel set
        last is used. ``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time) stops
        the branch and bound of ``integer = "exact"`` with its incumbent and certified bound
        (status ``"deadline"``), and the Newton iterations of a relaxation where they are
        (their certificate holds at any point); the root's rounding always runs, so there is
        always an incumbent."""
        if info_coeff is not None or aoa_variance is not None:
            self.set_channel(info_coeff, aoa_variance)
        W = self._check_W(W)
        t_start = time.perf_counter()
        fb0 = self.fallbacks
        N = self.N
        kl0 = np.full(N, float(self.k_min))
        kh0 = np.full(N, float(self.k_max))
        s0, self.root_start = self.root_start, None
        if s0 is not None:
            s0 = np.asarray(s0, dtype=float)
            if s0.shape != (N,) or not np.all(np.isfinite(s0)):
                s0 = None
        root = self._relax_continuous(W, kl0, kh0, self.relaxation, s0, deadline)
        s_root = root.s  # the continuous relaxation's point (``relaxed_s``)
        s_start, root_lb, root_status, solve_time = self._tighten(W, kl0, kh0, root, deadline)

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

        obj = self.objective_model
        if self.integer == "relaxed":
            f = float(obj.forward(W, s_root[None, :])[0][0])
            return result(np.sqrt(s_root), f, root_lb, root_status, 1, solve_time, s=s_root.copy())

        def evaluate(ks):
            return obj.f_int(W, ks)

        def repair(s, kl, kh):
            return round_repair(evaluate, s, kl, kh, self.coupling)

        k = repair(s_start, kl0, kh0)
        fk = float(evaluate(k[None, :])[0])
        k, fk = local_search(
            evaluate, k, fk, self.k_min, self.k_max, self.coupling, deadline=deadline
        )
        if self.integer == "round":
            status = "optimal" if root_status == "optimal" else root_status
            return result(k, fk, min(root_lb, fk), status, 1, solve_time)

        bb = branch_and_bound(
            kl0,
            kh0,
            (s_start, root_lb),
            (k, fk),
            lambda kl, kh, s, cut: self._relax(W, kl, kh, self.relaxation, s, deadline, cut),
            evaluate,
            repair,
            self.coupling,
            tol=self.tol,
            node_limit=self.node_limit,
            time_limit_s=self.time_limit_s,
            t_start=t_start,
            three_way=self.chords,
            solve_time=solve_time,
            deadline=deadline,
            cutoff=True,
        )
        return result(bb.k, bb.objective, bb.bound, bb.status, bb.nodes, bb.solve_time_s)
