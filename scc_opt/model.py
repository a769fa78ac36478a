r"""The paper's generative model: UAV dynamics, CRLB sensing, goal prior, trajectory.

State ``x = [rho, psi, v_rho, omega]`` (m, rad, m/s, rad/s), input
``u = [a_rho, a_omega]``, ``k`` = number of OFDM subcarriers used for sensing.

.. math::

    x_{t+1} = A x_t + B u_t + w_t, \quad w_t \sim \mathcal N(0, Q), \qquad
    y_t = C x_t + v_t, \quad v_t \sim \mathcal N(0, R(k_t)),

    \sigma_r^2(k) = \frac{c^2}{8\pi^2\gamma (k/K)^2 B^2}, \qquad
    R(k) = \operatorname{diag}(\sigma_r^2(k), \sigma_\theta^2).

All classes are frozen dataclasses validated at construction; arrays are
read-only copies.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from .channel import CHANNELS, RHO_CLAMP, ChannelMap, load_channel_map, path_loss_gain
from .errors import ConfigError
from .tomlio import read_toml
from .validation import (
    MAX_K,
    MAX_MAGNITUDE,
    MAX_STEPS,
    MIN_POSITIVE,
    as_bool,
    as_choice,
    as_finite,
    as_int,
    as_path,
    as_pd_matrix,
    as_positive,
    as_str,
    as_vector,
    fmt_limit,
    frozen_array,
    short_repr,
)

__all__ = [
    "Dynamics",
    "SensingModel",
    "GoalPrior",
    "Trajectory",
    "Scenario",
    "MeasurementStructure",
    "load_scenario",
    "read_toml",
    "SCENARIO_NAMES",
    "SCENARIO_OVERRIDES",
    "PATH_KEYS",
    "resolve_paths",
    "NX",
    "NU",
    "NY",
]

NX, NU, NY = 4, 2, 2
SPEED_OF_LIGHT = 3e8


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


@dataclass(frozen=True, eq=False)
class Dynamics:
    r"""Constant-acceleration polar dynamics.

    Parameters
    ----------
    dt : float
        Sampling interval in seconds (> 0).
    Q : array_like, shape (4, 4) or (4,)
        Process-noise covariance (PD); a length-4 list is the diagonal.

    Notes
    -----
    .. math::

        A = \begin{bmatrix} I_2 & \Delta t I_2 \\ 0 & I_2 \end{bmatrix},\quad
        B = \begin{bmatrix} \tfrac12 \Delta t^2 I_2 \\ \Delta t I_2 \end{bmatrix},\quad
        C = [I_2\; 0].
    """

    dt: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: np.diag([1e-2, 1e-3, 1e-2, 1e-3]))

    def __post_init__(self):
        _set(self, "dt", as_positive("dt", self.dt))
        if self.dt > 1e6:
            raise ConfigError(f"expected a sampling interval <= 1e6 s, got {self.dt:g}", "dt")
        _set(self, "Q", as_pd_matrix("Q", self.Q, NX))

    @cached_property
    def A(self) -> np.ndarray:
        dt = self.dt
        return frozen_array(np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]]))

    @cached_property
    def B(self) -> np.ndarray:
        dt = self.dt
        return frozen_array(np.vstack([0.5 * dt**2 * np.eye(2), dt * np.eye(2)]))

    @cached_property
    def C(self) -> np.ndarray:
        return frozen_array(np.hstack([np.eye(2), np.zeros((2, 2))]))


@dataclass(frozen=True, eq=False)
class SensingModel:
    r"""TOA/AOA sensing with a CRLB ranging variance and a channel model.

    Parameters
    ----------
    K : int
        Total subcarriers (1 .. ``MAX_K`` = 2**16).
    bandwidth_hz : float
        Total bandwidth ``B`` in Hz.
    snr : float
        Nominal linear SNR ``gamma_0`` (not stated in the paper; 10 = 10 dB reproduces its
        sensing cost). With ``channel = "constant"`` it is the SNR everywhere.
    sigma_theta_deg : float
        AOA error standard deviation in degrees (at the nominal SNR).
    c : float
        Propagation speed in m/s.
    channel : {"constant", "path-loss", "map"}
        How the SNR depends on the position (:mod:`scc_opt.channel`; design.md, "Channel
        models").
    path_loss_exponent : float
        ``n`` in ``gamma_0 (ref_range / rho)^n``, in ``[0, 8]`` (2: uplink in free space,
        4: a monostatic echo).
    ref_range : float
        The range in metres at which the path-loss SNR is ``gamma_0`` (default 100 m, the
        paper's range, so the paper scenario is the special case ``rho = 100``).
    channel_map : ChannelMap or path, optional
        The CKM of ``channel = "map"`` (a TOML file; see :func:`~scc_opt.channel.load_channel_map`).
        Ignored by the other channels.
    aoa_scales_with_snr : bool
        If true the AOA variance scales as ``gamma_0 / gamma(x)`` too (default false: the
        paper's fixed 5 degrees).

    Notes
    -----
    With ``s = k^2`` the measurement information is linear in ``s``:

    .. math::

        R(k, x)^{-1} = \operatorname{diag}(a(x) s, 1/\sigma_\theta^2(x)), \qquad
        a(x) = \frac{8\pi^2\gamma(x) B^2}{c^2 K^2}.
    """

    K: int = 64
    bandwidth_hz: float = 200e6
    snr: float = 10.0
    sigma_theta_deg: float = 5.0
    c: float = SPEED_OF_LIGHT
    channel: str = "constant"
    path_loss_exponent: float = 2.0
    ref_range: float = 100.0
    channel_map: Any = None
    aoa_scales_with_snr: bool = False

    def __post_init__(self):
        _set(self, "K", as_int("K", self.K, minimum=1, maximum=MAX_K))
        _set(self, "bandwidth_hz", as_positive("bandwidth_hz", self.bandwidth_hz))
        _set(self, "snr", as_positive("snr", self.snr))
        _set(self, "sigma_theta_deg", as_positive("sigma_theta_deg", self.sigma_theta_deg))
        _set(self, "c", as_positive("c", self.c))
        _set(self, "channel", as_choice("channel", self.channel, CHANNELS))
        n = as_finite("path_loss_exponent", self.path_loss_exponent)
        if not 0 <= n <= 8:
            raise ConfigError(f"expected a number in [0, 8], got {n:g}", "path_loss_exponent")
        _set(self, "path_loss_exponent", n)
        ref = as_positive("ref_range", self.ref_range)
        if not 1e-3 <= ref <= 1e7:
            raise ConfigError(f"expected a range in [1e-3, 1e7] m, got {ref:g}", "ref_range")
        _set(self, "ref_range", ref)
        _set(self, "aoa_scales_with_snr", as_bool("aoa_scales_with_snr", self.aoa_scales_with_snr))
        cmap = self.channel_map
        if cmap is not None and not isinstance(cmap, ChannelMap):
            try:
                cmap = load_channel_map(as_path("channel_map", cmap))
            except ConfigError as exc:
                if exc.source:  # the map file's own error: name the file and its field
                    raise
                raise ConfigError(exc.reason, field="channel_map") from None
            _set(self, "channel_map", cmap)
        if self.channel == "map" and cmap is None:
            raise ConfigError(
                "channel = 'map' needs a channel_map (a TOML file with x, y and offset_db)",
                field="channel_map",
            )

    @property
    def varying(self) -> bool:
        """True if the SNR depends on the position (any channel but ``"constant"``)."""
        return self.channel != "constant"

    # -- the channel -------------------------------------------------------------------
    def snr_at(self, x) -> np.ndarray | float:
        r"""Linear SNR :math:`\gamma(x)` (not dB): ``x`` (4,) -> float, (n, 4) -> (n,).

        (:attr:`snr` is the nominal value ``gamma_0``, the scenario key.)
        """
        x = np.asarray(x, dtype=float)
        if self.channel == "constant":
            return self.snr if x.ndim == 1 else np.full(x.shape[0], self.snr)
        rho, psi = x[..., 0], x[..., 1]
        gain, _ = path_loss_gain(rho, self.ref_range, self.path_loss_exponent)
        g = self.snr * gain
        if self.channel == "map":
            g = g * 10.0 ** (self.channel_map.offset(rho * np.cos(psi), rho * np.sin(psi)) / 10)
        return float(g) if x.ndim == 1 else g

    def snr_grad(self, x) -> np.ndarray:
        r""":math:`\partial\gamma/\partial x`: ``x`` (4,) -> (4,), (n, 4) -> (n, 4).

        Only ``rho`` and ``psi`` enter; with the map offset ``o`` at
        ``(X, Y) = (rho cos psi, rho sin psi)``,
        :math:`\partial_\rho\gamma = \gamma(-n/\rho + c\,(o_X\cos\psi + o_Y\sin\psi))`,
        :math:`\partial_\psi\gamma = \gamma c\rho(-o_X\sin\psi + o_Y\cos\psi)`, with
        :math:`c = \ln 10 / 10` (and ``-n/rho`` zero where the range is clamped).
        """
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        if self.channel == "constant":
            return out
        rho, psi = x[..., 0], x[..., 1]
        gain, dgain = path_loss_gain(rho, self.ref_range, self.path_loss_exponent)
        if self.channel == "path-loss":
            out[..., 0] = self.snr * dgain
            return out
        c, s = np.cos(psi), np.sin(psi)
        X, Y = rho * c, rho * s
        m = 10.0 ** (self.channel_map.offset(X, Y) / 10)
        ox, oy = self.channel_map.offset_grad(X, Y)
        db = math.log(10.0) / 10.0
        out[..., 0] = self.snr * (dgain * m + gain * m * db * (ox * c + oy * s))
        out[..., 1] = self.snr * gain * m * db * rho * (-ox * s + oy * c)
        return out

    @property
    def nominal_info_coeff(self) -> float:
        """``a`` at the nominal SNR (1/m^2): ``8 pi^2 gamma_0 B^2 / (c^2 K^2)``."""
        return 8 * math.pi**2 * self.snr * self.bandwidth_hz**2 / (self.c**2 * self.K**2)

    def info_coeff(self, x=None) -> np.ndarray | float:
        """``a(x)`` in ``1/sigma_r^2(k, x) = a(x) k^2`` (1/m^2); ``x`` None -> nominal."""
        a0 = self.nominal_info_coeff
        if x is None or self.channel == "constant":
            if x is None or np.ndim(x) == 1:
                return a0
            return np.full(np.shape(x)[0], a0)
        return a0 * self.snr_at(x) / self.snr

    @property
    def sigma_theta2(self) -> float:
        """AOA variance in rad^2 at the nominal SNR."""
        return math.radians(self.sigma_theta_deg) ** 2

    def aoa_variance(self, x=None) -> np.ndarray | float:
        """AOA variance at ``x`` (rad^2): :attr:`sigma_theta2`, times ``gamma_0 / gamma(x)``
        with ``aoa_scales_with_snr``."""
        st2 = self.sigma_theta2
        if x is None or not (self.aoa_scales_with_snr and self.varying):
            return st2 if x is None or np.ndim(x) == 1 else np.full(np.shape(x)[0], st2)
        g = self.snr_at(x)
        return st2 * self.snr / g

    def check_k(self, k, field_name: str = "k") -> None:
        """Raise :class:`ConfigError` unless every entry of ``k`` is in ``[1, K]``."""
        arr = np.asarray(k, dtype=float)
        if not np.all(np.isfinite(arr)) or np.any(arr < 1) or np.any(arr > self.K):
            raise ConfigError(f"expected subcarriers in 1..{self.K}, got {k!r}", field=field_name)

    def sigma_r2(self, k, x=None) -> np.ndarray | float:
        """Ranging variance ``sigma_r^2(k, x)`` in m^2 (k may be real for relaxations)."""
        self.check_k(k)
        return 1.0 / (self.info_coeff(x) * np.asarray(k, dtype=float) ** 2)

    def variances(self, k, x=None) -> tuple:
        """``(sigma_r^2(k, x), sigma_theta^2(x))``, the diagonal of ``R(k, x)``, from one
        evaluation of the channel at ``x`` (equal to :meth:`sigma_r2` and
        :meth:`aoa_variance`)."""
        self.check_k(k)
        g = self.snr_at(x) if x is not None and self.varying else None
        a = self.nominal_info_coeff if g is None else self.nominal_info_coeff * g / self.snr
        sr2 = 1.0 / (a * np.asarray(k, dtype=float) ** 2)
        if g is None or not self.aoa_scales_with_snr:
            return sr2, self.sigma_theta2
        return sr2, self.sigma_theta2 * self.snr / g

    def R(self, k: float, x=None) -> np.ndarray:
        """Measurement covariance ``R(k, x)`` at one state ``x`` (4,) (default nominal),
        shape (2, 2)."""
        sr2, st2 = self.variances(k, x)
        return np.diag([float(sr2), float(st2)])

    def R_chol_diag(self, k: float, x=None) -> np.ndarray:
        """Standard deviations ``sqrt(diag R(k, x))``, shape (2,)."""
        sr2, st2 = self.variances(k, x)
        return np.sqrt(np.array([float(sr2), float(st2)]))

    def log_det_R(self, k, x=None) -> np.ndarray | float:
        r""":math:`\log\det R(k, x) = \log\sigma_r^2(k, x) + \log\sigma_\theta^2(x)`."""
        sr2, st2 = self.variances(k, x)
        return np.log(sr2) + np.log(st2)

    def measurement_structure(self) -> MeasurementStructure:
        """Which measurement the subcarriers act on (design.md, "Sensing model")."""
        return MeasurementStructure(
            C=Dynamics().C, k_row=0, fixed_row=1, fixed_variance=self.sigma_theta2
        )


@dataclass(frozen=True, eq=False)
class MeasurementStructure:
    r"""The measurement model as the sensing program reads it.

    ``y = C x + v``, ``v ~ N(0, R(s))`` with ``R`` diagonal:
    ``R[k_row, k_row] = 1 / (a s)`` (``s = k^2``, ``a`` the information coefficient, possibly
    one per planned step) and ``R[fixed_row, fixed_row] = fixed_variance``.

    Attributes
    ----------
    C : ndarray, shape (2, 4)
    k_row, fixed_row : int
    fixed_variance : float
    """

    C: np.ndarray
    k_row: int
    fixed_row: int
    fixed_variance: float


@dataclass(frozen=True, eq=False)
class GoalPrior:
    r"""Preferences of the agent (the paper's goal prior).

    .. math::

        J_c(x, u) = (x - x^{des})^\top Q_{goal} (x - x^{des}) + u^\top R_{goal} u, \qquad
        J_s(k) = \alpha k^2 + \beta \log\det R(k).
    """

    Q_goal: np.ndarray = field(default_factory=lambda: np.diag([10.0, 1.0, 0.1, 0.1]))
    R_goal: np.ndarray = field(default_factory=lambda: np.diag([0.01, 0.01]))
    alpha: float = 1e-3
    beta: float = 1.0

    def __post_init__(self):
        _set(self, "Q_goal", as_pd_matrix("Q_goal", self.Q_goal, NX))
        _set(self, "R_goal", as_pd_matrix("R_goal", self.R_goal, NU))
        _set(self, "alpha", as_positive("alpha", self.alpha))
        _set(self, "beta", as_positive("beta", self.beta))


@dataclass(frozen=True, eq=False)
class Trajectory:
    r"""Desired trajectory around the base station.

    .. math::

        \rho(t) = A_\rho \sin(f t) + \rho_0, \quad \psi(t) = \omega^{des} t + \psi_0, \quad
        v_\rho(t) = A_v \cos(f t), \quad \omega(t) = \omega^{des}, \qquad t = \text{step}\,\Delta t.

    ``phase`` is the azimuth at ``t = 0``, ``psi_0`` in rad (default 0, the paper's; a
    fleet's UAVs may start at different azimuths). ``v_rho`` is kept as the paper writes
    it (``5 cos(0.5 t)``), which is not the derivative of ``rho`` (``2.5 cos(0.5 t)``).
    """

    rho_offset: float = 100.0
    rho_amplitude: float = 5.0
    rho_freq: float = 0.5
    v_rho_amplitude: float = 5.0
    omega_des: float = 0.1
    phase: float = 0.0

    def __post_init__(self):
        names = ("rho_offset", "rho_amplitude", "rho_freq", "v_rho_amplitude", "omega_des")
        for name in (*names, "phase"):
            _set(self, name, as_finite(name, getattr(self, name)))

    def desired(self, steps, dt: float) -> np.ndarray:
        """Desired states at integer ``steps``: shape (4,) for a scalar, (n, 4) for an array."""
        t = np.asarray(steps, dtype=float) * dt
        out = np.stack(
            [
                self.rho_amplitude * np.sin(self.rho_freq * t) + self.rho_offset,
                self.omega_des * t + self.phase if self.phase else self.omega_des * t,
                self.v_rho_amplitude * np.cos(self.rho_freq * t),
                np.full_like(t, self.omega_des),
            ],
            axis=-1,
        )
        return out


#: Steps of the closed loop's covariance recursion checked when a scenario is built.
KALMAN_CHECK_STEPS = 10


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything that defines one closed-loop problem.

    Parameters
    ----------
    name : str
    dynamics, sensing, goal, trajectory :
        The model parts.
    x0 : array_like, shape (4,)
        True initial state.
    W0 : array_like, shape (4, 4) or (4,)
        Initial belief covariance (the paper does not state it; default ``Q``).
        The initial belief mean is ``x0``.
    steps : int
        Closed-loop steps of a run (the paper: 628; at most ``MAX_STEPS`` = 10**6).

    Raises
    ------
    ConfigError
        An invalid part, or a model that is numerically unusable: the ranging
        variance ``sigma_r^2(k)`` (k in 1..K) or the AOA variance outside
        ``[MIN_POSITIVE, MAX_MAGNITUDE]`` = [1e-50, 1e50], a sensing cost
        ``J_s(k)`` or the initial control cost not finite or beyond
        ``MAX_MAGNITUDE``, or a Kalman update from the initial belief that
        is not finite and positive definite. These are checked when the scenario
        is built, with numpy's floating-point warnings silenced.
    """

    name: str = "paper"
    dynamics: Dynamics = field(default_factory=Dynamics)
    sensing: SensingModel = field(default_factory=SensingModel)
    goal: GoalPrior = field(default_factory=GoalPrior)
    trajectory: Trajectory = field(default_factory=Trajectory)
    x0: np.ndarray = field(default_factory=lambda: np.array([100.0, 0.0, 5.0, 0.1]))
    W0: np.ndarray | None = None
    steps: int = 628

    def __post_init__(self):
        as_str("name", self.name, max_len=200)
        for part, cls in (
            ("dynamics", Dynamics),
            ("sensing", SensingModel),
            ("goal", GoalPrior),
            ("trajectory", Trajectory),
        ):
            if not isinstance(getattr(self, part), cls):
                got = short_repr(getattr(self, part))
                raise ConfigError(f"expected a {cls.__name__}, got {got}", field=part)
        with np.errstate(all="ignore"):
            _set(self, "x0", as_vector("x0", self.x0, NX))
            W0 = self.dynamics.Q if self.W0 is None else self.W0
            _set(self, "W0", as_pd_matrix("W0", W0, NX))
            _set(self, "steps", as_int("steps", self.steps, minimum=1, maximum=MAX_STEPS))
            self._check_numerics()

    def _check_numerics(self) -> None:
        """Refuse a model whose derived quantities overflow or underflow (see Raises)."""
        sens, dyn = self.sensing, self.dynamics
        lo, hi = MIN_POSITIVE, MAX_MAGNITUDE
        bounds = f"[{fmt_limit(lo)}, {fmt_limit(hi)}]"
        try:
            a = sens.nominal_info_coeff
        except (OverflowError, ZeroDivisionError):
            a = math.inf
        g_lo, g_hi = self._gain_range()  # gamma(x) / gamma_0 over every position
        var_far = 1.0 / (a * g_lo) if a > 0 else math.inf  # sigma_r^2(1), the largest
        var_near = 1.0 / (a * g_hi * sens.K**2)  # sigma_r^2(K), the smallest
        if not (lo <= var_near and var_far <= hi):
            where = " and positions" if sens.varying else ""
            raise ConfigError(
                f"the ranging variance sigma_r^2(k) = c^2 / (8 pi^2 snr (k/K)^2 B^2) spans"
                f" {var_near:.3g} .. {var_far:.3g} m^2 over k in 1..{sens.K}{where}, outside"
                f" {bounds} (check snr, bandwidth_hz, c, K and the channel)",
                field="snr",
            )
        try:
            st2 = sens.sigma_theta2
        except OverflowError:
            st2 = math.inf
        st2_hi = st2 / g_lo if sens.aoa_scales_with_snr else st2
        st2_lo = st2 / g_hi if sens.aoa_scales_with_snr else st2
        if not (lo <= st2_lo and st2_hi <= hi):
            raise ConfigError(
                f"the AOA variance (sigma_theta in rad)^2 = {st2:.3g} (spanning"
                f" {st2_lo:.3g} .. {st2_hi:.3g} over positions) is outside {bounds}",
                field="sigma_theta_deg",
            )
        var_far = 1.0 / a if a > 0 else math.inf  # nominal, for the Kalman check below
        js = self.sensing_cost(np.arange(1, sens.K + 1))
        if not (np.all(np.isfinite(js)) and np.abs(js).max() <= hi):
            raise ConfigError(
                f"the sensing cost J_s(k) = alpha k^2 + beta log det R(k) overflows (beyond"
                f" {fmt_limit(hi)}) for some k in 1..{sens.K} (check alpha, beta and K)",
                field="alpha",
            )
        jc = self.control_cost(self.x0, np.zeros(NU), 0)
        if not (math.isfinite(jc) and jc <= hi):
            raise ConfigError(
                f"the control cost at the initial state, {jc:.3g}, overflows (beyond"
                f" {fmt_limit(hi)}; check x0, Q_goal and the trajectory)",
                field="x0",
            )
        # the closed loop's own covariance recursion (the update it runs, in floating
        # point) from W0, at both ends of k: each posterior must stay finite and have a
        # Cholesky factor, as every belief must (a huge W0 loses definiteness within a few
        # steps to cancellation, long after the first step looks fine)
        from .inference import measurement_update, predict, selected_rows

        A, B, C, Q = np.array(dyn.A), np.array(dyn.B), np.array(dyn.C), np.array(dyn.Q)
        rows, zeros_u, zeros_y = selected_rows(C), np.zeros(NU), np.zeros(C.shape[0])
        for k in (1, sens.K):
            r_var = (var_far / k**2, st2)
            m, W = np.zeros(NX), np.array(self.W0)
            for step in range(1, KALMAN_CHECK_STEPS + 1):
                try:
                    with np.errstate(all="ignore"):
                        m_pred, W_pred = predict(m, W, A, B, zeros_u, Q)
                        m, W, _ = measurement_update(m_pred, W_pred, C, rows, r_var, zeros_y)
                    ok = bool(np.all(np.isfinite(W))) and np.abs(W).max() <= hi
                    if ok:
                        np.linalg.cholesky(W)
                except (np.linalg.LinAlgError, ValueError):
                    ok = False
                if not ok:
                    raise ConfigError(
                        f"the Kalman covariance from the initial belief N(x0, W0) with k = {k}"
                        f" is not finite and positive definite at step {step} (floating-point"
                        " cancellation): the model is numerically unusable (check W0, Q, dt"
                        " and the sensing parameters)",
                        field="W0",
                    )

    def _gain_range(self) -> tuple[float, float]:
        """Bounds on ``gamma(x) / gamma_0`` over all positions (the clamps of the channel)."""
        sens = self.sensing
        if not sens.varying:
            return 1.0, 1.0
        n = sens.path_loss_exponent
        g_lo, g_hi = RHO_CLAMP[1] ** -n, RHO_CLAMP[0] ** -n
        if sens.channel == "map":
            o_lo, o_hi = sens.channel_map.range_db
            g_lo, g_hi = g_lo * 10 ** (o_lo / 10), g_hi * 10 ** (o_hi / 10)
        return g_lo, g_hi

    # -- named scenarios ---------------------------------------------------------------
    @classmethod
    def paper(cls) -> Scenario:
        """The paper's values, ``gamma = 10``, range offset 100 (the initial state's range)."""
        return cls(name="paper")

    @classmethod
    def paper_as_written(cls) -> Scenario:
        """The paper's text literally: range offset 50 (a 50 m initial transient)."""
        return cls(name="paper-as-written", trajectory=Trajectory(rho_offset=50.0))

    # -- costs -------------------------------------------------------------------------
    def desired(self, steps) -> np.ndarray:
        """Desired state(s) at integer step(s); see :meth:`Trajectory.desired`."""
        return self.trajectory.desired(steps, self.dynamics.dt)

    def control_cost(self, x: np.ndarray, u: np.ndarray, step: int) -> float:
        """``J_c(x, u)`` with ``x`` the state at ``step`` (paper Sec. 2.3)."""
        e = x - self.desired(step)
        return float(e @ self.goal.Q_goal @ e + u @ self.goal.R_goal @ u)

    def sensing_cost(self, k, x=None) -> np.ndarray | float:
        """``J_s(k, x) = alpha k^2 + beta log det R(k, x)`` (vectorised over ``k``; ``x``
        (4,) a state, default the nominal channel)."""
        k = np.asarray(k, dtype=float)
        return self.goal.alpha * k**2 + self.goal.beta * self.sensing.log_det_R(k, x)

    def sensing_cost_s(self, s, info_coeff=None) -> np.ndarray | float:
        r"""``J_s`` in ``s = k^2`` coordinates (design.md, "Sensing model"):
        :math:`\alpha s - \beta\log s + \beta(\log\sigma_\theta^2 - \log a)`.

        ``info_coeff`` is ``a`` (default the model's), a scalar or an array broadcasting
        against ``s``. Equal to :meth:`sensing_cost` at ``s = k^2``.
        """
        g = self.goal
        return g.alpha * s - g.beta * np.log(s) + self.sensing_cost_s_const(info_coeff)

    def sensing_cost_s_const(self, info_coeff=None, aoa_variance=None) -> np.ndarray | float:
        r"""The constant :math:`\beta(\log\sigma_\theta^2 - \log a)` of :meth:`sensing_cost_s`
        (``aoa_variance`` default the nominal :math:`\sigma_\theta^2`; either may be an
        array)."""
        a = self.sensing.nominal_info_coeff if info_coeff is None else info_coeff
        st2 = self.sensing.sigma_theta2 if aoa_variance is None else aoa_variance
        if np.ndim(a) == 0 and np.ndim(st2) == 0:
            return self.goal.beta * (math.log(float(st2)) - math.log(float(a)))
        return self.goal.beta * (np.log(np.asarray(st2, float)) - np.log(np.asarray(a, float)))

    def k_star(self, k_min: int = 1, k_max: int | None = None) -> int:
        """Paper's sensing rule: ``argmin_{k in k_min..k_max} J_s(k)`` (smallest k on ties;
        ``k_max`` defaults to ``K``)."""
        ks = np.arange(k_min, (self.sensing.K if k_max is None else k_max) + 1)
        return int(ks[np.argmin(self.sensing_cost(ks))])

    def replace(self, **overrides) -> Scenario:
        """A copy with flat overrides applied (names in :data:`SCENARIO_OVERRIDES`)."""
        return _apply_overrides(self, overrides, source=None)


# flat override name -> (part, attribute)
SCENARIO_OVERRIDES: dict[str, tuple[str | None, str]] = {
    "alpha": ("goal", "alpha"),
    "beta": ("goal", "beta"),
    "Q_goal": ("goal", "Q_goal"),
    "R_goal": ("goal", "R_goal"),
    "snr": ("sensing", "snr"),
    "channel": ("sensing", "channel"),
    "path_loss_exponent": ("sensing", "path_loss_exponent"),
    "ref_range": ("sensing", "ref_range"),
    "channel_map": ("sensing", "channel_map"),
    "aoa_scales_with_snr": ("sensing", "aoa_scales_with_snr"),
    "K": ("sensing", "K"),
    "bandwidth_hz": ("sensing", "bandwidth_hz"),
    "sigma_theta_deg": ("sensing", "sigma_theta_deg"),
    "dt": ("dynamics", "dt"),
    "Q": ("dynamics", "Q"),
    "rho_offset": ("trajectory", "rho_offset"),
    "rho_amplitude": ("trajectory", "rho_amplitude"),
    "rho_freq": ("trajectory", "rho_freq"),
    "v_rho_amplitude": ("trajectory", "v_rho_amplitude"),
    "omega_des": ("trajectory", "omega_des"),
    "phase": ("trajectory", "phase"),
    "x0": (None, "x0"),
    "W0": (None, "W0"),
    "steps": (None, "steps"),
    "name": (None, "name"),
}

SCENARIO_NAMES = {"paper": Scenario.paper, "paper-as-written": Scenario.paper_as_written}


#: Scenario keys that name a file, resolved relative to the file that names them.
PATH_KEYS = ("channel_map",)


def resolve_paths(overrides: dict[str, Any], base_dir: Path | None) -> dict[str, Any]:
    """``overrides`` with each relative path of :data:`PATH_KEYS` joined to ``base_dir``
    (the folder of the file that names it); other values unchanged."""
    if base_dir is None:
        return overrides
    out = dict(overrides)
    for key in PATH_KEYS:
        v = out.get(key)
        if isinstance(v, str) and v and "\0" not in v and not Path(v).is_absolute():
            out[key] = str(base_dir / v)
    return out


def _apply_overrides(base: Scenario, overrides: dict[str, Any], source: str | None) -> Scenario:
    parts: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    for key, value in overrides.items():
        if key not in SCENARIO_OVERRIDES:
            raise ConfigError(
                f"unknown scenario key; expected one of {', '.join(sorted(SCENARIO_OVERRIDES))}",
                field=key,
                source=source,
            )
        part, attr = SCENARIO_OVERRIDES[key]
        if part is None:
            top[attr] = value
        else:
            parts.setdefault(part, {})[attr] = value
    try:
        with np.errstate(all="ignore"):
            return _replace(base, parts, top)
    except ConfigError as exc:
        raise exc.located(source) if source else exc from None


def _replace(base: Scenario, parts: dict[str, dict[str, Any]], top: dict[str, Any]) -> Scenario:
    kwargs = {p: dataclasses.replace(getattr(base, p), **kv) for p, kv in parts.items()}
    default_w0 = np.array_equal(base.W0, base.dynamics.Q)
    if "W0" not in top and "dynamics" in kwargs and default_w0:
        top["W0"] = kwargs["dynamics"].Q  # keep the documented default W0 = Q
    return dataclasses.replace(base, **kwargs, **top)


def _shipped_scenario(name: str) -> Path | None:
    """``experiments/scenarios/<name>.toml`` of the shipped configs, if there is one."""
    from .resources import installed_dir

    folder = installed_dir("experiments")
    if folder is None or "/" in name or name.startswith("."):
        return None
    path = folder / "scenarios" / f"{name}.toml"
    return path if path.is_file() else None


def shipped_scenario_names() -> list[str]:
    """Names of the shipped scenario files (``experiments/scenarios/*.toml``)."""
    from .resources import installed_dir

    folder = installed_dir("experiments")
    if folder is None or not (folder / "scenarios").is_dir():
        return []
    return sorted(p.stem for p in (folder / "scenarios").glob("*.toml"))


def load_scenario(name_or_path: str | Path = "paper", **overrides) -> Scenario:
    """Load a named scenario or a scenario TOML file and apply flat overrides.

    Parameters
    ----------
    name_or_path : str or Path
        ``"paper"``, ``"paper-as-written"``, the name of a shipped scenario file
        (``experiments/scenarios/<name>.toml``: ``"path-loss"``, ``"ckm-zones"``), or a
        TOML file. The file may set
        ``base = "<name>"`` (default ``"paper"``) and any key of
        :data:`SCENARIO_OVERRIDES` at top level.
    **overrides
        Flat overrides, e.g. ``alpha=1e-2, snr=10, x0=[...]``. Matrices accept a
        full nested list or a list of diagonal entries.

    Raises
    ------
    ConfigError
        Unknown name or key, malformed file, or an invalid value.
    """
    if isinstance(name_or_path, str) and name_or_path in SCENARIO_NAMES:
        base = SCENARIO_NAMES[name_or_path]()
        return _apply_overrides(base, overrides, source="argument") if overrides else base
    path = as_path("scenario", name_or_path)
    name = str(path)
    if path.suffix != ".toml" and not path.exists():
        shipped = _shipped_scenario(name)
        if shipped is not None:
            return load_scenario(shipped, **overrides)
        raise ConfigError(
            "unknown scenario; expected one of"
            f" {', '.join([*SCENARIO_NAMES, *shipped_scenario_names()])} or a .toml file",
            field="scenario",
            source=name,
        )
    data = read_toml(path)
    base_name = data.pop("base", "paper")
    if not isinstance(base_name, str) or base_name not in SCENARIO_NAMES:
        raise ConfigError(
            f"expected one of {', '.join(SCENARIO_NAMES)}, got {short_repr(base_name)}",
            field="base",
            source=str(path),
        )
    data.setdefault("name", path.stem)
    data = resolve_paths(data, path.parent)
    scen = _apply_overrides(SCENARIO_NAMES[base_name](), data, source=str(path))
    return _apply_overrides(scen, overrides, source="argument") if overrides else scen
