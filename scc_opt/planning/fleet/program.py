r"""The fleet's coupled sensing program: every UAV's schedule as one flat integer vector.

design.md, section "Fleet". With ``M`` UAVs, horizon ``N``, the flat vector
``k = (k_{1,1..N}, .., k_{M,1..N})`` (index ``i N + tau``) and ``s = k^2``:

.. math::

    \min_k \sum_{i=1}^M f_i(s_i) \quad\text{s.t.}\quad
    \sum_i k_{i,\tau} \le b \ (\tau = 1..N), \qquad
    k_{i,\tau} \in \{1..K\} \ (\text{or } \{0..K\} \text{ with allow\_skip}),

``f_i`` the coupled sensing objective of UAV ``i`` (its own ``A, Q``, LQG weights
``Gamma_{i,tau}``, covariance ``W_i`` and ``a_{i,tau}``; ``k = 0`` a skip,
:mod:`.objective`). The budget rows are :class:`~scc_opt.planning.sensing.coupling.
Coupling` rows, one per slot, and the generic
:func:`~scc_opt.planning.sensing.branch_bound.branch_and_bound` searches the flat vector.

The certified bounds of a node are in :mod:`.relaxations`; this module holds the search:
rounding, local search, the per-UAV route with budget to spare, and the branch and bound.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ...core import clock
from ...core.errors import ConfigError
from ...core.validation import as_choice, as_int, as_positive
from ...model import NX
from ..riccati import finite_horizon_weights
from ..sensing.branch_bound import branch_and_bound
from ..sensing.coupling import Coupling
from .objective import FleetObjective
from .relaxations import _PROBE, FleetRelaxations

__all__ = ["FleetSensing", "FleetSensingResult", "slot_coupling", "FLEET_INTEGER_MODES"]

FLEET_INTEGER_MODES = ("round", "exact")


def slot_coupling(M: int, N: int, budget: float) -> Coupling:
    """``N`` rows over the flat ``M N`` vector: row ``tau`` sums ``k_{i,tau}`` over ``i``."""
    rows = np.zeros((N, M * N))
    for tau in range(N):
        rows[tau, tau::N] = 1.0
    return Coupling(rows, np.full(N, float(budget)))


@dataclass(frozen=True, eq=False)
class FleetSensingResult:
    """Result of :meth:`FleetSensing.solve`.

    Attributes
    ----------
    k : ndarray, shape (M, N)
        Schedules, int; ``k[:, 0]`` is the next slot's allocation.
    objective : float
        ``sum_i f_i`` at ``k``.
    per_uav : ndarray, shape (M,)
        ``f_i`` at ``k_i``.
    bound : float
        Certified lower bound of the program.
    gap : float
        ``objective - bound``.
    status : str
        ``"optimal"``, ``"node_limit"``, ``"time_limit"`` or ``"deadline"``.
    nodes : int
        Relaxations and leaves evaluated (root included).
    solve_time_s : float
        Time inside the relaxations.
    """

    k: np.ndarray
    objective: float
    per_uav: np.ndarray
    bound: float
    gap: float
    status: str
    nodes: int
    solve_time_s: float


class FleetSensing(FleetRelaxations):
    """The fleet program of the module docstring.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The UAVs' scenarios, (M,).
    horizon : int
        ``N``.
    budget : int
        Subcarriers per slot ``b``.
    allow_skip : bool
        ``k = 0`` allowed.
    terminal_Qs : sequence of ndarray (4, 4), optional
        The UAVs' terminal weights (default their ``Q_goal``).
    integer : {"round", "exact"}
    node_limit : int
    time_limit_s : float
    tol : float
        Optimality tolerance of the search, relative (and absolute below 1).
    """

    def __init__(
        self,
        scenarios,
        horizon: int,
        budget: int,
        *,
        allow_skip: bool = False,
        terminal_Qs=None,
        integer: str = "round",
        node_limit: int = 2000,
        time_limit_s: float = 10.0,
        tol: float = 1e-7,
    ):
        self.scenarios = tuple(scenarios)
        self.M = M = len(self.scenarios)
        self.N = N = as_int("horizon", horizon, minimum=1)
        self.K = K = self.scenarios[0].sensing.K
        self.allow_skip = bool(allow_skip)
        self.k_min = 0 if self.allow_skip else 1
        self.budget = as_int("budget", budget, minimum=1)
        if not self.allow_skip and self.budget < M:
            raise ConfigError(f"infeasible budget: expected >= {M} UAVs", field="budget")
        self.integer = as_choice("integer", integer, FLEET_INTEGER_MODES)
        self.node_limit = as_int("node_limit", node_limit, minimum=1, maximum=10**7)
        self.time_limit_s = as_positive("time_limit_s", time_limit_s)
        self.tol = as_positive("tol", tol, allow_zero=True)
        self.coupling = slot_coupling(M, N, self.budget)
        gammas = []
        self._terminal_Qs = []
        for i, sc in enumerate(self.scenarios):
            dyn, goal = sc.dynamics, sc.goal
            Qf = goal.Q_goal if terminal_Qs is None else terminal_Qs[i]
            self._terminal_Qs.append(np.array(Qf))
            w = finite_horizon_weights(
                np.array(dyn.A),
                np.array(dyn.B),
                np.array(goal.Q_goal),
                np.array(goal.R_goal),
                np.array(Qf),
                N,
            )
            gammas.append(w.gammas)
        self.obj = FleetObjective(self.scenarios, np.stack(gammas))
        # relative gap at which a relaxation stops: tight for the search; for "round" the
        # relaxation only gives the start and the reported bound
        self._rtol = max(1e-12, min(1e-9, 1e-2 * self.tol)) if integer == "exact" else 1e-7
        # which coordinates the relaxation in k takes at k^2 (_curvature_choice): "auto"
        # (where that is the tighter), "certified" (only where the box certifies
        # convexity), "all" (every candidate) or "off" (the secant everywhere); every
        # choice gives a certified bound
        self.curvature = "auto" if self.integer == "exact" else "off"
        self.branching = "error"  # or "fractional" (the most fractional sqrt(s))
        # the Lagrangian relaxation by slot prices (_relax_price) in the search (for one UAV
        # the relaxation in s does better), and its dual Newton steps at the root and at
        # the other nodes
        self._use_price = M > 1
        # "exact" with budget to spare at the root: try every UAV's own program first
        self.decompose = True
        self._subs = None
        self._price_iters_root, self._price_iters = 6, 0
        self._kmax = np.full(M * N, float(K))
        self._kmin = np.full(M * N, float(self.k_min))
        self.reset()

    def reset(self) -> None:
        """Forget the warm starts (the last slot prices, relaxed point and schedule)."""
        self._mu = np.zeros(self.N)
        self._mu_s = np.zeros(self.N)
        self._prev = None
        self._prev_s = None
        self._mu_p = None
        self._wins = deque(maxlen=_PROBE)
        self._price_cache = {}
        self._new_search()

    def _new_search(self) -> None:
        """Start one solve's search: the relaxations' winner statistics, probe schedule,
        priced-program cache and root points (the slot prices are kept as warm starts)."""
        self._wins.clear()
        self._nrelax = 0
        self._probe_gap, self._next_probe = _PROBE, _PROBE
        self._price_cache.clear()
        self._points = []

    def shift_previous(self) -> np.ndarray | None:
        """The last schedule (M, N) shifted by one slot, its last slot repeated (every slot
        meets the budget rows, as the last plan's did), kept as the last schedule; None
        before the first solve."""
        if self._prev is None:
            return None
        self._prev = np.hstack([self._prev[:, 1:], self._prev[:, -1:]]).astype(int)
        return self._prev.copy()

    # ------------------------------------------------------------------ evaluation
    def set_info_coeffs(self, a) -> None:
        """``a_{i,tau}``: a sequence of M scalars or (N,) arrays, or None for every UAV's
        constant."""
        self.obj.set_info_coeffs(a)

    def per_uav(self, Ws, ks) -> np.ndarray:
        """``f_i(k_i)`` for schedules ``ks`` (M, N), (M,)."""
        ks = np.asarray(ks).reshape(self.M, 1, self.N)
        return self.obj.f_int(Ws, ks)[:, 0]

    def _evaluator(self, Ws):
        """``evaluate(K) -> f`` (B,) over flat schedules ``K`` (B, M N): one batched call."""
        M, N = self.M, self.N

        def evaluate(Kf):
            Kf = np.asarray(Kf)
            ks = Kf.reshape(Kf.shape[0], M, N).transpose(1, 0, 2)
            return self.obj.f_int(Ws, ks).sum(axis=0)

        return evaluate

    # ------------------------------------------------------------------ search helpers

    def _solve_separately(self, Ws, t_start, deadline=None):
        """Every UAV's own program (its slot rows ``k_{i,tau} <= b - (M - 1) k_min``,
        implied by the fleet's), solved exactly one UAV at a time -> ``(k (M N,),
        objective, bound, fits, status, nodes, seconds)``. The fleet's feasible set lies
        in the product of these, so the sum of their certified bounds is a lower bound of
        the fleet program; when their schedules together meet the slot rows (``fits``)
        they are its optimum (design.md, "Fleet"), to the sum of their gaps (each UAV's
        relative tolerance is the fleet's divided by ``M``; the search runs on if the sum
        exceeds the fleet's tolerance)."""
        M, N = self.M, self.N
        if self._subs is None:
            bi = self.budget - (M - 1) * self.k_min
            self._subs = [
                FleetSensing(
                    [sc],
                    N,
                    bi,
                    allow_skip=self.allow_skip,
                    terminal_Qs=[self._terminal_Qs[i]],
                    integer="exact",
                    node_limit=self.node_limit,
                    time_limit_s=self.time_limit_s,
                    tol=self.tol / M,
                )
                for i, sc in enumerate(self.scenarios)
            ]
        ks, obj, bound, nodes, secs, status = [], 0.0, 0.0, 0, 0.0, "optimal"
        for i, sub in enumerate(self._subs):
            left = self.time_limit_s - (time.perf_counter() - t_start)
            if left <= 0 or clock.passed(deadline):
                return None
            sub.time_limit_s = left
            sub.set_info_coeffs([self.obj.a[i]])
            r = sub.solve([Ws[i]], deadline=deadline)
            ks.append(r.k[0])
            obj += r.objective
            bound += r.bound
            nodes += r.nodes
            secs += r.solve_time_s
            if r.status != "optimal":
                status = r.status
        k = np.concatenate(ks).astype(int)
        fits = bool(self.coupling.feasible(k[None, :])[0])
        return k, obj, bound, fits, status, nodes, secs

    def _score(self, Ws):
        """Branching score of a node's coordinates at the relaxed point: what rounding
        ``k`` costs in the sensing cost (``J(k^2)``'s curvature in ``k`` times the squared
        distance to the nearest integer, halved), plus what the relaxations lose there: the
        priced cost's convexification ``J + mu sqrt(s) - psi`` (with the search's last
        prices; nothing before any), or, with the relaxation by prices off or on a node
        with a possible skip, the secant's ``-dT/ds (k - k_l)(k_h - k)``."""
        M, N = self.M, self.N
        al, be = self.obj.alpha[:, None], self.obj.beta[:, None]

        def score(s, kl, kh):
            k = np.sqrt(np.maximum(s, 0.0))
            kk = np.maximum(k, 1.0).reshape(M, N)
            skip = (s <= 0).reshape(M, N)
            frac = k - np.floor(k)
            dist = np.minimum(frac, 1 - frac).reshape(M, N)
            err = 0.5 * (2 * al + 2 * be / kk**2) * dist**2
            mu = self._mu_p
            if self._use_price and mu is None:
                pass  # no prices yet (the relaxation in s alone has served): rounding only
            elif self._use_price and not np.any(kl == 0):
                Lo, Hi = (np.maximum(kl, 1.0) ** 2).reshape(M, N), (kh**2).reshape(M, N)
                ch = (kh - kl).reshape(M, N) == 1
                MU = np.broadcast_to(mu, (M, N))
                t = self.obj.price_terms(MU, Lo, Hi, ch)
                S = np.clip(kk**2, Lo, Hi)
                e = self.obj.price_eval(MU, S, t, Lo, Hi, ch)[0]
                err = err + np.maximum(MU * np.sqrt(S) - e, 0.0)
            else:
                _, g = self.obj.fg(
                    Ws, (kk**2)[:, None, :], skip[:, None, :] if skip.any() else None
                )
                slope = np.maximum(-(g[:, 0] - (al - be / kk**2)), 0.0)
                kf = k.reshape(M, N)
                err = err + slope * np.maximum(kf - kl.reshape(M, N), 0.0) * np.maximum(
                    kh.reshape(M, N) - kf, 0.0
                )
            return np.where(skip, 0.0, err).reshape(-1) + 1e-12 * (kh - kl)

        return score

    def _split(self, s, kl, kh, j):
        """Where to split coordinate ``j`` (flat): at ``floor(c)``, ``c = 4 beta / mu`` the
        end of the range where ``J + mu sqrt(s)`` is convex (with the search's prices), if
        the interval reaches past it and the relaxed point lies in it; below, the priced
        relaxation is then exact, above, the chord. None: the default split."""
        mu = self._mu_p
        if mu is None or kl[j] < 1:
            return None
        i, tau = divmod(int(j), self.N)
        if mu[tau] <= 0:
            return None
        c = math.floor(4.0 * self.obj.beta[i] / mu[tau])
        if kl[j] <= c < kh[j] and math.sqrt(max(s[j], 0.0)) <= c + 1:
            return c
        return None

    # ------------------------------------------------------------------ integer search
    def _round(self, evaluate, s, kl, kh):
        """Round ``sqrt(s)`` into the node; a slot over budget is first scaled down
        proportionally (floor, then the largest remainders, within the node), then repaired
        by lowering the coordinate of that slot whose decrement costs least. None if the
        node has no integer point within the budget."""
        M, N, b = self.M, self.N, self.budget
        kr = np.clip(np.sqrt(np.maximum(s, 0.0)), kl, kh)
        k = np.clip(np.rint(kr), kl, kh).astype(int)
        K2, L2, H2 = k.reshape(M, N), kl.reshape(M, N), kh.reshape(M, N)
        R2 = kr.reshape(M, N)
        for tau in np.flatnonzero(K2.sum(axis=0) > b):
            lo_t = L2[:, tau]
            if lo_t.sum() > b:
                return None
            x = lo_t + (R2[:, tau] - lo_t) * (b - lo_t.sum()) / max(
                1e-300, float((R2[:, tau] - lo_t).sum())
            )
            kt = np.clip(np.floor(x), lo_t, H2[:, tau]).astype(int)
            left = b - int(kt.sum())
            for i in np.argsort(-(x - np.floor(x)), kind="stable"):
                if left <= 0:
                    break
                if kt[i] < H2[i, tau]:
                    kt[i] += 1
                    left -= 1
            K2[:, tau] = kt
        k = K2.reshape(-1)
        while True:
            bad = self.coupling.violated(k)
            if bad.size == 0:
                return k
            idx = np.flatnonzero((k > kl) & np.any(self.coupling.rows[bad] > 0, axis=0))
            if idx.size == 0:
                return None
            cand = np.repeat(k[None, :], idx.size, axis=0)
            cand[np.arange(idx.size), idx] -= 1
            k = cand[int(np.argmin(evaluate(cand)))]

    def _local_search(self, Ws, k, fk, max_rounds=500):
        """Best improvement over ``+-1`` moves and same-slot transfers ``(j, tau) -> (i,
        tau)`` (the only pair moves a per-slot budget makes useful). A move changes at most
        two UAVs' objectives and those separately, so every candidate's value comes from
        each UAV's ``f_i(k_i +- e_tau)`` (2N evaluations per UAV, redone only for the UAVs
        a move changes)."""
        M, N, b = self.M, self.N, self.budget
        K2 = np.asarray(k, dtype=int).reshape(M, N).copy()
        lo, hi = self.k_min, self.K
        eye = np.eye(N, dtype=int)
        fv, up, dn = np.empty(M), np.empty((M, N)), np.empty((M, N))

        def refresh(idx):
            idx = np.atleast_1d(idx)
            rows = np.concatenate(
                [K2[idx][:, None, :], K2[idx][:, None, :] + eye, K2[idx][:, None, :] - eye],
                axis=1,
            )  # (U, 2N + 1, N)
            ok = (rows >= lo).all(2) & (rows <= hi).all(2)
            vals = np.where(ok, self.obj.f_int(Ws, np.clip(rows, lo, hi), uavs=idx), np.inf)
            fv[idx], up[idx], dn[idx] = vals[:, 0], vals[:, 1 : N + 1], vals[:, N + 1 :]

        refresh(np.arange(M))
        tol = 1e-14 * max(1.0, abs(float(fv.sum())))
        for _ in range(max_rounds):
            room = K2.sum(axis=0) < b  # (N,) slots with a free subcarrier
            d_up = np.where(room[None, :], up - fv[:, None], np.inf)
            d_dn = dn - fv[:, None]
            # transfers: +1 to i, -1 to j in the same slot (i != j)
            d_tr = (up - fv[:, None])[:, None, :] + (dn - fv[:, None])[None, :, :]
            d_tr[np.arange(M), np.arange(M), :] = np.inf
            best = [float(d_up.min()), float(d_dn.min()), float(d_tr.min())]
            which = int(np.argmin(best))
            if not best[which] < -tol:
                break
            if which == 0:
                i, tau = np.unravel_index(int(np.argmin(d_up)), d_up.shape)
                K2[i, tau] += 1
                refresh(i)
            elif which == 1:
                i, tau = np.unravel_index(int(np.argmin(d_dn)), d_dn.shape)
                K2[i, tau] -= 1
                refresh(i)
            else:
                i, j, tau = np.unravel_index(int(np.argmin(d_tr)), d_tr.shape)
                K2[i, tau] += 1
                K2[j, tau] -= 1
                refresh(np.array([i, j]))
        return K2.reshape(-1), float(fv.sum())

    def solve(self, Ws, deadline=None) -> FleetSensingResult:
        """Plan every UAV's ``k_{t+1..t+N}`` from the covariances ``Ws`` (M, 4, 4).
        ``deadline`` (an absolute :func:`~scc_opt.core.clock.now` time) stops the search of
        ``"exact"`` with its incumbent and certified bound (status ``"deadline"``)."""
        t_start = time.perf_counter()
        Ws = [np.asarray(W, dtype=float).reshape(NX, NX) for W in Ws]
        if len(Ws) != self.M:
            raise ConfigError(f"expected {self.M} covariances, got {len(Ws)}", field="W")
        kl0, kh0 = self._kmin.copy(), self._kmax.copy()
        s_warm = None
        if self._prev_s is not None:
            p2 = self._prev_s.reshape(self.M, self.N)
            s_warm = np.hstack([p2[:, 1:], p2[:, -1:]]).reshape(-1)
        # "round" takes the relaxation in k alone (its point starts the rounding, its bound
        # is the reported one); "exact" the larger of both bounds at every node
        self._new_search()
        relax = self.relax if self.integer == "exact" else self._relax_k
        if self.integer == "exact":
            s_root, root_lb, _, solve_time = self.relax(
                Ws, kl0, kh0, s0=s_warm, mu0=self._mu, root=True
            )
            root_fits = self._fits
            if root_fits:
                self._points = []
        else:
            s_root, root_lb, _, solve_time = relax(Ws, kl0, kh0, s0=s_warm, mu0=self._mu)
        self._prev_s = np.where(s_root > 0, s_root, 1.0)
        evaluate = self._evaluator(Ws)
        # incumbents: the rounded relaxation (with "exact", every root relaxation's point),
        # and the last plan shifted by one slot
        points = [s_root]
        if self.integer == "exact":
            points += [p for p in self._points if p is not s_root]
        starts = [self._round(evaluate, p, kl0, kh0) for p in points]
        if self._prev is not None:
            prev = np.hstack([self._prev[:, 1:], self._prev[:, -1:]]).reshape(-1)
            starts.append(self._round(evaluate, prev.astype(float) ** 2, kl0, kh0))
        starts = [k for k in starts if k is not None]
        vals = [float(evaluate(k[None, :])[0]) for k in starts]
        if self.integer == "exact" and len(starts) > 1:  # local search from every start
            found = [self._local_search(Ws, k, f) for k, f in zip(starts, vals, strict=True)]
            k, fk = min(found, key=lambda kf: kf[1])
        else:
            j = int(np.argmin(vals))
            k, fk = starts[j], vals[j]
            k, fk = self._local_search(Ws, k, fk)
        status, nodes, bound = "optimal", 1, min(root_lb, fk)
        split = None
        # the root's continuous optimum (the relaxation in s) leaves budget to spare
        if self.integer == "exact" and self.M > 1 and self.decompose and root_fits:
            split = self._solve_separately(Ws, t_start, deadline)
        done = (
            split is not None
            and split[3]
            and split[1] - split[2] <= self.tol * max(1.0, abs(split[1]))
        )
        if done:  # the UAVs' own optima fit the slots: the fleet's optimum
            k, fk, bound, _, status, nodes, solve_time = split
            bound = min(bound, fk)
        elif self.integer == "exact":
            if split is not None and split[3] and split[1] < fk:
                k, fk = split[0], split[1]  # a better incumbent for the search
            bb = branch_and_bound(
                kl0,
                kh0,
                (s_root, root_lb),
                (k, fk),
                lambda kl, kh, s: self.relax(Ws, kl, kh, s0=np.where(s > 0, s, 1.0), mu0=self._mu),
                evaluate,
                lambda s, kl, kh: self._round(evaluate, s, kl, kh),
                self.coupling,
                tol=self.tol,
                node_limit=self.node_limit,
                time_limit_s=self.time_limit_s,
                t_start=t_start,
                three_way=True,
                solve_time=solve_time,
                branch_score=None if self.branching == "fractional" else self._score(Ws),
                branch_split=self._split if self._use_price else None,
                deadline=deadline,
            )
            k, fk, bound, status, nodes, solve_time = (
                bb.k,
                bb.objective,
                bb.bound,
                bb.status,
                bb.nodes,
                bb.solve_time_s,
            )
            if split is not None:  # the sum of the UAVs' own bounds is a bound too
                bound = min(fk, max(bound, split[2]))
                nodes += split[5]
        k = np.asarray(k, dtype=int).reshape(self.M, self.N)
        self._prev = k.copy()
        per = self.per_uav(Ws, k)
        return FleetSensingResult(
            k=k,
            objective=float(fk),
            per_uav=per,
            bound=float(bound),
            gap=float(fk - bound),
            status=status,
            nodes=int(nodes),
            solve_time_s=solve_time,
        )
