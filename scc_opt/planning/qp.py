r"""N-step EFE control as a QP (SPEC 4.1 and 4.3), with cvxpy and a Clarabel fast path.

Objective ``efe`` (planning as inference). With the current belief
``x_t ~ N(m, W)``, dynamics noise ``w ~ N(0, Q)``, goal priors
``x_tau ~ N(x_des(tau), Q_goal^-1)`` and control priors ``u ~ N(0, R_goal^-1)``,
the MAP control sequence solves the sparse QP over the latent states

.. math::

    \min_{x_0..x_N,\,u}\; \tfrac12\|x_0 - m\|^2_{W^{-1}}
      + \sum_{\tau=0}^{N-1} \tfrac12\|x_{\tau+1} - A x_\tau - B u_\tau\|^2_{Q^{-1}}
      + \sum_{\tau=1}^{N} \tfrac12\|x_\tau - x^{des}_\tau\|^2_{Q_\tau}
      + \sum_{\tau=0}^{N-1} \tfrac12 u_\tau^\top R_{goal} u_\tau

(``Q_tau = Q_goal``, and the terminal weight at ``tau = N`` if one is set). At
``N = 1`` its ``u`` is the paper's closed form. Objective
``certainty_equivalent`` is tracking MPC on the predicted mean
``mu_{tau+1} = A mu_tau + B u_tau``, ``mu_0 = m``:
:math:`\sum_\tau \tfrac12\|\mu_\tau - x^{des}_\tau\|^2_{Q_\tau} + \tfrac12 u^\top R_{goal} u`.

Constraints (all optional) act on the inputs and on the **planned mean**
``mu_tau``: ``|a_rho| <= a_max``, ``|a_omega| <= alpha_max``, per-step rate
limits ``|u_tau - u_{tau-1}| <= (da_max, dalpha_max)`` (``u_{-1}`` = the last
applied input), ``rho(mu_tau) >= rho_min``, ``|v_rho(mu_tau)| <= v_rho_max``.

Backends: ``cvxpy`` builds the problem above once with ``cp.Parameter``\ s (DPP)
and re-solves it with Clarabel; ``clarabel`` assembles the same QP once as
sparse matrices with a fixed pattern and per step only rewrites ``P`` values
(the ``W^{-1}`` block), ``q`` and ``b`` through Clarabel's ``update``.

Both backends solve in deviation coordinates ``e_tau = x_tau - x_des(tau)``
(``e_0 = x_0 - m``): the objective then has no large linear term (ranges are
~100 m), which keeps Clarabel's relative gap meaningful; the reported objective
is the original one, constants included.

Statuses and fallback. ``optimal``: Clarabel returned ``Solved``. ``inaccurate``:
Clarabel returned ``AlmostSolved`` (its reduced tolerances met) and the point
violates no constraint by more than ``INACCURATE_MAX_VIOLATION`` (1e-6); that point
is applied. Anything else (for example an infeasible constraint set) gives
``fallback:<status>``: ``u`` is the unconstrained optimum of the same objective,
clipped step by step to the input box and to ``u_{t-1} +- rate`` (so the
actuator and rate limits still hold; the state constraints may not). Both
non-optimal statuses are counted in an experiment's ``status_counts``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_discrete_are

from ..errors import ConfigError
from ..inference import Belief
from ..model import NU, NX, Scenario
from ..validation import as_choice, as_int, as_pd_matrix, as_positive
from .base import Plan, Planner, PlannerOptions, register

__all__ = ["EFEOptions", "EFEPlanner", "QPSolution", "ClarabelQP", "CvxpyQP"]

# Clarabel status -> our status (cvxpy's names where they exist)
_STATUS = {
    "Solved": "optimal",
    "PrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostSolved": "optimal_inaccurate",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "max_iterations",
    "MaxTime": "time_limit",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "insufficient_progress",
}


def _opt_positive(name, v):
    return None if v is None else as_positive(name, v)


@dataclass(frozen=True)
class EFEOptions(PlannerOptions):
    """Options of the ``efe`` planner (TOML keys; units in brackets).

    horizon : int, default 10
    objective : ``"efe"`` | ``"certainty_equivalent"``
    terminal_weight : ``"none"`` | ``"dare"`` | 4 diagonal entries | 4x4 matrix
        Weight on the last planned state instead of ``Q_goal``; ``"dare"`` is the
        solution of the discrete algebraic Riccati equation for ``(A, B, Q_goal, R_goal)``.
    backend : ``"clarabel"`` (fast, default) | ``"cvxpy"``
    a_max [m/s^2], alpha_max [rad/s^2] : input box
    da_max [m/s^2 per step], dalpha_max [rad/s^2 per step] : input-rate limits
    rho_min [m] : minimum planned range; v_rho_max [m/s] : maximum planned |v_rho|
    tol : Clarabel's tol_gap_abs = tol_gap_rel = tol_feas (default 1e-8, its own default)
    max_iter : Clarabel's iteration limit (default 100)
    sensing : ``"goal-prior"`` (the paper's rule, default) | ``"coupled"`` (SPEC 4.2)
    formulation : ``"separate"`` (default) | ``"one-hot"``: with the goal-prior rule, pose
        the joint (u, k) step as one program over u and one-hot z_tau over k (needs
        ``backend = "cvxpy"``); its simplex relaxation is exact and solved by Clarabel,
        ``integer = "exact"`` solves the integer form with ``mip_solver``.
    integer : ``"exact"`` | ``"round"`` | ``"relaxed"`` (default ``"round"``)
    mip_solver : cvxpy name of a mixed-integer QP solver for the one-hot integer form
        (default ``"SCIP"``, from the ``pyscipopt`` package)
    k_min, k_max : per-step subcarrier bounds (default 1 and K)
    budget : total subcarriers over the planned N measurements (coupled or one-hot only);
        it binds each plan (a rolling budget): the applied k over any N consecutive steps
        can exceed it, since every step plans again with the full budget
    bound : ``"riccati"`` (default) | ``"clarabel"``: how the coupled program's relaxations
        are solved (see :class:`~scc_opt.planning.sensing.CoupledSensing`)
    node_limit, time_limit_s : branch-and-bound limits of ``integer = "exact"``
    sensing_tol : optimality tolerance of the integer search (absolute and relative)
    """

    horizon: int = 10
    objective: str = "efe"
    terminal_weight: object = "none"
    backend: str = "clarabel"
    a_max: float | None = None
    alpha_max: float | None = None
    da_max: float | None = None
    dalpha_max: float | None = None
    rho_min: float | None = None
    v_rho_max: float | None = None
    tol: float = 1e-8
    max_iter: int = 100
    sensing: str = "goal-prior"
    formulation: str = "separate"
    integer: str = "round"
    mip_solver: str = "SCIP"
    k_min: int = 1
    k_max: int | None = None
    budget: int | None = None
    bound: str = "riccati"
    node_limit: int = 200
    time_limit_s: float = 5.0
    sensing_tol: float = 1e-7

    def __post_init__(self):
        s = object.__setattr__
        s(self, "sensing", as_choice("sensing", self.sensing, ("goal-prior", "coupled")))
        s(self, "formulation", as_choice("formulation", self.formulation, ("separate", "one-hot")))
        s(self, "integer", as_choice("integer", self.integer, ("exact", "round", "relaxed")))
        if not isinstance(self.mip_solver, str):
            raise ConfigError(f"expected a solver name, got {self.mip_solver!r}", "mip_solver")
        s(self, "k_min", as_int("k_min", self.k_min, minimum=1))
        if self.k_max is not None:
            s(self, "k_max", as_int("k_max", self.k_max, minimum=self.k_min))
        if self.budget is not None:
            s(self, "budget", as_int("budget", self.budget, minimum=1))
        s(self, "horizon", as_int("horizon", self.horizon, minimum=1, maximum=500))
        s(
            self,
            "objective",
            as_choice("objective", self.objective, ("efe", "certainty_equivalent")),
        )
        s(self, "backend", as_choice("backend", self.backend, ("clarabel", "cvxpy")))
        tw = self.terminal_weight
        if isinstance(tw, str):
            as_choice("terminal_weight", tw, ("none", "dare"))
        else:
            s(self, "terminal_weight", tuple(map(tuple, as_pd_matrix("terminal_weight", tw, NX))))
        for name in ("a_max", "alpha_max", "da_max", "dalpha_max", "v_rho_max"):
            s(self, name, _opt_positive(name, getattr(self, name)))
        if self.rho_min is not None:
            s(self, "rho_min", as_positive("rho_min", self.rho_min, allow_zero=True))
        s(self, "tol", as_positive("tol", self.tol))
        s(self, "max_iter", as_int("max_iter", self.max_iter, minimum=1))

    @property
    def input_box(self) -> np.ndarray | None:
        """``[a_max, alpha_max]`` with ``inf`` for an unset side, or None if neither is set."""
        if self.a_max is None and self.alpha_max is None:
            return None
        return np.array([self.a_max or np.inf, self.alpha_max or np.inf])

    @property
    def rate_box(self) -> np.ndarray | None:
        if self.da_max is None and self.dalpha_max is None:
            return None
        return np.array([self.da_max or np.inf, self.dalpha_max or np.inf])


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Raw result of one QP solve: ``u`` (N, 2), planned means (N, 4), status, objective."""

    u: np.ndarray
    mean: np.ndarray
    status: str
    objective: float
    solve_time_s: float
    iterations: int
    update_time_s: float = 0.0
    reported_time_s: float = math.nan  # Clarabel's self-reported solve time (cvxpy backend)
    violation: float = math.nan  # largest constraint violation of the returned point
    k: np.ndarray | None = None  # (N,) subcarriers when the program also chose k (one-hot)


# --------------------------------------------------------------------------------------------
# Problem data (shared by both backends)
# --------------------------------------------------------------------------------------------
class _Data:
    """Matrices of the QP that do not change between steps."""

    def __init__(self, scenario: Scenario, opts: EFEOptions):
        d, g = scenario.dynamics, scenario.goal
        self.scenario, self.opts = scenario, opts
        self.N = N = opts.horizon
        self.A, self.B = np.asarray(d.A), np.asarray(d.B)
        self.Q = np.asarray(d.Q)
        self.Qi = np.linalg.inv(d.Q)
        self.Rg = np.asarray(g.R_goal)
        Qf = self.terminal_matrix(scenario, opts)
        self.Qs = [np.asarray(g.Q_goal)] * (N - 1) + [Qf]  # weights of x_1..x_N
        # planned mean mu_tau = Phi_tau m + Gm_tau U  (tau = 1..N), U stacked (2N,)
        self.Phi = np.zeros((N, NX, NX))
        self.Gm = np.zeros((N, NX, NU * N))
        Ak = np.eye(NX)
        for t in range(N):
            Ak = self.A @ Ak
            self.Phi[t] = Ak
            for j in range(t + 1):
                self.Gm[t][:, NU * j : NU * j + NU] = np.linalg.matrix_power(self.A, t - j) @ self.B

    @staticmethod
    def terminal_matrix(scenario: Scenario, opts: EFEOptions) -> np.ndarray:
        tw, g, d = opts.terminal_weight, scenario.goal, scenario.dynamics
        if isinstance(tw, str):
            if tw == "none":
                return np.asarray(g.Q_goal)
            return solve_discrete_are(d.A, d.B, g.Q_goal, g.R_goal)
        return np.asarray(tw, dtype=float)


def _clip_inputs(U: np.ndarray, box, rate, u_prev: np.ndarray) -> np.ndarray:
    """Clip a sequence (N, 2) to the input box and, step by step, to ``u_{t-1} +- rate``.

    The set is never empty when ``u_prev`` is inside the box, so the fallback input always
    respects the actuator and rate limits (not the state constraints).
    """
    out = np.array(U, dtype=float)
    prev = np.asarray(u_prev, dtype=float)
    for t in range(out.shape[0]):
        lo = np.full(NU, -np.inf) if box is None else -box
        hi = np.full(NU, np.inf) if box is None else box
        if rate is not None:
            lo, hi = np.maximum(lo, prev - rate), np.minimum(hi, prev + rate)
        out[t] = np.clip(out[t], lo, np.maximum(lo, hi))
        prev = out[t]
    return out


#: Largest constraint violation with which an ``AlmostSolved`` point is still applied.
INACCURATE_MAX_VIOLATION = 1e-6


class ClarabelQP:
    """The QP assembled once as sparse matrices; per step only values change.

    Variables (deviations ``e_t = x_t - x_des(t)``): ``xi = [e_1..e_N, u_0..u_{N-1}]``.
    For ``efe`` the current state is marginalised out exactly: ``x_1 - A m - B u_0 ~
    N(0, S_1)`` with ``S_1 = A W A' + Q``, so the first transition term is
    ``1/2 |e_1 - B u_0 + c_0|^2_{S_1^-1}`` and only the ``(e_1, u_0)`` block of P depends on
    the belief (``S_1 >= Q`` keeps it as well conditioned as ``Q^-1``; putting ``W^-1`` in P
    instead costs accuracy when ``W`` is small). For ``certainty_equivalent`` the mean
    dynamics are equality rows. Clarabel form:
    ``min 1/2 xi'P xi + q'xi  s.t.  A xi + s = b, s in Zero x Nonneg``.
    """

    def __init__(self, data: _Data):
        import clarabel

        self.d = d = data
        N, efe = d.N, d.opts.objective == "efe"
        self.efe = efe
        self.nxv = NX * N  # number of state variables e_1..e_N
        self.n = n = self.nxv + NU * N
        self.iu = self.nxv  # offset of u_0
        xo = lambda t: NX * (t - 1)  # noqa: E731  (offset of e_t, t = 1..N)
        self.xo = xo
        # the belief-dependent block: (e_1, u_0), and M_0 xi = e_1 - B u_0
        self._J = np.r_[np.arange(NX), self.iu + np.arange(NU)]
        self._M0 = np.hstack([np.eye(NX), -d.B])  # (4, 6)

        P = np.zeros((n, n))
        if efe:
            for t in range(1, N):  # 1/2 |e_{t+1} - A e_t - B u_t + c_t|^2_{Q^-1}
                M = np.zeros((NX, n))
                M[:, xo(t + 1) : xo(t + 1) + NX] = np.eye(NX)
                M[:, xo(t) : xo(t) + NX] = -d.A
                M[:, self.iu + NU * t : self.iu + NU * t + NU] = -d.B
                P += M.T @ d.Qi @ M
        for t in range(1, N + 1):
            i = xo(t)
            P[i : i + NX, i : i + NX] += d.Qs[t - 1]
        for t in range(N):
            i = self.iu + NU * t
            P[i : i + NU, i : i + NU] += d.Rg
        mask = np.triu(P != 0)
        if efe:  # the (e_1, u_0) block pattern, whatever values S_1^-1 takes
            mask[np.ix_(self._J, self._J)] |= np.triu(np.ones((6, 6), dtype=bool))
        cols, rows = np.nonzero(mask.T)  # column-major = CSC order
        self.P_base = P[rows, cols].copy()
        self._P_rows, self._P_cols = rows, cols
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])
        self._P_indptr = indptr
        if efe:  # where the S_1^-1 block entries go in the data vector
            inJ = np.full(n, -1)
            inJ[self._J] = np.arange(6)
            sel = (inJ[rows] >= 0) & (inJ[cols] >= 0)
            self._w_pos = np.nonzero(sel)[0]
            self._w_ij = (inJ[rows[sel]], inJ[cols[sel]])

        # ---- constraints
        eq_rows = []
        if not efe:  # mu_{t+1} - A mu_t - B u_t = 0, mu_0 = m
            for t in range(N):
                M = np.zeros((NX, n))
                M[:, xo(t + 1) : xo(t + 1) + NX] = np.eye(NX)
                if t > 0:
                    M[:, xo(t) : xo(t) + NX] = -d.A
                M[:, self.iu + NU * t : self.iu + NU * t + NU] = -d.B
                eq_rows.append(M)
        self.n_eq = NX * N if not efe else 0
        ineq, self._ineq_kind = [], []
        opts = d.opts

        def mean_row(t, comp):  # linear map xi -> mu_t[comp] (+ Phi m for efe)
            r = np.zeros(n)
            if efe:
                r[self.iu :] = d.Gm[t - 1][comp]
            else:
                r[xo(t) + comp] = 1.0
            return r

        # input rows: sgn * u_t[c] <= box[c], and sgn * (u_t[c] - u_{t-1}[c]) <= rate[c]
        for kind, lims in (("box", opts.input_box), ("rate", opts.rate_box)):
            if lims is None:
                continue
            for t in range(N):
                for c in range(NU):
                    if not np.isfinite(lims[c]):
                        continue
                    for sgn in (1.0, -1.0):
                        r = np.zeros(n)
                        r[self.iu + NU * t + c] = sgn
                        if kind == "rate" and t > 0:
                            r[self.iu + NU * (t - 1) + c] = -sgn
                        ineq.append(r)
                        self._ineq_kind.append((kind, lims[c], t, c, sgn))
        if opts.rho_min is not None:
            for t in range(1, N + 1):
                ineq.append(-mean_row(t, 0))  # -mu_t[0] <= -rho_min (+ Phi m part)
                self._ineq_kind.append(("state", -opts.rho_min, t, 0, -1.0))
        if opts.v_rho_max is not None:
            for t in range(1, N + 1):
                for sgn in (1.0, -1.0):
                    ineq.append(sgn * mean_row(t, 2))
                    self._ineq_kind.append(("state", opts.v_rho_max, t, 2, sgn))
        self.n_ineq = len(ineq)
        Amat = np.vstack(eq_rows + ineq) if (eq_rows or ineq) else np.zeros((0, n))
        self.A_csc = sp.csc_matrix(Amat)
        self.b = np.zeros(Amat.shape[0])
        # vectorised right-hand side: b = b_const + (rate rows) sgn*u_prev + (state rows) -sgn*ref
        kinds = self._ineq_kind
        off = self.n_eq
        self._b_const = np.array([k[1] for k in kinds], dtype=float)
        r0 = [j for j, k in enumerate(kinds) if k[0] == "rate" and k[2] == 0]
        self._rate0 = (
            np.array(r0, dtype=int) + off,
            np.array([kinds[j][3] for j in r0], int),
            np.array([kinds[j][4] for j in r0]),
        )
        st = [j for j, k in enumerate(kinds) if k[0] == "state"]
        self._state = (
            np.array(st, dtype=int) + off,
            np.array([kinds[j][2] - 1 for j in st], dtype=int),
            np.array([kinds[j][3] for j in st], dtype=int),
            np.array([kinds[j][4] for j in st]),
        )
        self._PhiS = d.Phi.reshape(NX * N, NX)  # stacked planned-mean maps
        self._GS = d.Gm.reshape(NX * N, NU * N)
        cones = []
        if self.n_eq:
            cones.append(clarabel.ZeroConeT(self.n_eq))
        if self.n_ineq:
            cones.append(clarabel.NonnegativeConeT(self.n_ineq))
        self.cones = cones
        self.q = np.zeros(n)
        self.settings = st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False  # required for update()
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = opts.tol
        st.max_iter = opts.max_iter
        self._solver = None
        self._clarabel = clarabel
        # dense copies for the unconstrained fallback solution
        self._A_eq = Amat[: self.n_eq]
        self._prepare()

    def _P(self, data: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self._P_rows, self._P_indptr), shape=(self.n, self.n))

    def _offsets(self, m, xd) -> np.ndarray:
        """``c_tau = x_des(tau+1) - A x_des(tau)`` with ``x_des(0) := m``, flat (4N,)."""
        c = xd.ravel() - self._shiftA @ xd.ravel()
        c[:NX] -= self.d.A @ m
        return c

    def _prepare(self):
        """Per-step linear maps, built once: offsets, q and the objective's constant."""
        d, N, n = self.d, self.d.N, self.n
        self._shiftA = np.kron(np.eye(N, k=-1), d.A)  # (S (x) A) xd = [0, A xd_1, ..]
        self._Qi_blk = np.kron(np.eye(N), d.Qi)
        Mq = np.zeros((n, NX * N))  # q = Mq c for efe: sum_{t>=1} M_t' Q^-1 c_t
        for t in range(1, N if self.efe else 0):
            cols = slice(NX * t, NX * t + NX)
            Mq[self.xo(t + 1) : self.xo(t + 1) + NX, cols] += d.Qi
            Mq[self.xo(t) : self.xo(t) + NX, cols] -= d.A.T @ d.Qi
            Mq[self.iu + NU * t : self.iu + NU * t + NU, cols] -= d.B.T @ d.Qi
        self._Mq = Mq
        self._Qi_blk[:NX, :NX] = 0.0  # the t = 0 offset is weighted by S_1^-1 instead

    def _fill(self, m, W, xd, u_prev):
        """Per-step values: the ``W^-1`` entries of P, q, b and the objective's constant."""
        N = self.d.N
        c = self._offsets(m, xd)
        const = 0.0
        w_vals = None
        if self.efe:
            A = self.d.A
            S1 = A @ W @ A.T + self.d.Q  # S_1 = A W A' + Q
            S1i = np.linalg.inv(S1)
            S1i = 0.5 * (S1i + S1i.T)
            S1iM = S1i @ self._M0  # (4, 6)
            Mw = self._M0.T @ S1iM  # M_0' S_1^-1 M_0
            w_vals = Mw[self._w_ij] + self.P_base[self._w_pos]
            # 1/2 |M_t xi + c_t|^2 with weight S_1^-1 (t = 0) or Q^-1: q = sum_t M_t' W_t c_t
            q = self._Mq @ c
            c0 = c[:NX]
            q[self._J] += S1iM.T @ c0
            self.q = q
            const = 0.5 * float(c @ (self._Qi_blk @ c) + c0 @ S1i @ c0)
        else:
            q = self.q
        b = self.b
        if self.n_eq:
            b[: self.n_eq] = -c  # e_{t+1} - A e_t - B u_t = -c_t
        b[self.n_eq :] = self._b_const
        rows, comp, sgn = self._rate0
        if rows.size:
            b[rows] += sgn * u_prev[comp]
        rows, tt, comp, sgn = self._state
        if rows.size:
            ref = (self._PhiS @ m).reshape(N, NX) if self.efe else xd
            b[rows] -= sgn * ref[tt, comp]
        return w_vals, q, b, const

    def _P_full(self, w_vals) -> np.ndarray:
        P = self.P_base.copy()
        if w_vals is not None:
            P[self._w_pos] = w_vals
        return P

    def reset(self) -> None:
        """Forget the solver (a new one is set up at the next solve)."""
        self._solver = None

    def solve(self, m, W, xd, u_prev) -> QPSolution:
        w_vals, q, b, const = self._fill(m, W, xd, u_prev)
        t0 = time.perf_counter()
        if self._solver is None:
            self._solver = self._clarabel.DefaultSolver(
                self._P(self._P_full(w_vals)), q, self.A_csc, b, self.cones, self.settings
            )
        elif self.efe:  # partial update: only the W^-1 entries of P change
            self._solver.update(P=(self._w_pos, w_vals), q=q, b=b)
        else:
            self._solver.update(q=q, b=b)
        t_upd = time.perf_counter() - t0
        t0 = time.perf_counter()
        sol = self._solver.solve()
        dt = time.perf_counter() - t0
        status = _STATUS.get(str(sol.status), str(sol.status))
        U = np.array(sol.x[self.iu :]).reshape(self.d.N, NU)
        viol = 0.0
        if status != "optimal" and self.A_csc.shape[0]:
            r = self.A_csc @ np.asarray(sol.x) - b  # Zero rows: r = 0; Nonneg rows: r <= 0
            viol = float(
                max(np.abs(r[: self.n_eq]).max(initial=0.0), r[self.n_eq :].max(initial=0.0))
            )
        return QPSolution(
            U,
            self._means(m, U),
            status,
            sol.obj_val + const,
            dt,
            sol.iterations,
            t_upd,
            violation=viol,
        )

    def _means(self, m, U) -> np.ndarray:
        return (self._PhiS @ m + self._GS @ U.ravel()).reshape(self.d.N, NX)

    def unconstrained(self, m, W, xd, u_prev) -> np.ndarray:
        """Optimum without inequality constraints (dense KKT solve), shape (N, 2)."""
        w_vals, q, _, _ = self._fill(m, W, xd, u_prev)
        Pd = self._P(self._P_full(w_vals)).toarray()
        Pd = Pd + np.triu(Pd, 1).T
        if self.n_eq:
            Ae = self._A_eq
            K = np.block([[Pd, Ae.T], [Ae, np.zeros((self.n_eq, self.n_eq))]])
            be = -self._offsets(m, xd)
            xi = np.linalg.solve(K, np.concatenate([-q, be]))[: self.n]
        else:
            xi = np.linalg.solve(Pd, -q)
        return xi[self.iu :].reshape(self.d.N, NU)


class CvxpyQP:
    """The same QP as a cvxpy Problem built once with Parameters (DPP).

    Parameters per step: ``m``, ``chol(W)`` (``efe``), the offsets
    ``c_tau = x_des(tau+1) - A x_des(tau)`` (``x_des(0) := m``), the desired states
    (state bounds of ``certainty_equivalent``) and the last input (rate limits).
    """

    def __init__(self, data: _Data, onehot=None):
        d = self.d = data
        N, opts = d.N, d.opts
        self.m = cp.Parameter(NX, name="m")
        self.c = cp.Parameter((N, NX), name="offsets")
        self.xd = cp.Parameter((N, NX), name="x_des")
        self.u_prev = cp.Parameter(NU, name="u_prev")
        self.U = U = cp.Variable((N, NU), name="u")
        self.E = E = cp.Variable((N, NX), name="e")  # e_tau = x_tau - x_des(tau)
        cons = []
        cost = 0
        efe = opts.objective == "efe"
        if efe:
            self.L = cp.Parameter((NX, NX), name="chol_W")
            z = cp.Variable(NX, name="z")
            prev = self.L @ z  # e_0 = x_0 - m = chol(W) z, z ~ N(0, I)
            cost += 0.5 * cp.sum_squares(z)
            Li = np.linalg.cholesky(d.Qi).T  # Li' Li = Q^-1; sum_squares keeps P parameter-free
            for t in range(N):
                cost += 0.5 * cp.sum_squares(Li @ (E[t] - d.A @ prev - d.B @ U[t] + self.c[t]))
                prev = E[t]
        else:
            cons.append(E[0] == d.B @ U[0] - self.c[0])
            for t in range(N - 1):
                cons.append(E[t + 1] == d.A @ E[t] + d.B @ U[t + 1] - self.c[t + 1])
        for t in range(N):
            cost += 0.5 * cp.quad_form(E[t], d.Qs[t])
            cost += 0.5 * cp.quad_form(U[t], d.Rg)
        # planned means (affine in the parameters and U)
        if efe:
            means, mu = [], self.m
            for t in range(N):
                mu = d.A @ mu + d.B @ U[t]
                means.append(mu)
        else:
            means = [E[t] + self.xd[t] for t in range(N)]
        box = opts.input_box
        if box is not None:
            for ci in range(NU):
                if np.isfinite(box[ci]):
                    cons.append(cp.abs(U[:, ci]) <= box[ci])
        rate = opts.rate_box
        if rate is not None:
            for ci in range(NU):
                if np.isfinite(rate[ci]):
                    cons.append(cp.abs(U[0, ci] - self.u_prev[ci]) <= rate[ci])
                    if N > 1:
                        cons.append(cp.abs(cp.diff(U[:, ci])) <= rate[ci])
        for mu in means:
            if opts.rho_min is not None:
                cons.append(mu[0] >= opts.rho_min)
            if opts.v_rho_max is not None:
                cons.append(cp.abs(mu[2]) <= opts.v_rho_max)
        self.Z = None
        if onehot is not None:  # joint (u, k): one-hot z_tau over k = k_min..k_max
            kvals, costs, budget, integer = onehot
            self.kvals = kvals
            self.Z = Z = cp.Variable((N, kvals.size), name="z", boolean=integer)
            cost += cp.sum(Z @ costs)  # sum_tau J_s(k_tau) = sum_tau c' z_tau
            cons.append(cp.sum(Z, axis=1) == 1)
            if not integer:
                cons.append(Z >= 0)  # relaxation: the simplex (exact for a linear cost)
            if budget is not None:
                cons.append(cp.sum(Z @ kvals) <= budget)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.mip = onehot is not None and onehot[3]
        if self.mip:
            self.solver, self.solver_opts = opts.mip_solver, {}
        else:
            self.solver = cp.CLARABEL
            self.solver_opts = {
                "tol_gap_abs": opts.tol,
                "tol_gap_rel": opts.tol,
                "tol_feas": opts.tol,
                "max_iter": opts.max_iter,
            }

    def reset(self) -> None:
        """Nothing to forget: every solve is cold (``warm_start=False``)."""

    def solve(self, m, W, xd, u_prev) -> QPSolution:
        d = self.d
        self.m.value = m
        prev = np.vstack([m[None, :], xd[:-1]])
        self.c.value = xd - prev @ d.A.T
        self.xd.value = xd
        self.u_prev.value = u_prev
        if d.opts.objective == "efe":
            self.L.value = np.linalg.cholesky(W)
        t0 = time.perf_counter()
        try:
            # no warm start: a solve must not depend on the previous one (reproducibility)
            self.problem.solve(solver=self.solver, warm_start=False, **self.solver_opts)
            status = self.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        dt = time.perf_counter() - t0
        status = "optimal" if status == cp.OPTIMAL else str(status)
        if self.U.value is None:
            U = np.full((d.N, NU), np.nan)
            obj = math.nan
        else:
            U = np.array(self.U.value)
            obj = float(self.problem.value)
        means = np.einsum("tij,j->ti", d.Phi, m) + np.einsum("tij,j->ti", d.Gm, U.ravel())
        k = None
        if self.Z is not None and self.Z.value is not None:
            k = self.kvals[np.argmax(self.Z.value, axis=1)]
        stats = self.problem.solver_stats
        reported = stats.solve_time if stats is not None and stats.solve_time else math.nan
        iters = stats.num_iters if stats is not None and stats.num_iters else 0
        viol = 0.0
        if status != "optimal" and self.U.value is not None:
            viol = max(
                (float(np.max(c.violation())) for c in self.problem.constraints), default=0.0
            )
        return QPSolution(
            U, means, status, obj, dt, iters, k=k, reported_time_s=reported, violation=viol
        )


@register
class EFEPlanner(Planner):
    """N-step EFE / certainty-equivalent planner (QP solved by Clarabel)."""

    type_name = "efe"
    Options = EFEOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        o = self.options
        K = scenario.sensing.K
        self.k_max = K if o.k_max is None else o.k_max
        if self.k_max > K or o.k_min > self.k_max:
            raise ConfigError(
                f"expected 1 <= k_min <= k_max <= K = {K}, got k_min = {o.k_min},"
                f" k_max = {self.k_max}",
                field="k_max",
            )
        kvals = np.arange(o.k_min, self.k_max + 1)
        if o.budget is not None:
            if o.sensing == "goal-prior" and o.formulation != "one-hot":
                raise ConfigError(
                    "a budget needs sensing = 'coupled' or formulation = 'one-hot'"
                    " (the goal-prior rule alone cannot share a budget)",
                    "budget",
                )
            if o.budget < o.k_min * o.horizon:
                raise ConfigError(
                    f"infeasible budget: {o.budget} < k_min * horizon = {o.k_min * o.horizon}",
                    field="budget",
                )
        data = _Data(scenario, o)
        if o.formulation == "one-hot":
            if o.sensing != "goal-prior":
                raise ConfigError(
                    "the one-hot formulation is for sensing = 'goal-prior'", field="formulation"
                )
            if o.backend != "cvxpy":
                raise ConfigError(
                    "formulation = 'one-hot' is a joint cvxpy program: set backend = 'cvxpy'",
                    field="formulation",
                )
            if o.integer == "exact" and o.mip_solver not in cp.installed_solvers():
                raise ConfigError(
                    f"mixed-integer solver {o.mip_solver!r} is not installed (installed:"
                    f" {', '.join(cp.installed_solvers())}); `pip install pyscipopt` for SCIP",
                    field="mip_solver",
                )
            if o.budget is not None and o.integer != "exact":
                raise ConfigError(
                    "with a budget the one-hot simplex relaxation is not exact"
                    " (it can split z between two k): use integer = 'exact'",
                    field="integer",
                )
            costs = np.asarray(scenario.sensing_cost(kvals), dtype=float)
            self.qp = CvxpyQP(data, onehot=(kvals, costs, o.budget, o.integer == "exact"))
        else:
            self.qp = ClarabelQP(data) if o.backend == "clarabel" else CvxpyQP(data)
        # the unconstrained fallback always uses the fast assembly
        self._fallback = self.qp if isinstance(self.qp, ClarabelQP) else ClarabelQP(data)
        js = scenario.sensing_cost(kvals)
        self._k_star = int(kvals[np.argmin(js)])  # goal-prior rule within [k_min, k_max]
        self.sensing = None
        if o.sensing == "coupled":
            from .sensing import CoupledSensing

            self.sensing = CoupledSensing(
                scenario,
                o.horizon,
                k_min=o.k_min,
                k_max=self.k_max,
                budget=o.budget,
                integer=o.integer,
                bound=o.bound,
                stage_Q=scenario.goal.Q_goal,
                stage_R=scenario.goal.R_goal,
                terminal_Q=data.Qs[-1],
                node_limit=o.node_limit,
                time_limit_s=o.time_limit_s,
                tol=o.sensing_tol,
            )
        self._u_prev = np.zeros(NU)
        self._solver_name = (
            "clarabel" if isinstance(self.qp, ClarabelQP) else f"cvxpy+{self.qp.solver}"
        )
        self._xd = scenario.desired(np.arange(scenario.steps + self.options.horizon + 2))

    def _desired(self, step: int) -> np.ndarray:
        """``x_des(step+1 .. step+N)``, shape (N, 4), from a table built once."""
        N = self.options.horizon
        if step + N + 1 > self._xd.shape[0]:
            self._xd = self.scenario.desired(np.arange(2 * (step + N + 1)))
        return self._xd[step + 1 : step + N + 1]

    def reset(self, rng=None):
        super().reset(rng)
        self.qp.reset()  # a run must not depend on the runs before it
        self._u_prev = np.zeros(NU)

    def plan(self, belief: Belief, step: int) -> Plan:
        N = self.options.horizon
        xd = self._desired(step)
        m, W = belief.mean, belief.cov
        sol = self.qp.solve(m, W, xd, self._u_prev)
        status, U = sol.status, sol.u
        finite = bool(np.all(np.isfinite(U)))
        if status == "optimal_inaccurate" and finite and sol.violation <= INACCURATE_MAX_VIOLATION:
            status = "inaccurate"  # Clarabel's reduced tolerances met and feasible: apply it
        elif status != "optimal" or not finite:
            o = self.options
            U = _clip_inputs(
                self._fallback.unconstrained(m, W, xd, self._u_prev),
                o.input_box,
                o.rate_box,
                self._u_prev,
            )
            status = f"fallback:{status}"
        self._u_prev = U[0].copy()
        objective, solve_time = sol.objective, sol.solve_time_s
        bound = gap = math.nan
        nodes = 0
        info = {
            "planned_mean": sol.mean,
            "iterations": sol.iterations,
            "update_time_s": sol.update_time_s,
            "clarabel_reported_time_s": sol.reported_time_s,
        }
        if self.sensing is not None:  # the sensing block shares no variable with u
            res = self.sensing.solve(W)
            kseq = np.rint(res.k).astype(int)  # "relaxed" plans real k: apply the nearest
            solve_time += res.solve_time_s
            bound, gap, nodes = res.bound, res.gap, res.nodes
            info.update(
                sensing_objective=res.objective,
                sensing_status=res.status,
                relaxed_k=np.sqrt(res.relaxed_s),
                sensing_fallbacks=res.fallbacks,
            )
            if status == "optimal" and res.status != "optimal":
                status = f"sensing:{res.status}"
        elif sol.k is not None:
            kseq = sol.k
        else:
            kseq = np.full(N, self._k_star)
        return Plan(
            u=U[0],
            k_next=kseq[0],
            u_sequence=U,
            k_sequence=kseq,
            status=status,
            objective=objective,
            solver=self._solver_name,
            solve_time_s=solve_time,
            bound=bound,
            gap=gap,
            nodes=nodes,
            info=info,
        )
