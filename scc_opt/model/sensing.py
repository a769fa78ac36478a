"""The CRLB sensing model: R(k), SNR and AOA (design.md, "Sensing model")."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import (
    MAX_K,
    MAX_OUTLIER_SCALE,
    as_bool,
    as_choice,
    as_finite,
    as_int,
    as_path,
    as_positive,
    as_probability,
)
from ..core.validation import set_field as _set
from .channel import CHANNELS, ChannelMap, load_channel_map, map_grid, path_loss_gain
from .dims import SPEED_OF_LIGHT
from .dynamics import Dynamics

#: How the filter uses the map belief (design.md, "Channel-map learning").
MAP_FILTERS = ("expected", "mean")
#: Largest number of nodes of the belief's grid (its covariance is dense after a fold).
MAX_MAP_NODES = 10_000


def _map_or_none(key: str, value):
    """A :class:`ChannelMap` from a path (or the map itself, or None), errors naming
    ``key`` (or the map file and its field)."""
    if value is None or isinstance(value, ChannelMap):
        return value
    try:
        return load_channel_map(as_path(key, value))
    except ConfigError as exc:
        if exc.source and exc.field:  # the map file's own error: name the file and its field
            raise
        reason = f"{exc.source}: {exc.reason}" if exc.source else exc.reason  # e.g. not found
        raise ConfigError(reason, field=key) from None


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
        How the SNR depends on the position (:mod:`scc_opt.model.channel`; design.md, "Channel
        models").
    path_loss_exponent : float
        ``n`` in ``gamma_0 (ref_range / rho)^n``, in ``[0, 8]`` (2: uplink in free space,
        4: a monostatic echo).
    ref_range : float
        The range in metres at which the path-loss SNR is ``gamma_0`` (default 100 m, the
        paper's range, so the paper scenario is the special case ``rho = 100``).
    channel_map : ChannelMap or path, optional
        The CKM of ``channel = "map"`` (a TOML file; see
        :func:`~scc_opt.model.channel.load_channel_map`).
        Ignored by the other channels.
    aoa_scales_with_snr : bool
        If true the AOA variance scales as ``gamma_0 / gamma(x)`` too (default false: the
        paper's fixed 5 degrees).
    dropout_prob : float
        Fault model (design.md, "Simulation"): the probability in ``[0, 1)`` that an echo is
        lost (no measurement; the subcarriers are still spent and ``J_s`` still paid).
        Default 0.
    outlier_prob : float
        The probability in ``[0, 1)`` that a measurement is an outlier, drawn with
        ``outlier_scale^2 R`` instead of ``R``. Default 0.
    outlier_scale : float
        The outliers' standard-deviation multiplier, in ``[1, MAX_OUTLIER_SCALE]`` (1e6).
        Default 1.
    true_map : ChannelMap or path, optional
        ``channel = "learned"`` (design.md, "Channel-map learning"): the map the simulation
        draws the SNR from. The base station never sees it; it holds a belief over the
        offsets instead, with the keys below.
    map_prior_std_db : float
        Prior std of the offset at every node (dB), > 0. Default 6.
    map_length_scale : float
        Length scale of the squared-exponential prior kernel (m), > 0. Default 30.
    map_grid : float, optional
        Node spacing (m) of the belief's grid over ``map_extent``; default: the grid of
        ``prior_map`` if given, else of ``true_map`` (its nodes, not its values).
    map_extent : (x0, x1, y0, y1), optional
        The area ``map_grid`` covers (m); default the ``true_map``'s.
    prior_map : ChannelMap or path, optional
        The prior mean (its offsets at the nodes); default zero.
    snr_reading_std_db : float
        Std (dB) of one subcarrier's SNR reading; ``k`` subcarriers give ``1/sqrt(k)`` of
        it. Default 1 (design.md, "Channel-map learning").
    map_filter : {"expected", "mean"}
        The filter's ranging variance on the belief: ``"expected"`` (default) scales the
        posterior-mean map's ``1/gamma`` by ``E[10^(-o/10)] / 10^(-mu/10)``, ``"mean"``
        uses the posterior-mean map alone.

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
    dropout_prob: float = 0.0
    outlier_prob: float = 0.0
    outlier_scale: float = 1.0
    true_map: Any = None
    map_prior_std_db: float = 6.0
    map_length_scale: float = 30.0
    map_grid: float | None = None
    map_extent: Any = None
    prior_map: Any = None
    snr_reading_std_db: float = 1.0
    map_filter: str = "expected"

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
        _set(self, "dropout_prob", as_probability("dropout_prob", self.dropout_prob))
        _set(self, "outlier_prob", as_probability("outlier_prob", self.outlier_prob))
        scale = as_finite("outlier_scale", self.outlier_scale)
        if not 1 <= scale <= MAX_OUTLIER_SCALE:
            raise ConfigError(
                f"expected a number in [1, {MAX_OUTLIER_SCALE:g}], got {self.outlier_scale!r}",
                "outlier_scale",
            )
        _set(self, "outlier_scale", scale)
        for key in ("channel_map", "true_map", "prior_map"):
            _set(self, key, _map_or_none(key, getattr(self, key)))
        if self.channel == "map" and self.channel_map is None:
            raise ConfigError(
                "channel = 'map' needs a channel_map (a TOML file with x, y and offset_db)",
                field="channel_map",
            )
        self._check_learned()

    def _check_learned(self) -> None:
        """The belief's keys (design.md, "Channel-map learning"); checked for every channel,
        used by ``"learned"``."""
        for key in ("map_prior_std_db", "map_length_scale", "snr_reading_std_db"):
            _set(self, key, as_positive(key, getattr(self, key)))
        _set(self, "map_filter", as_choice("map_filter", self.map_filter, MAP_FILTERS))
        if self.map_grid is not None:
            _set(self, "map_grid", as_positive("map_grid", self.map_grid))
        if self.map_extent is not None:
            e = self.map_extent
            ok = isinstance(e, list | tuple | np.ndarray) and len(e) == 4
            try:
                ext = tuple(as_finite("map_extent", v) for v in e) if ok else ()
            except ConfigError:
                ext = ()
            if len(ext) != 4 or ext[1] <= ext[0] or ext[3] <= ext[2]:
                raise ConfigError(
                    f"expected [x0, x1, y0, y1] in metres with x0 < x1 and y0 < y1, got {e!r}",
                    field="map_extent",
                )
            _set(self, "map_extent", ext)
        if self.channel != "learned":
            return
        if self.true_map is None:
            raise ConfigError(
                "channel = 'learned' needs a true_map (the map the simulation draws from: a"
                " TOML file with x, y and offset_db)",
                field="true_map",
            )
        if self.aoa_scales_with_snr:
            raise ConfigError(
                "not available with channel = 'learned' (the belief scales the ranging"
                " variance only)",
                field="aoa_scales_with_snr",
            )
        x, y, mu0 = self.map_nodes
        if x.size * y.size > MAX_MAP_NODES:
            raise ConfigError(
                f"the belief's grid has {x.size} x {y.size} nodes, more than {MAX_MAP_NODES}"
                " (choose a larger map_grid)",
                field="map_grid",
            )

    @cached_property
    def map_nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x (nx,), y (ny,), mu_0 (ny, nx))``: the belief's grid and prior mean of
        ``channel = "learned"`` (design.md, "Channel-map learning")."""
        if self.map_grid is not None:
            t = self.true_map
            ext = self.map_extent or (t.x[0], t.x[-1], t.y[0], t.y[-1])
            x, y = map_grid(ext, self.map_grid)
        else:
            src = self.prior_map if self.prior_map is not None else self.true_map
            x, y = np.array(src.x), np.array(src.y)
        if self.prior_map is None:
            mu0 = np.zeros((y.size, x.size))
        else:
            X, Y = np.meshgrid(x, y)
            mu0 = self.prior_map.offset(X, Y)
        return x, y, mu0

    def believed(self, offset_db=None) -> SensingModel:
        """The base station's channel: ``channel = "map"`` on the belief's grid with the
        offsets ``offset_db`` (ny, nx) (default the prior mean ``mu_0``), every other
        parameter kept. What a planner plans on with ``channel = "learned"`` (design.md,
        "Channel-map learning"); for the other channels the model itself."""
        if self.channel != "learned":
            return self
        x, y, mu0 = self.map_nodes
        o = mu0 if offset_db is None else offset_db
        view = copy.copy(self)
        object.__setattr__(view, "channel", "map")
        object.__setattr__(view, "channel_map", ChannelMap.trusted(x, y, o, source="belief"))
        return view

    def known_map(self) -> SensingModel:
        """``channel = "learned"`` as an oracle sees it: ``channel = "map"`` on the
        ``true_map``; for the other channels the model itself."""
        if self.channel != "learned":
            return self
        view = copy.copy(self)
        object.__setattr__(view, "channel", "map")
        object.__setattr__(view, "channel_map", self.true_map)
        return view

    @property
    def truth_map(self) -> ChannelMap | None:
        """The map the SNR is drawn from: ``channel_map`` (``"map"``), ``true_map``
        (``"learned"``) or None."""
        if self.channel == "map":
            return self.channel_map
        if self.channel == "learned":
            return self.true_map
        return None

    @property
    def varying(self) -> bool:
        """True if the SNR depends on the position (any channel but ``"constant"``)."""
        return self.channel != "constant"

    @property
    def faulty(self) -> bool:
        """True if the fault model can drop or corrupt a measurement (design.md,
        "Simulation"); false with the defaults (no faults)."""
        return self.dropout_prob > 0 or self.outlier_prob > 0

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
        cmap = self.truth_map
        if cmap is not None:
            g = g * 10.0 ** (cmap.offset(rho * np.cos(psi), rho * np.sin(psi)) / 10)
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
        cmap = self.truth_map
        m = 10.0 ** (cmap.offset(X, Y) / 10)
        ox, oy = cmap.offset_grad(X, Y)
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
