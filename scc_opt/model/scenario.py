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

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.gaussian import measurement_update, predict, selected_rows
from ..core.resources import installed_dir
from ..core.tomlio import read_toml
from ..core.validation import (
    MAX_MAGNITUDE,
    MAX_STEPS,
    MIN_POSITIVE,
    as_int,
    as_path,
    as_pd_matrix,
    as_probability,
    as_str,
    as_vector,
    fmt_limit,
    short_repr,
)
from ..core.validation import set_field as _set
from .channel import RHO_CLAMP, polar_to_xy
from .dims import NU, NX
from .dynamics import Dynamics, GoalPrior, Trajectory
from .sensing import SensingModel

__all__ = [
    "Scenario",
    "load_scenario",
    "shipped_scenario_names",
    "SCENARIO_NAMES",
    "SCENARIO_OVERRIDES",
    "PATH_KEYS",
    "resolve_paths",
]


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
    gate_prob : float, optional
        The filter's innovation gate (design.md, "Inference"): a measurement whose
        normalised innovation squared ``r' S^-1 r`` exceeds the chi-square quantile
        ``chi2.ppf(gate_prob, 2)`` is rejected (predict only). ``None`` or 0 (the default):
        no gate, every measurement is used. Otherwise in ``(0, 1)``.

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
    gate_prob: float | None = None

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
            if self.gate_prob is not None:
                gate = as_probability("gate_prob", self.gate_prob)
                _set(self, "gate_prob", gate if gate > 0 else None)  # 0: no gate
            self._check_numerics()
            if self.sensing.channel == "learned":
                self._check_map_covers()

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
        cmap = sens.truth_map
        if cmap is not None:
            o_lo, o_hi = cmap.range_db
            if sens.channel == "learned":  # the belief's mean map: the prior's +-8 std too
                o_lo = min(o_lo, -8 * sens.map_prior_std_db)
                o_hi = max(o_hi, 8 * sens.map_prior_std_db)
            g_lo, g_hi = g_lo * 10 ** (o_lo / 10), g_hi * 10 ** (o_hi / 10)
        return g_lo, g_hi

    def _check_map_covers(self) -> None:
        """``channel = "learned"``: the belief's grid must hold the desired path and ``x0``
        (readings are attributed to positions on it; design.md, "Channel-map learning")."""
        x, y, _ = self.sensing.map_nodes
        xd = np.vstack([self.x0[None, :], self.desired(np.arange(self.steps + 1))])
        X, Y = polar_to_xy(xd)
        out = (X < x[0]) | (X > x[-1]) | (Y < y[0]) | (Y > y[-1])
        if np.any(out):
            t = int(np.argmax(out))
            what = "x0" if t == 0 else f"the desired position at step {t - 1}"
            raise ConfigError(
                f"the map belief's grid [{x[0]:g}, {x[-1]:g}] x [{y[0]:g}, {y[-1]:g}] m does not"
                f" cover the flight: {what} is at ({X[t]:.4g}, {Y[t]:.4g}) m (widen map_extent"
                " or use a larger map)",
                field="map_extent",
            )

    def known_map(self) -> Scenario:
        """The scenario as an oracle base station sees it (:meth:`SensingModel.known_map`:
        the true map of ``channel = "learned"``); otherwise the scenario itself."""
        if self.sensing.channel != "learned":
            return self
        view = copy.copy(self)
        object.__setattr__(view, "sensing", self.sensing.known_map())
        return view

    def believed(self, offset_db=None) -> Scenario:
        """The scenario as the base station sees it: with ``channel = "learned"`` its sensing
        is :meth:`SensingModel.believed` (the belief's mean map; default the prior mean),
        the rest shared; otherwise the scenario itself. Not re-validated: the offsets come
        from the belief."""
        if self.sensing.channel != "learned":
            return self
        view = copy.copy(self)
        object.__setattr__(view, "sensing", self.sensing.believed(offset_db))
        return view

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
    "dropout_prob": ("sensing", "dropout_prob"),
    "outlier_prob": ("sensing", "outlier_prob"),
    "outlier_scale": ("sensing", "outlier_scale"),
    "true_map": ("sensing", "true_map"),
    "map_prior_std_db": ("sensing", "map_prior_std_db"),
    "map_length_scale": ("sensing", "map_length_scale"),
    "map_grid": ("sensing", "map_grid"),
    "map_extent": ("sensing", "map_extent"),
    "prior_map": ("sensing", "prior_map"),
    "snr_reading_std_db": ("sensing", "snr_reading_std_db"),
    "map_filter": ("sensing", "map_filter"),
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
    "gate_prob": (None, "gate_prob"),
    "name": (None, "name"),
}

SCENARIO_NAMES = {"paper": Scenario.paper, "paper-as-written": Scenario.paper_as_written}


#: Scenario keys that name a file, resolved relative to the file that names them.
PATH_KEYS = ("channel_map", "true_map", "prior_map")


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
    folder = installed_dir("experiments")
    if folder is None or "/" in name or name.startswith("."):
        return None
    path = folder / "scenarios" / f"{name}.toml"
    return path if path.is_file() else None


def shipped_scenario_names() -> list[str]:
    """Names of the shipped scenario files (``experiments/scenarios/*.toml``)."""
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
