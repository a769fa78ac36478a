r"""The measurement information model of the coupled sensing program.

design.md, sections "Sensing model" and "Coupled sensing". With ``s = k^2`` the measurement
information is linear in ``s``:

.. math::

    R(s_\tau)^{-1} = \operatorname{diag}(a_\tau s_\tau,\ 1/\sigma_\theta^2), \qquad
    J(s_\tau) = \alpha s_\tau - \beta \log s_\tau + \beta(\log\sigma_\theta^2 - \log a_\tau),

with ``a_tau`` the information coefficient of the planned step (a scalar for a constant
channel, one value per step otherwise). The planned measurements produce the posterior
covariances (Kalman covariance recursion, gain form)

.. math::

    P_0 = W, \quad M_\tau = A P_{\tau-1} A^\top + Q, \quad
    P_\tau = M_\tau - M_\tau C^\top (C M_\tau C^\top + R(s_\tau))^{-1} C M_\tau,

and the program's objective is
:math:`f(s) = \sum_\tau \operatorname{tr}(\Gamma_\tau P_\tau(s)) + J(s_\tau)`, convex in ``s``.
All evaluations are batched: ``S`` has shape (M, N) for M schedules.

With an epistemic term (:class:`MapInformation`; design.md, "Channel-map learning") the
objective also gains ``-2 w I(s)``: the expected information gain about the channel map of
the planned SNR readings, ``I(s) = 1/2 log det(I + D^{-1/2} A D^{-1/2})`` with
``A = H Sigma_map H'`` (N, N) along the planned positions and ``D = diag(s_r^2 / k_tau)``,
``k = sqrt(s)``. ``log det(I + A^{1/2} diag(k / s_r^2) A^{1/2})`` is concave and increasing
in ``k`` and ``k = sqrt(s)`` is concave, so ``I`` is concave in ``s`` and ``f`` stays convex:
the relaxations' certificates hold unchanged. ``2 w``: ``f`` is in the units of ``J``, twice
the EFE's nats (its ``-beta log s`` is twice the ambiguity ``1/2 log det R``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ...core.errors import ConfigError
from ...model import NX, Scenario
from .kernels import covariance_forward, covariance_gradient

__all__ = ["CovarianceObjective", "Chords", "MapInformation", "CSTEP"]

CSTEP = 1e-20  # complex-step size (exact to rounding, no cancellation)


@dataclass(frozen=True, eq=False)
class Chords:
    """Chords of ``J`` on one-step-wide intervals (see :meth:`CovarianceObjective.chords`).

    ``mask`` (N,) marks the coordinates replaced by ``icpt + slope * s``.
    """

    mask: np.ndarray
    slope: np.ndarray
    icpt: np.ndarray


@dataclass(frozen=True, eq=False)
class MapInformation:
    """The epistemic term's data (module docstring): ``A = H Sigma_map H'`` (N, N) at the
    planned positions, ``s2`` one subcarrier's reading variance (dB^2), ``weight`` ``w``
    (nats)."""

    A: np.ndarray
    s2: float
    weight: float

    def gain(self, S, grad: bool = False):
        """``I(s)`` (M,) for schedules ``S`` (M, N) (real or complex) and, with ``grad``,
        ``dI/ds`` (M, N) ``= (1 - [M^{-1}]_tt) / (4 s_t)`` with
        ``M = I + q A q``, ``q = (k / s2)^{1/2}``."""
        q = np.sqrt(np.sqrt(S) / self.s2)  # (M, N)
        N = S.shape[1]
        Mm = np.eye(N) + q[:, :, None] * self.A[None, :, :] * q[:, None, :]
        sign, logabs = np.linalg.slogdet(Mm)
        info = 0.5 * (logabs + np.log(sign)) if np.iscomplexobj(Mm) else 0.5 * logabs
        if not grad:
            return info, None
        Minv = np.linalg.inv(Mm)
        diag = np.einsum("mtt->mt", Minv)
        return info, (1.0 - diag) / (4.0 * S)


class CovarianceObjective:
    r"""``f(s)``, its gradient and Hessian for one scenario, horizon and weights.

    Parameters
    ----------
    scenario : Scenario
        Dynamics ``A, Q``, the measurement structure, ``alpha``, ``beta``.
    gammas : ndarray, shape (N, 4, 4)
        The LQG weights ``Gamma_tau`` (:func:`~scc_opt.planning.riccati.finite_horizon_weights`).
    info_coeff : float or ndarray of shape (N,), optional
        ``a_tau`` (default: the model's nominal ``a``).
    aoa_variance : float or ndarray of shape (N,), optional
        Variance of the fixed (angle) measurement per planned step (default: the model's
        nominal ``sigma_theta^2``); differs from it only with ``aoa_scales_with_snr``.
    """

    def __init__(self, scenario: Scenario, gammas: np.ndarray, info_coeff=None, aoa_variance=None):
        dyn, goal = scenario.dynamics, scenario.goal
        self.scenario = scenario
        self.N = int(gammas.shape[0])
        self.A = np.array(dyn.A)
        self.Q = np.array(dyn.Q)
        self.gammas = gammas
        self._gammas1 = np.array(gammas[None], dtype=float)  # for the kernels
        self._Q1 = np.array(self.Q[None], dtype=float)
        ms = scenario.sensing.measurement_structure()
        C = np.asarray(ms.C)
        if not (np.all((C == 0) | (C == 1)) and np.all(C.sum(axis=1) == 1)):
            raise ConfigError(
                "the coupled sensing program needs each measurement to read one state",
                field="C",
            )
        self.ik = int(np.argmax(C[ms.k_row]))  # state read by the k-dependent measurement
        self.jf = int(np.argmax(C[ms.fixed_row]))  # state read by the fixed measurement
        self._nominal_f2 = float(ms.fixed_variance)
        self.alpha = float(goal.alpha)
        self.beta = float(goal.beta)
        self.epistemic: MapInformation | None = None
        self._set_channel(info_coeff, aoa_variance)
        self._warm_up()

    def _warm_up(self) -> None:
        """Load (or, the first time on a machine, compile) the kernels for real and complex
        schedules now, so that no plan pays for it."""
        for dt in (np.float64, np.complex128):
            self.fg(np.eye(NX), np.ones((1, self.N), dtype=dt))

    def _positive(self, v, name):
        if np.ndim(v) == 0:
            v = float(v)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError("expected a positive number", field=name)
            return v
        v = np.asarray(v, dtype=float)
        if v.shape != (self.N,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ConfigError(f"expected {self.N} positive numbers", field=name)
        return v

    def _set_channel(self, info_coeff, aoa_variance) -> None:
        sens = self.scenario.sensing
        a = sens.nominal_info_coeff if info_coeff is None else info_coeff
        self.a = self._positive(a, "info_coeff")
        f2 = self._nominal_f2 if aoa_variance is None else aoa_variance
        self.sigma_f2 = self._positive(f2, "aoa_variance")
        self.const = self.scenario.sensing_cost_s_const(self.a, self.sigma_f2)
        # the compiled kernels' per-UAV arrays, for one UAV (:mod:`.kernels`)
        # (copies: a read-only array would be another signature to compile)
        self._a1 = np.array(np.broadcast_to(self.a, (1, self.N)), dtype=float)
        self._f21 = np.array(np.broadcast_to(self.sigma_f2, (1, self.N)), dtype=float)
        D = np.zeros((NX, NX))
        D[self.jf, self.jf] = 1.0
        self.D_unit = D  # e_j e_j' of the fixed measurement
        self.D_fixed = D / self.f2_at(0)  # C' R^-1 C of the fixed measurement (first step)

    def with_channel(self, info_coeff=None, aoa_variance=None) -> CovarianceObjective:
        """A copy with other ``a_tau`` (and angle variances); the weights are shared."""
        new = copy.copy(self)
        new._set_channel(info_coeff, aoa_variance)
        return new

    def with_epistemic(self, info: MapInformation | None) -> CovarianceObjective:
        """A copy with the epistemic term ``info`` (None: without it)."""
        new = copy.copy(self)
        new.epistemic = info
        return new

    def f2_at(self, tau: int) -> float:
        """The fixed measurement's variance at planned step ``tau``."""
        return self.sigma_f2 if np.ndim(self.sigma_f2) == 0 else float(self.sigma_f2[tau])

    def a_at(self, tau: int) -> float:
        """``a_tau``."""
        return self.a if np.ndim(self.a) == 0 else float(self.a[tau])

    # ------------------------------------------------------------------ separable part
    def J(self, S):
        r"""``J(s_tau) = alpha s - beta log s + beta (log sigma_f2_tau - log a_tau)``."""
        return self.alpha * S - self.beta * np.log(S) + self.const

    def sep_terms(self, S, sep: Chords | None = None):
        """``J(s)`` per coordinate, (M, N), or on chord coordinates the chord of ``J``."""
        terms = self.J(S)
        if sep is not None:
            terms = np.where(sep.mask, sep.icpt + sep.slope * S, terms)
        return terms

    def chords(self, kl, kh) -> Chords | None:
        r"""Chords of ``J`` on the coordinates whose interval is one step wide.

        On ``k in {k_l, k_l + 1}`` the chord through ``(k_l^2, J)`` and ``((k_l+1)^2, J)``
        equals ``J`` at both admissible points and is linear, so replacing ``J`` by it keeps a
        valid, convex relaxation while removing ``J``'s curvature (design.md, "Branch and
        bound"). Returns ``None`` if no interval is one step wide.
        """
        mask = (kh - kl) == 1
        if not mask.any():
            return None
        lo, hi = kl**2, kh**2
        jl = self.J(lo)
        jh = self.J(hi)
        slope = np.where(mask, (jh - jl) / np.where(mask, hi - lo, 1.0), 0.0)
        return Chords(mask, slope, jl - slope * lo)

    # ------------------------------------------------------------------ recursion
    def _kernel_args(self, W, S):
        """``W`` as (1, 4, 4) and ``S`` (M, N) C-contiguous of one dtype (complex when ``S``
        is), every row UAV 0, no skips: the arguments of the compiled kernels
        (:mod:`.kernels`)."""
        dt = np.complex128 if np.iscomplexobj(S) else np.float64
        Sc = np.array(S, dtype=dt)  # a writeable copy: one signature per dtype
        M = Sc.shape[0]
        Wc = np.array(np.reshape(W, (1, NX, NX)), dtype=dt)
        return Wc, Sc, np.zeros(M, dtype=np.int64), np.zeros(Sc.shape, dtype=np.bool_)

    def forward(self, W, S, keep=False, sep: Chords | None = None):
        """Batched Kalman recursion; ``S`` (M, N) real or complex -> ``f`` (M,) and, with
        ``keep``, ``P_tau`` (N, M, 4, 4) (indexed ``[tau]``: (M, 4, 4)).

        Gain form, 2x2 innovation inverse in closed form (compiled:
        :func:`.kernels.covariance_forward`).
        """
        f, Ps, _ = self._forward(W, S, keep, sep)
        return f, (Ps if keep else [])

    def _forward(self, W, S, keep, sep):
        """:meth:`forward`'s ``f`` and ``P_tau``, and the kernel arguments it built (for the
        gradient pass of :meth:`fg`)."""
        args = Wc, Sc, uav, skip = self._kernel_args(W, S)
        trace, Ps = covariance_forward(
            Wc, Sc, uav, self.A, self._Q1, self._gammas1, self._a1, self._f21, skip,
            self.ik, self.jf, keep,
        )  # fmt: skip
        f = self.sep_terms(S, sep).sum(axis=1) + trace  # + sum_tau tr(Gamma_tau P_tau)
        if self.epistemic is not None and self.epistemic.weight:
            f = f - 2.0 * self.epistemic.weight * self.epistemic.gain(S)[0]
        return f, Ps, args

    def fg(self, W, S, sep: Chords | None = None):
        """Batched objective and gradient: ``S`` (M, N) -> ``f`` (M,), ``g`` (M, N).

        Uses ``dP_tau = T_tau dM_tau T_tau^T - a_tau P_tau e_k e_k^T P_tau ds_tau`` with
        ``T_tau = P_tau M_tau^{-1} = I - P_tau C^T R^{-1} C`` (compiled:
        :func:`.kernels.covariance_gradient`).
        """
        f, Ps, (_, Sc, uav, skip) = self._forward(W, S, True, sep)
        g = covariance_gradient(
            Ps, Sc, uav, self.A, self._gammas1, self._a1, self._f21, skip, self.ik, self.jf
        )
        dJ = self.alpha - self.beta / S  # J'(s)
        if sep is None:
            g += dJ
        else:
            g += np.where(sep.mask, sep.slope, dJ)
        if self.epistemic is not None and self.epistemic.weight:
            g -= 2.0 * self.epistemic.weight * self.epistemic.gain(S, grad=True)[1]
        return f, g

    def fgh(self, W, s, idx, sep: Chords | None = None):
        """``f``, ``g`` (N,) and the Hessian block ``H[idx][:, idx]`` by complex step."""
        if idx.size == 0:
            f, g = self.fg(W, s[None, :], sep)
            return float(f[0]), g[0], np.zeros((0, 0))
        S = np.tile(s.astype(complex), (idx.size, 1))
        S[np.arange(idx.size), idx] += 1j * CSTEP
        f, g = self.fg(W, S, sep)
        H = g.imag[:, idx] / CSTEP
        return float(f.real[0]), g.real[0].copy(), 0.5 * (H + H.T)

    def f_int(self, W, ks):
        """Exact ``f`` for integer schedules ``ks`` (M, N) -> (M,)."""
        return self.forward(W, np.asarray(ks, float) ** 2)[0]
