r"""The certified relaxations of a node of the fleet program (:mod:`.program`).

design.md, section "Fleet". A node is a box ``k in [k_l, k_h]`` over the flat vector of
every UAV's schedule (index ``i N + tau``), with the slot rows ``sum_i k_{i,tau} <= b``.

Relaxation of a node ``k in [k_l, k_h]``, in ``k``: the trace part ``T_i`` of ``f_i`` is
convex and non-increasing in ``s``, and ``q(k) = (k_l + k_h) k - k_l k_h >= k^2`` on the
box, so

.. math::

    \tilde f_i(k) = T_i(q(k)) + \sum_\tau \tilde J_{i,\tau}(k_\tau) \le f_i(k^2),

convex in ``k``, with the slot rows linear and exact (``FleetObjective.k_relaxed``; a
coordinate with ``k_l = 0`` is relaxed on ``[1, k_h]`` with ``J`` lowered and its budget use
by 1). Newton steps on the flat vector, each a QP (block-diagonal Hessian, box, slot rows)
solved by DAQP. The certified bound is the Lagrangian with the QP's slot prices
``mu >= 0``:

.. math::

    \tilde f(\hat k) + \min_{x \in box} (g + C^\top \mu)^\top (x - \hat k)
    - \mu^\top (r - C \hat k) \le \min_X \tilde f,

valid for any ``mu >= 0`` (weak duality and convexity) and separable over UAVs.

The relaxation by slot prices (``exact``; :meth:`FleetRelaxations._relax_price`) dualizes the
slot rows in ``s`` itself: for prices ``mu >= 0`` every UAV's program
``min T_i(s_i) + sum_tau psi(s_{i,tau})`` is convex and uncoupled, ``psi`` a convex
underestimator of ``J(s) + mu_tau sqrt(s)`` (convex up to ``(4 beta / mu)^2``,
``FleetObjective.price_terms``), and the sum of their certified bounds minus ``mu' b`` is a
bound of the node. With budget to spare at the root, every UAV's own program is solved first
(:meth:`.program.FleetSensing._solve_separately`).
"""

from __future__ import annotations

import math
import time

import daqp
import numpy as np

from .objective import _Rows

__all__ = ["FleetRelaxations"]

# nodes between two runs of a relaxation that has stopped winning (FleetSensing.relax)
_PROBE = 8
# widest k-interval on which the relaxation in k tries the curvature certificate
_CURV_WIDTH = 12


def _feasible_start(x, lo, Crow, rhs):
    """``x`` pulled toward ``lo`` (one common factor) until every row ``Crow x <= rhs``
    holds; ``x`` itself if it already does."""
    over = Crow @ (x - lo)
    room = rhs - Crow @ lo
    if np.any(over > room):
        theta = np.min(np.where(over > room, room / np.where(over > 0, over, 1.0), 1.0))
        x = lo + max(0.0, theta) * (x - lo)
    return x


def _block_hessian(Hb, fixed):
    """The (M N, M N) Hessian of a fleet objective from its per-UAV blocks ``Hb`` (M, N, N)
    (the UAVs share no variable), with the rows and columns of ``fixed`` zeroed."""
    M, N = Hb.shape[0], Hb.shape[1]
    H = np.zeros((M * N, M * N))
    for i in range(M):
        H[i * N : (i + 1) * N, i * N : (i + 1) * N] = Hb[i]
    H[fixed, :] = 0.0
    H[:, fixed] = 0.0
    return H


class FleetRelaxations:
    """The relaxations of a node, as methods of :class:`~.program.FleetSensing` (this class
    is its base): they read the program's ``obj``, ``M``, ``N``, ``budget``, ``coupling``,
    tolerances and options, and keep the search's warm starts and statistics (the slot
    prices ``_mu``, ``_mu_s``, ``_mu_p``, the price cache, which relaxation has been
    winning) that :meth:`~.program.FleetSensing.reset` clears.
    """

    def relax(self, Ws, kl, kh, s0=None, mu0=None, root=False):
        """Certified bound of the node ``[kl, kh]`` (flat (M N,)) -> ``(s, bound, status,
        seconds)``: the largest of the relaxations' bounds (by slot prices, in ``s`` and in
        ``k``; module docstring); ``s`` the point of the winning one (of the one in ``k``
        when that ran and the one in ``s`` won; 0 on skipped coordinates). When the point in
        ``s`` meets the true slot rows ``sum_i sqrt(s_{i,tau}) <= b`` it is the continuous
        optimum, and nothing else runs.

        Within one search, a relaxation that has not given the largest bound on any of the
        last nodes is skipped, except on probe nodes (every ``_PROBE``-th, the interval
        doubling, up to 8 times, while probes confirm the winners): the bound is then the
        others', as certified."""
        self._nrelax += 1
        self._fits = False
        probe = root or self._nrelax >= self._next_probe or len(self._wins) < _PROBE
        if probe and not root and len(self._wins) >= _PROBE:
            # a probe that confirms the winners doubles the interval to the next one
            self._probe_gap = min(self._probe_gap * 2, 8 * _PROBE)
            self._next_probe = self._nrelax + self._probe_gap
        before = set(self._wins)
        out = {}
        dt = 0.0
        for name in ("s", "price", "k"):
            if name == "price" and not self._use_price:
                continue
            if not (probe or name in self._wins):
                continue
            if name == "price":
                mu_p = self._mu_p if self._mu_p is not None else mu0
                iters = self._price_iters_root if root else self._price_iters
                r = self._relax_price(Ws, kl, kh, s0, mu_p, iters)[:4]
            elif name == "s":
                r = self._relax_s(Ws, kl, kh, s0, self._mu_s)
            else:
                r = self._relax_k(Ws, kl, kh, s0, mu0)
            dt += r[3]
            if r[0] is None:  # not applicable on this node
                continue
            if r[1] == math.inf:
                return r[0], r[1], r[2], dt
            out[name] = r
            if name == "s" and r[2] == "optimal":
                use = np.sqrt(np.maximum(r[0], 0.0)).reshape(self.M, self.N).sum(axis=0)
                if np.all(use <= self.budget * (1 + 1e-12)):
                    self._fits = True
                    return r[0], r[1], r[2], dt
        if not out:  # every recorded winner inapplicable here (skips): the one in k
            r = self._relax_k(Ws, kl, kh, s0, mu0)
            return r[0], r[1], r[2], dt + r[3]
        self._points = [r[0] for r in out.values()]
        win = max(out, key=lambda n: out[n][1])
        if len(out) > 1:
            self._wins.append(win)
            if win not in before:
                self._probe_gap = _PROBE
                self._next_probe = self._nrelax + _PROBE
        pt = out["k"] if win == "s" and "k" in out else out[win]
        return pt[0], out[win][1], pt[2], dt

    def _relax_k(self, Ws, kl, kh, s0=None, mu0=None):
        """The relaxation in ``k`` (module docstring) -> ``(s, bound, status, seconds)``,
        ``s = k^2`` of its point (0 on skipped coordinates)."""
        t0 = time.perf_counter()
        M, N, b = self.M, self.N, float(self.budget)
        skip_fixed = kh == 0
        zero = kl == 0  # the skip is in the node: budget use relaxed to k - 1 >= 0
        lo = np.where(skip_fixed, 1.0, np.maximum(kl, 1.0))
        hi = np.where(skip_fixed, 1.0, kh)
        least = np.where(zero, 0.0, lo).reshape(M, N).sum(axis=0)
        if np.any(least > b + 1e-9 * max(1.0, b)):
            return np.where(skip_fixed, 0.0, lo**2), math.inf, "infeasible", 0.0
        rhs = b + zero.reshape(M, N).sum(axis=0)  # sum_i k_{i,tau} <= rhs_tau
        # a slot with no room left pins its coordinates at their lower ends: fixed, so that
        # the QP never sees a row that is active together with all its bounds
        full = rhs - lo.reshape(M, N).sum(axis=0) <= 1e-12 * max(1.0, b)
        if full.any():
            hi = np.where(np.tile(full, M), lo, hi)
        Kl, Kh = lo.reshape(M, N), hi.reshape(M, N)
        skip_open = (zero & ~skip_fixed).reshape(M, N)
        shift = None
        if skip_open.any():
            jl = self.obj.J((Kl**2)[:, None, :])[:, 0]
            jh = self.obj.J((Kh**2)[:, None, :])[:, 0]
            shift = np.where(skip_open, np.maximum(0.0, np.maximum(jl, jh)), 0.0)
        chords = ((Kh - Kl) == 1) & ~zero.reshape(M, N)
        sk = skip_fixed.reshape(M, N) if skip_fixed.any() else None
        Crow = self.coupling.rows
        if s0 is None:
            s0 = np.repeat(self.obj.beta / self.obj.alpha, N)
        k0 = np.clip(np.sqrt(np.maximum(np.asarray(s0, float), 1.0)), lo, hi)
        k = _feasible_start(k0, lo, Crow, rhs)
        fixed = hi <= lo
        exact, gam = self._curvature_choice(Ws, k, kl, kh, Kl, Kh, fixed, sk)

        def evaluate(kvec, hess):
            k2 = kvec.reshape(M, N)
            if not hess:
                f, _ = self.obj.k_relaxed(Ws, k2, Kl, Kh, sk, shift, chords, exact, gam)
                return float(f.sum()), None, None
            f, g, Hb = self.obj.k_relaxed_h(Ws, k2, Kl, Kh, sk, shift, chords, exact, gam)
            return float(f.sum()), np.where(fixed, 0.0, g.reshape(-1)), _block_hessian(Hb, fixed)

        k, best_lb, status, mu = self._projected_newton(evaluate, k, lo, hi, fixed, Crow, rhs, mu0)
        self._mu = mu
        return np.where(skip_fixed, 0.0, k**2), best_lb, status, time.perf_counter() - t0

    def _relax_price(self, Ws, kl, kh, s0=None, mu0=None, iters=None):
        r"""The Lagrangian relaxation of the slot rows in ``s`` (design.md, "Fleet") ->
        ``(s, bound, status, seconds)``: for prices ``mu >= 0`` (N,), every UAV's

        .. math:: \min_{s_i \in box} T_i(s_i) + \sum_\tau \psi_{i,\tau}(s_{i,\tau}),

        ``psi <= J + mu sqrt(s)`` convex (:meth:`FleetObjective.price_terms`), is a convex
        program without coupling (all UAVs in one projected-Newton loop, block-diagonal
        Hessian), and the sum of the certified bounds of these programs minus ``mu' b`` is
        a lower bound of the node (weak duality). The prices start at ``mu0`` and take
        ``iters`` dual Newton steps (the slot use's sensitivity to the prices from the
        UAVs' Hessians); the best bound is kept. Coordinates that may be skipped
        (``kl = 0 < kh``) are not handled: bound ``-inf``."""
        t0 = time.perf_counter()
        M, N, b = self.M, self.N, float(self.budget)
        iters = self._price_iters if iters is None else iters
        skip_fixed = kh == 0
        if np.any((kl == 0) & (kh > 0)):
            return None, -math.inf, "skipped", time.perf_counter() - t0, mu0
        klo = np.where(skip_fixed, 1.0, kl)
        khi = np.where(skip_fixed, 1.0, kh)
        least = np.where(skip_fixed, 0.0, klo).reshape(M, N).sum(axis=0)
        if np.any(least > b + 1e-9 * max(1.0, b)):
            return np.where(skip_fixed, 0.0, klo**2), math.inf, "infeasible", 0.0, mu0
        lo, hi = klo**2, khi**2
        Lo, Hi = lo.reshape(M, N), hi.reshape(M, N)
        sk = skip_fixed.reshape(M, N) if skip_fixed.any() else None
        chords = ((khi - klo) == 1).reshape(M, N) & ~skip_fixed.reshape(M, N)
        live = ~skip_fixed.reshape(M, N)
        KL, KH = kl.reshape(M, N), kh.reshape(M, N)
        mu = np.zeros(N) if mu0 is None else np.maximum(np.asarray(mu0, float), 0.0)
        if s0 is None:
            s0 = np.repeat(self.obj.beta / self.obj.alpha, N)
        X = np.clip(np.where(skip_fixed, 1.0, np.asarray(s0, float)), lo, hi).reshape(M, N)
        best = (-math.inf, X.reshape(-1), "optimal", mu)
        # the programs depend on the covariances and information coefficients too
        ctx = hash((np.asarray(Ws, dtype=float).tobytes(), self.obj.a.tobytes()))
        for it in range(iters + 1):
            # every UAV's program depends on its own box and the prices only: cached
            lbs = np.empty(M)
            status = "optimal"
            todo = []
            for i in range(M):
                key = (ctx, i, KL[i].tobytes(), KH[i].tobytes(), mu.tobytes())
                hit = self._price_cache.get(key)
                if hit is None:
                    todo.append(i)
                else:
                    X[i], lbs[i] = hit
            if todo:
                u = np.array(todo)
                xs, lb_u, status = self._price_solve(
                    Ws, u, Lo[u], Hi[u], mu, X[u], chords[u], live[u], sk
                )
                if len(self._price_cache) > 20000:
                    self._price_cache.clear()
                for j, i in enumerate(todo):
                    X[i], lbs[i] = xs[j], lb_u[j]
                    key = (ctx, i, KL[i].tobytes(), KH[i].tobytes(), mu.tobytes())
                    self._price_cache[key] = (xs[j].copy(), float(lb_u[j]))
            lb = float(lbs.sum() - mu.sum() * b)
            if it == iters and lb <= best[0]:
                break
            if lb > best[0]:
                best = (lb, X.reshape(-1).copy(), status, mu)
                if it == iters:
                    break
                step = self._price_step(Ws, X, Lo, Hi, mu, chords, live, sk) - mu
                scale = 1.0
            else:  # no better: back to the best prices, half the step
                scale *= 0.5
                X = best[1].reshape(M, N).copy()
            mu = np.maximum(0.0, best[3] + scale * step)
        lb, x, status, mu = best
        self._mu_p = mu
        return np.where(skip_fixed, 0.0, x), lb, status, time.perf_counter() - t0, mu

    def _price_solve(self, Ws, u, Lo, Hi, mu, X0, chords, live, sk):
        """The priced programs of the UAVs ``u`` (module docstring of
        :meth:`_relax_price`): one projected-Newton loop, then every UAV's certified bound
        ``f_i(x_i) + sum_j min over the box of g_j (y_j - x_j)`` (convexity) -> ``(x (U,
        N), bounds (U,), status)``."""
        N = self.N
        U = u.size
        obj = _Rows(self.obj, u)
        Wu = [Ws[i] for i in u]
        sku = None if sk is None else sk[u]
        MU = np.broadcast_to(mu, (U, N))
        t = obj.price_terms(MU, Lo, Hi, chords)
        lo, hi = Lo.reshape(-1), Hi.reshape(-1)
        fixed = hi <= lo

        def extra(S):
            e, de, d2e, _ = obj.price_eval(MU, S, t, Lo, Hi, chords)
            return np.where(live, e, 0.0), np.where(live, de, 0.0), np.where(live, d2e, 0.0)

        def evaluate(svec, hess):
            S = svec.reshape(U, N)
            e, de, d2e = extra(S)
            if not hess:
                sk1 = None if sku is None else sku[:, None, :]
                f = obj.forward(Wu, S[:, None, :], sk1, None)[0].sum()
                return float(f + e.sum()), None, None
            f, g, Hb = obj.fgh(Wu, S, sku, None)
            Hb = Hb + d2e[:, :, None] * np.eye(N)[None]
            return float(f.sum() + e.sum()), (g + de).reshape(-1), _block_hessian(Hb, fixed)

        x, _, status, _ = self._projected_newton(
            evaluate,
            X0.reshape(-1).copy(),
            lo,
            hi,
            fixed,
            np.zeros((0, U * N)),
            np.zeros(0),
            np.zeros(0),
        )
        S = x.reshape(U, N)
        f, g = obj.fg(Wu, S[:, None, :], None if sku is None else sku[:, None, :])
        e, de, _ = extra(S)
        f = f[:, 0] + e.sum(axis=1)
        g = np.where(live, g[:, 0] + de, 0.0)
        step = np.minimum(g * (Lo - S), g * (Hi - S))
        return S, f + step.sum(axis=1), status

    def _price_step(self, Ws, X, Lo, Hi, mu, chords, live, sk):
        """One dual Newton step of the prices: ``d use / d mu = -sum_i D_i H_i^{-1} D_i``
        over every UAV's free coordinates (``D = 1 / (2 sqrt s)``), ``use`` the slot use of
        the programs' points; projected on ``mu >= 0``."""
        M, N, b = self.M, self.N, float(self.budget)
        MU = np.broadcast_to(mu, (M, N))
        t = self.obj.price_terms(MU, Lo, Hi, chords)
        _, _, Hb = self.obj.fgh(Ws, X, sk, None)
        _, _, d2e, u = self.obj.price_eval(MU, X, t, Lo, Hi, chords)
        Hb = Hb + np.where(live, d2e, 0.0)[:, :, None] * np.eye(N)[None]
        free = (X > Lo * (1 + 1e-9)) & (X < Hi * (1 - 1e-9)) & live
        use = np.where(live, u, 0.0).sum(axis=0)
        Dm = np.zeros((N, N))
        for i in range(M):
            fi = np.flatnonzero(free[i])
            if fi.size == 0:
                continue
            d = 1.0 / (2.0 * np.sqrt(X[i, fi]))
            try:
                Hinv = np.linalg.inv(Hb[i][np.ix_(fi, fi)])
            except np.linalg.LinAlgError:
                continue
            Dm[np.ix_(fi, fi)] += d[:, None] * Hinv * d[None, :]
        Dm += 1e-9 * max(1e-12, float(np.abs(np.diag(Dm)).max())) * np.eye(N)
        return np.maximum(0.0, mu + np.linalg.solve(Dm, use - b))

    def _curvature_choice(self, Ws, k, kl, kh, Kl, Kh, fixed, sk):
        """Per coordinate of the relaxation in ``k``: ``exact`` (M, N), the coordinates
        where ``T_i`` is taken at ``k^2`` itself with the convexifying term ``gam`` (M, N)
        of :meth:`FleetObjective.curvature_gap` (0 where the box certifies convexity),
        instead of at the secant ``q(k)``; (None, None) if there are none. A coordinate
        takes ``k^2`` where ``gam`` is below the slope ``-dT/ds`` at the start point ``k``
        (the secant loses about that slope times ``(k - k_l)(k_h - k)``, the other about
        ``gam`` times the same); either choice gives a valid bound."""
        if self.curvature == "off":
            return None, None
        M, N = self.M, self.N
        kl2, kh2 = kl.reshape(M, N), kh.reshape(M, N)
        # the certificate is loose on wide intervals (design.md): only narrow ones qualify
        width = kh2 - kl2
        cand = (kl2 >= 1) & (width >= 2) & (width <= _CURV_WIDTH) & ~fixed.reshape(M, N)
        if not cand.any():
            return None, None
        gam = self.obj.curvature_gap(Ws, np.where(kh2 == 0, 0.0, kl2), kh2)
        gam = np.where(cand, gam, np.inf)
        if self.curvature == "certified":
            exact = cand & (gam <= 0.0)
        elif self.curvature == "all":
            exact = cand
        else:
            k2 = k.reshape(M, N)
            S = (k2**2)[:, None, :]
            _, g = self.obj.fg(Ws, S, None if sk is None else sk[:, None, :])
            slope = -(g[:, 0] - (self.obj.alpha[:, None] - self.obj.beta[:, None] / k2**2))
            exact = cand & (gam < slope)
        if not exact.any():
            return None, None
        return exact, np.where(exact, gam, 0.0)

    def _node_data(self, kl, kh):
        """Per coordinate: box ``[lo, hi]`` in s, skip-fixed mask, the secant coefficients,
        each slot's right-hand side, and the total J shift of the skip-open coordinates."""
        M, N = self.M, self.N
        skip_fixed = kh == 0
        skip_open = (kl == 0) & (kh > 0)
        klo = np.where(skip_fixed, 1.0, np.maximum(kl, 1.0))
        khi = np.where(skip_fixed, 1.0, kh)
        lo, hi = klo**2, khi**2
        c = np.where(skip_fixed, 0.0, 1.0 / (klo + khi))
        use0 = np.where(skip_fixed | skip_open, 0.0, klo)  # least budget use
        const = use0 - c * lo  # budget use >= const + c s on the node
        r = self.budget - const.reshape(M, N).sum(axis=0)
        shift = 0.0
        if skip_open.any():
            jl = self.obj.J(lo.reshape(M, 1, N))[:, 0].reshape(-1)
            jh = self.obj.J(hi.reshape(M, 1, N))[:, 0].reshape(-1)
            shift = float(np.where(skip_open, np.maximum(0.0, np.maximum(jl, jh)), 0.0).sum())
        return lo, hi, skip_fixed, c, r, shift

    def _relax_s(self, Ws, kl, kh, s0=None, mu0=None):
        """The relaxation in ``s`` (design.md, "Fleet"): ``J`` exact, the slot rows by the
        secant of ``sqrt``; same return values as :meth:`_relax_k`. Exact for the
        continuous program when its point meets the true slot rows."""
        t0 = time.perf_counter()
        M, N = self.M, self.N
        lo, hi, skip_fixed, c, r, shift = self._node_data(kl, kh)
        least = (np.where(skip_fixed | (kl == 0), 0.0, np.maximum(kl, 1.0))).reshape(M, N)
        if np.any(least.sum(axis=0) > self.budget + 1e-9 * max(1.0, self.budget)):
            return np.where(skip_fixed, 0.0, lo), math.inf, "infeasible", 0.0
        # a slot with no room left pins its coordinates at their lower ends (c > 0): fix
        # them, so that the QP never sees a row that is active with all its bounds
        room = (r - (self.coupling.rows * c[None, :]) @ lo) <= 1e-12 * max(1.0, self.budget)
        if room.any():
            pin = np.tile(room, M) & (c > 0)
            hi = np.where(pin, lo, hi)
        sk = skip_fixed.reshape(M, N) if skip_fixed.any() else None
        sep = self.obj.chords(kl.reshape(M, N), kh.reshape(M, N))
        # the slot rows over the flat vector: sum_i c_{i,tau} s_{i,tau} <= r_tau
        Crow = self.coupling.rows * c[None, :]
        if s0 is None:
            s0 = np.repeat(self.obj.beta / self.obj.alpha, N)
        s = _feasible_start(np.clip(np.where(skip_fixed, 1.0, s0), lo, hi), lo, Crow, r)
        fixed = hi <= lo

        def evaluate(svec, hess):
            S2 = svec.reshape(M, N)
            if not hess:
                sk1 = None if sk is None else sk[:, None, :]
                return float(self.obj.forward(Ws, S2[:, None, :], sk1, sep)[0].sum()), None, None
            f, g, Hb = self.obj.fgh(Ws, S2, sk, sep)
            return float(f.sum()), g.reshape(-1), _block_hessian(Hb, fixed)

        s, best_lb, status, mu = self._projected_newton(evaluate, s, lo, hi, fixed, Crow, r, mu0)
        self._mu_s = mu
        out_s = np.where(skip_fixed, 0.0, s)
        return out_s, best_lb - shift, status, time.perf_counter() - t0

    def _projected_newton(self, evaluate, x, lo, hi, fixed, Crow, rhs, mu0):
        """Projected Newton on ``lo <= x <= hi``, ``Crow x <= rhs`` (the slot rows) from a
        feasible ``x`` -> ``(x, best Lagrangian bound, status, slot prices)``. ``evaluate(x,
        hess)`` gives ``f`` and, with ``hess``, the gradient and the block Hessian (zero on
        the ``fixed`` coordinates). Each step solves the box- and row-constrained Newton QP;
        its row multipliers are the prices of the bound; an Armijo search keeps ``x``
        feasible. Stops when the bound certifies ``f`` to ``_rtol``."""
        n, N = x.size, Crow.shape[0]
        mu = np.zeros(N) if mu0 is None else np.maximum(np.asarray(mu0, float), 0.0)
        best_lb = -math.inf
        A = np.vstack([np.eye(n), Crow])
        bl = np.concatenate([np.zeros(n), np.full(N, -1e30)])
        status = "optimal"
        for _ in range(60):
            f, g, H = evaluate(x, True)
            best_lb = max(best_lb, self._lagrangian_bound(f, g, x, lo, hi, Crow, rhs, mu))
            if f - best_lb <= self._rtol * (1.0 + abs(f)):
                break
            Hq = H.copy()
            Hq[fixed, fixed] = 1.0
            g = np.where(fixed, 0.0, g)
            Hq += 1e-12 * max(1.0, float(np.abs(np.diag(Hq)).max())) * np.eye(n)
            # x is feasible (kept so by the line search): clip rounding below zero
            bu = np.concatenate([hi - x, np.maximum(rhs - Crow @ x, 0.0)])
            bl[:n] = lo - x
            bu[:n][fixed] = 0.0
            bl[:n][fixed] = 0.0
            d, lam, ok = self._qp(Hq, g, A, bu, bl)
            if not ok:
                status = "qp_failed"
                break
            mu_qp = np.maximum(lam[n:], 0.0)
            lb = self._lagrangian_bound(f, g, x, lo, hi, Crow, rhs, mu_qp)
            if lb > best_lb:
                best_lb, mu = lb, mu_qp
            pred = float(g @ d)
            if pred > -1e-15 * (1.0 + abs(f)):
                break
            t = 1.0
            for _ls in range(30):
                xt = np.clip(x + t * d, lo, hi)
                if evaluate(xt, False)[0] <= f + 1e-4 * t * pred:
                    break
                t *= 0.5
            else:
                break
            x = xt
        return x, best_lb, status, mu

    @staticmethod
    def _lagrangian_bound(f, g, s, lo, hi, Crow, r, mu) -> float:
        r"""Certified lower bound with slot prices ``mu >= 0`` (N,):
        :math:`f(\hat s) + \min_{x \in [lo, hi]} (g + C^\top\mu)^\top (x - \hat s)
        - \mu^\top (r - C \hat s)`, which is at most
        :math:`f(\hat s) + \min_{x \in X} g^\top (x - \hat s)` (weak duality), itself at most
        ``min_X f`` by convexity; it separates over coordinates (so over UAVs)."""
        gl = g + Crow.T @ mu
        x = np.where(gl > 0, lo, hi)
        return float(f + gl @ (x - s) - mu @ (r - Crow @ s))

    def _qp(self, H, g, A, bu, bl):
        """``min 1/2 d'Hd + g'd`` s.t. ``bl <= A d <= bu`` by DAQP -> ``(d, lam, ok)``."""
        sense = np.zeros(A.shape[0], dtype=np.int32)
        x, _, flag, info = daqp.solve(H, g, A, bu, bl, sense, primal_tol=1e-12)
        x = np.asarray(x, dtype=float)
        ok = int(flag) in (1, 2) and np.all(np.isfinite(x))
        return x, np.asarray(info["lam"], dtype=float), ok
