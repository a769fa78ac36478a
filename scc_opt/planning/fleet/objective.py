r"""The UAVs' coupled sensing objectives, batched over UAVs and schedules, with skips.

design.md, section "Fleet". For UAV ``i`` (its ``Q_i``, LQG weights ``Gamma_{i,tau}``,
information coefficients ``a_{i,tau}``, covariance ``W_i``) and a schedule ``s_i`` (N,)
the objective is that of :class:`~scc_opt.planning.sensing.information.
CovarianceObjective`, with one more case: a slot with ``k = 0`` is *skipped* (no
measurement at all, neither range nor angle), so ``P_tau = M_tau`` and ``J = 0`` there:

.. math::

    P_{i,\tau} = \begin{cases} M_{i,\tau} & \text{skipped} \
    M_{i,\tau} - M_{i,\tau} C^\top (C M_{i,\tau} C^\top + R_i(s_{i,\tau}))^{-1} C M_{i,\tau}
    & \text{else} \end{cases}, \qquad
    f_i(s_i) = \sum_\tau \operatorname{tr}(\Gamma_{i,\tau} P_{i,\tau})
    + [\text{not skipped}]\, J_i(s_{i,\tau}).

A skip is less information than any measurement, so by the monotonicity of the Riccati
recursion the trace part with slot ``tau`` skipped is at least the trace part with any
``s_tau``: this is what makes the fleet relaxation valid on ``k in {0} u [1, k_h]``
(:mod:`.program`). Every evaluation is one batched recursion over all the UAVs asked for
and all their schedules: ``S`` has shape (U, B, N) for U UAVs and B schedules each (the
4x4 algebra of small batches is dominated by numpy's per-call cost, so one call for the
fleet instead of one per UAV is what makes the fleet program fast).
"""

from __future__ import annotations

import numpy as np

from ...core.errors import ConfigError
from ..sensing.information import CSTEP
from ..sensing.kernels import covariance_forward, covariance_gradient

__all__ = ["FleetObjective", "SepTerms"]

# ``s`` of a measurement known exactly (its variance 1 / (a s) far below any covariance)
_KNOWN = 1e14


def _phi(al, be, mu, x):
    """The priced sensing cost ``J(s) + mu sqrt(s)`` without ``J``'s constant."""
    return al * x - be * np.log(x) + mu * np.sqrt(x)


def _dphi(al, be, mu, x):
    """``d/ds`` of :func:`_phi`."""
    return al - be / x + mu / (2.0 * np.sqrt(x))


class SepTerms:
    """Chords of ``J`` on one-step-wide intervals for U UAVs: ``mask``, ``slope``,
    ``icpt`` of shape (U, N); on masked coordinates ``J`` is replaced by
    ``icpt + slope * s`` (design.md, "Branch and bound")."""

    def __init__(self, mask, slope, icpt):
        self.mask, self.slope, self.icpt = mask, slope, icpt


class FleetObjective:
    r"""``f_i``, gradients and Hessians of every UAV (module docstring).

    Parameters
    ----------
    scenarios : sequence of Scenario, (M,)
        Same ``A`` (the fleet's ``dt``) and measurement structure.
    gammas : ndarray, shape (M, N, 4, 4)
        The UAVs' LQG weights.
    """

    def __init__(self, scenarios, gammas):
        self.scenarios = tuple(scenarios)
        self.M = len(self.scenarios)
        self.N = int(gammas.shape[1])
        self.A = np.array(self.scenarios[0].dynamics.A)
        self.Q = np.stack([np.array(sc.dynamics.Q) for sc in self.scenarios])
        self._Q = np.array(self.Q, dtype=float)
        self.gammas = np.array(gammas, dtype=float)  # a writeable copy, for the kernels
        ms = [sc.sensing.measurement_structure() for sc in self.scenarios]
        C = np.asarray(ms[0].C)
        if not (np.all((C == 0) | (C == 1)) and np.all(C.sum(axis=1) == 1)):
            raise ConfigError("the fleet program needs each measurement to read one state", "C")
        self.ik = int(np.argmax(C[ms[0].k_row]))
        self.jf = int(np.argmax(C[ms[0].fixed_row]))
        self.sigma_f2 = np.array([float(m.fixed_variance) for m in ms])
        self._f2 = np.repeat(self.sigma_f2[:, None], self.N, axis=1)  # (M, N), for the kernels
        self.alpha = np.array([float(sc.goal.alpha) for sc in self.scenarios])
        self.beta = np.array([float(sc.goal.beta) for sc in self.scenarios])
        self.set_info_coeffs(None)

    def set_info_coeffs(self, a) -> None:
        """``a_{i,tau}``: None (every UAV's constant), or a sequence of M scalars or (N,)."""
        rows = []
        for i, sc in enumerate(self.scenarios):
            ai = sc.sensing.nominal_info_coeff if a is None or a[i] is None else a[i]
            ai = np.broadcast_to(np.asarray(ai, dtype=float), (self.N,)).copy()
            if not np.all(np.isfinite(ai)) or np.any(ai <= 0):
                raise ConfigError(f"expected positive numbers for UAV {i}", "info_coeff")
            rows.append(ai)
        self.a = np.stack(rows)  # (M, N)
        log_s2 = np.log(self.sigma_f2)
        self.const = self.beta[:, None] * (log_s2[:, None] - np.log(self.a))  # (M, N)

    # ------------------------------------------------------------------ pieces
    def J(self, s, uavs=None):
        """``J_i(s)`` for ``s`` (U, ..., N) of the UAVs ``uavs`` (default all)."""
        u = np.arange(self.M) if uavs is None else np.asarray(uavs)
        shape = (u.size,) + (1,) * (np.ndim(s) - 2) + (self.N,)
        al = self.alpha[u].reshape((u.size,) + (1,) * (np.ndim(s) - 1))
        be = self.beta[u].reshape(al.shape)
        return al * s - be * np.log(s) + self.const[u].reshape(shape)

    def chords(self, kl, kh) -> SepTerms | None:
        r"""Chords of ``J`` on the coordinates whose interval is one step wide and does not
        contain the skip; ``kl``, ``kh`` (M, N)."""
        mask = ((kh - kl) == 1) & (kl >= 1)
        if not mask.any():
            return None
        lo, hi = np.maximum(kl, 1.0) ** 2, np.maximum(kh, 1.0) ** 2
        jl, jh = self.J(lo[:, None, :])[:, 0], self.J(hi[:, None, :])[:, 0]
        slope = np.where(mask, (jh - jl) / np.where(mask, hi - lo, 1.0), 0.0)
        return SepTerms(mask, slope, jl - slope * lo)

    # ------------------------------------------------------------------ recursion
    def _kernel_args(self, Ws, S, skip, u):
        """The compiled kernels' arguments (:mod:`..sensing.kernels`) for schedules ``S``
        (U, B, N) of the UAVs ``u``: rows ``U B``, row ``i B + b`` of UAV ``u[i]``; writeable
        C-contiguous copies of one dtype (complex when ``S`` is), one signature per dtype."""
        U, B, N = S.shape
        dt = np.complex128 if np.iscomplexobj(S) else np.float64
        Sr = np.array(S.reshape(U * B, N), dtype=dt)
        Wc = np.array(Ws, dtype=dt)
        uav = np.repeat(np.asarray(u, dtype=np.int64), B)
        if skip is None:
            sk = np.zeros(Sr.shape, dtype=np.bool_)
        else:
            sk = np.array(skip.reshape(U * B, N), dtype=np.bool_)
            Sr[sk] = 1.0  # a skipped slot's s is not read; keep it finite
        return Wc, Sr, uav, sk

    def forward(self, Ws, S, skip=None, sep: SepTerms | None = None, uavs=None, keep=False):
        """``f`` (U, B) of schedules ``S`` (U, B, N) (real or complex) of the UAVs ``uavs``
        (default all) from their covariances ``Ws`` (M, 4, 4); ``skip`` (U, B, N) bool or
        None; with ``keep`` also ``P_tau`` (N, U B, 4, 4) (``[tau]``: (U B, 4, 4)), from the
        compiled recursion (:func:`..sensing.kernels.covariance_forward`)."""
        f, Ps, _ = self._forward(Ws, S, skip, sep, uavs, keep)
        return f, (Ps if keep else [])

    def _forward(self, Ws, S, skip, sep, uavs, keep):
        """:meth:`forward`'s ``f`` and ``P_tau``, and the kernel arguments it built (for the
        gradient pass of :meth:`fg`)."""
        u = np.arange(self.M) if uavs is None else np.asarray(uavs)
        U, B, N = S.shape
        Ssafe = S if skip is None else np.where(skip, 1.0, S)
        terms = self.J(Ssafe, u)
        if sep is not None:
            sm = sep.mask[u][:, None, :]
            terms = np.where(sm, sep.icpt[u][:, None, :] + sep.slope[u][:, None, :] * Ssafe, terms)
        if skip is not None:
            terms = np.where(skip, 0.0, terms)
        args = Wc, Sr, uav, sk = self._kernel_args(Ws, S, skip, u)
        trace, Ps = covariance_forward(
            Wc, Sr, uav, self.A, self._Q, self.gammas, self.a, self._f2, sk, self.ik, self.jf, keep
        )
        f = terms.sum(axis=2).reshape(U * B) + trace
        return f.reshape(U, B), Ps, args

    def fg(self, Ws, S, skip=None, sep=None, uavs=None):
        """``f`` (U, B) and ``g`` (U, B, N) (``g = 0`` on skipped slots), by reverse mode
        (:func:`..sensing.kernels.covariance_gradient`)."""
        u = np.arange(self.M) if uavs is None else np.asarray(uavs)
        U, B, N = S.shape
        f, Ps, (_, Sr, uav, sk) = self._forward(Ws, S, skip, sep, u, True)
        g = covariance_gradient(
            Ps, Sr, uav, self.A, self.gammas, self.a, self._f2, sk, self.ik, self.jf
        ).reshape(U, B, N)
        Ssafe = S if skip is None else np.where(skip, 1.0, S)
        dJ = self.alpha[u][:, None, None] - self.beta[u][:, None, None] / Ssafe
        if sep is not None:
            dJ = np.where(sep.mask[u][:, None, :], sep.slope[u][:, None, :], dJ)
        g = g + dJ
        if skip is not None:
            g = np.where(skip, 0.0, g)
        return f, g

    def fgh(self, Ws, s, skip=None, sep=None):
        """Every UAV's ``f`` (M,), ``g`` (M, N) and Hessian (M, N, N) at ``s`` (M, N), by
        complex-step differentiation of the gradient (one batched call)."""
        N = self.N
        Sc = np.repeat(s.astype(complex)[:, None, :], N, axis=1)  # (M, N, N)
        Sc[:, np.arange(N), np.arange(N)] += 1j * CSTEP
        sk = None if skip is None else np.repeat(skip[:, None, :], N, axis=1)
        f, g = self.fg(Ws, Sc, sk, sep)
        H = g.imag / CSTEP  # H[i, j, :] = d g_i / d s_j
        H = 0.5 * (H + H.transpose(0, 2, 1))
        return f.real[:, 0].copy(), g.real[:, 0].copy(), H

    # ------------------------------------------------------------------ curvature
    def trace_slope_bound(self, Ws, kl, kh):
        r"""Upper bounds of the trace part's slope ``-dT_i/ds_{i,j}`` over the box
        ``[kl, kh]`` (M, N) (``kl = 0``: the skip is possible, ``kh = 0``: skipped): ``(ap,
        D)`` (M, N) with

        .. math::

            -\partial T_i / \partial s_{i,j} \le \min(ap_{i,j}, 1 / s_{i,j})\, D_{i,j}
            \quad\text{at every } s \text{ of the box},

        ``ap = a_j e' \bar P_j e`` and ``D = \sum_{\tau \ge j} tr(\Gamma_\tau (\bar P_\tau -
        \underline P^{(j)}_\tau))``: ``\bar P`` the covariances of the box's
        least-information corner (every coordinate at ``kl``, skipped where ``kl = 0``),
        ``\underline P^{(j)}`` those of its most-information corner (at ``kh``) with ``r_j``
        (the state the subcarriers measure, ``e``) known exactly at slot ``j``. Proof
        (design.md, "Fleet"): the slope is ``a_j \sum_{\tau \ge j} b_\tau' \Gamma_\tau
        b_\tau`` with ``b_\tau = Cov(x_\tau, r_j | y_{1..\tau})`` (the reverse-mode
        gradient of :meth:`fg`); Gaussian conditioning gives ``b b' = v (P_\tau -
        P^{(j)}_\tau)`` with ``v = Var(r_j | y_{1..\tau}) \le e' P_j e \le 1 / (a_j s_j)``;
        and by the monotonicity of the Riccati recursion (more information never raises a
        covariance) ``P_\tau \le \bar P_\tau`` and ``P^{(j)}_\tau \ge \underline
        P^{(j)}_\tau``."""
        kl = np.asarray(kl, dtype=float)
        kh = np.asarray(kh, dtype=float)
        M, N = kl.shape
        skip = kl <= 0
        s = np.where(skip, 1.0, kl) ** 2
        _, Ps = self.forward(Ws, s[:, None, :], skip[:, None, :] if skip.any() else None, keep=True)
        tr = np.stack([(self.gammas[:, t] * Ps[t]).sum(axis=(1, 2)) for t in range(N)], 1)
        tail = np.cumsum(tr[:, ::-1], axis=1)[:, ::-1]
        pe = np.stack([Ps[t][:, self.ik, self.ik] for t in range(N)], 1)
        # most-information corner, schedule j with r_j known (a measurement of infinite
        # precision): one batched recursion over the N schedules of every UAV
        skh = kh <= 0
        Sh = np.repeat((np.where(skh, 1.0, kh) ** 2)[:, None, :], N, axis=1)  # (M, N, N)
        Sh[:, np.arange(N), np.arange(N)] = _KNOWN
        skh3 = np.repeat(skh[:, None, :], N, axis=1)
        skh3[:, np.arange(N), np.arange(N)] = False
        _, Ph = self.forward(Ws, Sh, skh3 if skh3.any() else None, keep=True)
        trh = np.stack(
            [(np.repeat(self.gammas[:, t], N, axis=0) * Ph[t]).sum(axis=(1, 2)) for t in range(N)],
            1,
        ).reshape(M, N, N)  # [i, j, tau]
        mask = np.arange(N)[None, :] >= np.arange(N)[:, None]  # tau >= j
        tail_h = (trh * mask[None]).sum(axis=2)
        return self.a * pe, np.maximum(tail - tail_h, 0.0)

    def curvature_gap(self, Ws, kl, kh):
        r"""``gamma`` (M, N) that convexifies ``F_i(k) = f_i(k^2)`` on the box ``[kl, kh]``:
        a ``gamma_j >= 0`` with ``-\partial T/\partial s_j \le \alpha + \beta /
        k_j^2 + \gamma_j`` at every point of the box, from :meth:`trace_slope_bound`
        (``inf`` where ``kl < 1``). The k-Hessian of ``F_i`` is ``4 D H_s D + diag(2 g_T +
        2 alpha + 2 beta / k^2)``, ``H_s`` PSD (``T`` is convex in ``s``), so ``F_i(k) -
        \sum_j \gamma_j (k_j - k_{l,j}) (k_{h,j} - k_j)`` is convex on the box and below
        ``F_i`` there; ``gamma = 0`` certifies ``F_i`` itself convex in that coordinate."""
        kl = np.asarray(kl, dtype=float)
        kh = np.asarray(kh, dtype=float)
        ap, tail = self.trace_slope_bound(Ws, kl, kh)  # tail: the D of that method
        al, be = self.alpha[:, None], self.beta[:, None]
        lo = np.maximum(kl, 1.0)
        hi = np.maximum(kh, lo)
        # sup over the box of min(ap, 1/k^2) tail - alpha - beta/k^2 <= either sup
        g1 = ap * tail - al - be / hi**2
        g2 = np.where(tail >= be, (tail - be) / lo**2, (tail - be) / hi**2) - al
        gam = np.maximum(0.0, np.minimum(g1, g2))
        return np.where(kl >= 1, gam, np.inf)

    # ------------------------------------------------------------------ slot prices
    def price_terms(self, mu, lo, hi, chords=None):
        r"""The priced sensing cost of the Lagrangian relaxation of the slot rows
        (design.md, "Fleet"): per coordinate ``phi(s) = J(s) + mu sqrt(s)`` on ``[lo, hi]``
        (in ``s``; every argument (M, N), ``mu`` the slot price of the coordinate), and a
        convex ``psi <= phi`` there. ``phi'' = beta / s^2 - mu / (4 s^{3/2})``, so ``phi`` is
        convex up to ``c^2 = (4 beta / mu)^2`` and concave beyond: ``psi = phi`` up to a
        point ``t``, then the tangent of ``phi`` at ``t``, with ``t`` (below the tangency
        point of the line through ``(hi, phi(hi))``, found by bisection) such that that
        tangent is at most ``phi(hi)``, hence below ``phi`` on ``[t, hi]`` (``phi`` minus
        it is convex from 0 with slope 0 at ``t``, then concave down to a value ``>= 0`` at
        ``hi``). On the ``chords`` coordinates (one-step intervals) ``psi`` is the chord of
        ``phi`` through the two squares, exact at both. Returns ``t`` (inf where ``psi =
        phi``) for :meth:`price_eval`."""
        mu = np.asarray(mu, dtype=float)
        al = np.broadcast_to(self.alpha[:, None], mu.shape)
        be = np.broadcast_to(self.beta[:, None], mu.shape)
        c2 = np.where(mu > 0, (4.0 * be / np.where(mu > 0, mu, 1.0)) ** 2, np.inf)
        need = (hi > c2) & (hi > lo)
        if chords is not None:
            need = need & ~chords
        t = np.full(mu.shape, np.inf)
        if not need.any():
            return t

        def phi(x):
            return _phi(al, be, mu, x)

        def dphi(x):
            return _dphi(al, be, mu, x)

        B = np.where(need, hi, 1.0)
        a_ = np.where(need, lo, 1.0)
        b_ = np.where(need, np.minimum(c2, hi), 1.0)
        # h(x) = phi(B) - (phi(x) + phi'(x)(B - x)) is decreasing on [lo, c^2]; keep h(a_)
        # >= 0 with a margin for rounding
        margin = 1e-12 * (1.0 + np.abs(phi(B)))
        h_lo = phi(B) - phi(a_) - dphi(a_) * (B - a_)
        for _ in range(44):
            mid = 0.5 * (a_ + b_)
            hm = phi(B) - phi(mid) - dphi(mid) * (B - mid)
            up = hm >= margin
            a_ = np.where(up, mid, a_)
            b_ = np.where(up, b_, mid)
        # h(lo) < margin: the tangent at lo passes above phi(hi); then psi is the chord
        # through (lo, phi(lo)) and (hi, phi(hi)) (phi minus the chord is 0 at both ends,
        # its slope at lo positive, convex then concave: >= 0), marked by t < 0
        t = np.where(need, np.where(h_lo >= margin, a_, -1.0), np.inf)
        return t

    def price_eval(self, mu, s, t, lo, hi, chords=None):
        """``psi - J`` (M, N) at ``s`` with its first and second derivatives, and the slot
        use ``u`` (M, N): ``sqrt(s)``, or on the linear pieces the linearization
        (:meth:`price_terms`; ``J`` itself is in :meth:`forward`)."""
        al = self.alpha[:, None]
        be = self.beta[:, None]

        def phi(x):
            return _phi(al, be, mu, x)

        def dphi(x):
            return _dphi(al, be, mu, x)

        def chord(mask, psi, dpsi, d2psi, u):
            """``phi`` and the slot use ``sqrt`` replaced by their chords on ``mask``."""
            l0 = np.where(mask, lo, 1.0)
            h0 = np.where(mask, hi, 2.0)
            sl = (phi(h0) - phi(l0)) / (h0 - l0)
            su = (np.sqrt(h0) - np.sqrt(l0)) / (h0 - l0)
            return (
                np.where(mask, phi(l0) + sl * (s - l0), psi),
                np.where(mask, sl, dpsi),
                np.where(mask, 0.0, d2psi),
                np.where(mask, np.sqrt(l0) + su * (s - l0), u),
            )

        J0 = al * s - be * np.log(s)
        dJ0 = al - be / s
        d2J0 = be / s**2
        rs = np.sqrt(s)
        psi, dpsi = phi(s), dphi(s)
        d2psi = be / s**2 - mu / (4.0 * s * rs)
        u = rs
        fin = np.isfinite(t)
        if fin.any():
            tan = fin & (t > 0)
            ch = fin & (t < 0)
            tt = np.where(tan, t, 1.0)
            lin_t = tan & (s > tt)
            psi = np.where(lin_t, phi(tt) + dphi(tt) * (s - tt), psi)
            dpsi = np.where(lin_t, dphi(tt), dpsi)
            d2psi = np.where(lin_t, 0.0, d2psi)
            u = np.where(lin_t, np.sqrt(tt) + (s - tt) / (2.0 * np.sqrt(tt)), u)
            if ch.any():
                psi, dpsi, d2psi, u = chord(ch, psi, dpsi, d2psi, u)
        if chords is not None and chords.any():
            psi, dpsi, d2psi, u = chord(chords, psi, dpsi, d2psi, u)
        return psi - J0, dpsi - dJ0, d2psi - d2J0, u

    # ------------------------------------------------------------------ k coordinates
    def k_relaxed(self, Ws, k, kl, kh, skip=None, shift=None, chords=None, exact=None, gam=None):
        r"""The relaxation in ``k`` on the box ``[kl, kh]`` (design.md, "Fleet"): every
        argument (M, N), ``k`` real or complex (B = 1 schedule per UAV). Returns ``f`` (M,)
        and ``g`` (M, N) of

        .. math::

            \tilde f_i(k) = T_i(q(k)) + \sum_\tau \tilde J_{i,\tau}(k_\tau), \qquad
            q(k) = (k_l + k_h) k - k_l k_h \ge k^2,

        ``T_i`` the trace part (non-increasing in ``s``, convex), ``\tilde J`` the sensing
        cost ``J(k^2)`` (convex in ``k``) minus ``shift`` (M, N), or on ``chords`` (a mask
        (M, N)) its chord in ``k`` through ``k_l`` and ``k_h``; skipped slots contribute
        neither. ``\tilde f_i \le f_i`` at every integer point of the box and is convex.
        On the ``exact`` coordinates (M, N) bool, ``q = k^2`` itself and ``gam (k - k_l)(k_h
        - k)`` is subtracted (``gam`` of :meth:`curvature_gap`: convex and below ``f_i``
        too).
        """
        w = kl + kh
        q = w * k - kl * kh
        if exact is not None:
            q = np.where(exact, k * k, q)
        Sq = q[:, None, :]
        sk = None if skip is None else skip[:, None, :]
        f, g = self.fg(Ws, Sq, sk)
        qs = q if skip is None else np.where(skip, 1.0, q)
        Jq = self.J(qs[:, None, :])[:, 0]
        dJq = self.alpha[:, None] - self.beta[:, None] / qs
        if skip is not None:
            Jq, dJq = np.where(skip, 0.0, Jq), np.where(skip, 0.0, dJq)
        fT = f[:, 0] - Jq.sum(axis=1)
        gT = (g[:, 0] - dJq) * (w if exact is None else np.where(exact, 2 * k, w))
        if exact is not None and gam is not None:
            gm = np.where(exact, gam, 0.0)
            fT = fT - (gm * (k - kl) * (kh - k)).sum(axis=1)
            gT = gT - gm * (w - 2 * k)
        ks = k if skip is None else np.where(skip, 1.0, k)
        Jk = self.J((ks**2)[:, None, :])[:, 0]
        dJk = (self.alpha[:, None] - self.beta[:, None] / ks**2) * 2 * ks
        if chords is not None and chords.any():
            lo2, hi2 = np.maximum(kl, 1.0), np.maximum(kh, 1.0)
            jl = self.J((lo2**2)[:, None, :])[:, 0]
            jh = self.J((hi2**2)[:, None, :])[:, 0]
            slope = np.where(chords, (jh - jl) / np.where(chords, hi2 - lo2, 1.0), 0.0)
            Jk = np.where(chords, jl + slope * (ks - lo2), Jk)
            dJk = np.where(chords, slope, dJk)
        if shift is not None:
            Jk = Jk - shift
        if skip is not None:
            Jk, dJk = np.where(skip, 0.0, Jk), np.where(skip, 0.0, dJk)
        return fT + Jk.sum(axis=1), gT + dJk

    def k_relaxed_h(self, Ws, k, kl, kh, skip=None, shift=None, chords=None, exact=None, gam=None):
        """:meth:`k_relaxed` with the Hessian (M, N, N) by complex step (one batched call:
        the N perturbed schedules of every UAV are passed as separate UAV rows)."""
        M, N = k.shape
        rep = lambda a: None if a is None else np.repeat(a, N, axis=0)  # noqa: E731
        kc = np.repeat(k.astype(complex), N, axis=0)  # (M N, N)
        kc[np.arange(M * N), np.tile(np.arange(N), M)] += 1j * CSTEP
        big = _Rows(self, np.repeat(np.arange(self.M), N))
        fc, gc = FleetObjective.k_relaxed(
            big,
            np.repeat(np.asarray(Ws), N, axis=0),
            kc,
            rep(kl),
            rep(kh),
            rep(skip),
            rep(shift),
            rep(chords),
            rep(exact),
            rep(gam),
        )
        H = (gc.imag / CSTEP).reshape(M, N, N)
        H = 0.5 * (H + H.transpose(0, 2, 1))
        f = fc.real.reshape(M, N)[:, 0].copy()
        g = gc.real.reshape(M, N, N)[:, 0].copy()
        return f, g, H

    def f_int(self, Ws, ks, uavs=None):
        """Exact ``f`` of integer schedules ``ks`` (U, B, N); ``k = 0`` is a skip."""
        ks = np.asarray(ks, dtype=float)
        skip = ks == 0
        return self.forward(Ws, ks**2, skip if skip.any() else None, uavs=uavs)[0]


class _Rows(FleetObjective):
    """The objective of the UAVs ``idx`` alone, in that order, repeats allowed (rows
    ``idx`` of every per-UAV array; e.g. every UAV ``r`` times for ``np.repeat(np.arange(M),
    r)``)."""

    def __init__(self, base: FleetObjective, idx):  # noqa: D107 - a view, no validation
        idx = np.asarray(idx)
        self.M, self.N = int(idx.size), base.N
        self.A, self.ik, self.jf = base.A, base.ik, base.jf
        for name in ("Q", "_Q", "_f2", "gammas", "sigma_f2", "alpha", "beta", "a", "const"):
            setattr(self, name, getattr(base, name)[idx])  # fancy indexing: writeable copies
