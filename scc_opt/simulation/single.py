r"""Closed-loop simulation: plan, act, sense, infer.

Per step ``t = 0 .. T-1`` with posterior ``b_t = N(m_t, W_t)`` (``b_0 = N(x_0, W_0)``):

1. ``plan = planner.plan(b_t, t)`` gives ``u_t`` and ``k_{t+1}``;
2. ``x_{t+1} = A x_t + B u_t + w_t``; add ``J_c(x_{t+1}, u_t)`` (against ``x_des(t+1)``);
3. ``y_{t+1} = C x_{t+1} + v_{t+1}``, ``v ~ N(0, R(k_{t+1}, x_{t+1}))`` at the true state;
   add ``J_s(k_{t+1}, x_{t+1})``;
4. Kalman predict/update gives ``b_{t+1}`` and its free energy. The filter uses
   ``R(k_{t+1}, m^-_{t+1})`` at its predicted mean: the base station knows its channel
   model, not the true position (design.md, "Channel models"). With the constant channel
   the two are the same ``R(k_{t+1})``.

Random streams (fixed and documented): ``SeedSequence(seed).spawn(3)`` gives
``[process, measurement, planner]``. The process stream draws all ``T x 4``
standard normals up front (scaled by ``chol(Q)``), the measurement stream all
``T x 2`` standard normals (scaled by ``sqrt(diag R(k, x))`` of the k in force),
and the planner stream is handed to :meth:`Planner.reset`. Every planner run on
seed ``s`` therefore meets the same disturbances (paired comparisons), and a
run is reproducible bit for bit.

Faults (design.md, "Simulation"): with ``dropout_prob`` or ``outlier_prob`` > 0 the fault
stream, child 3 of the same ``SeedSequence(seed)`` (:func:`fault_stream`; the first three
children are the streams above, unchanged), draws ``T x 2`` uniforms up front: step ``t``
is dropped if ``u[t, 0] < dropout_prob`` (no measurement, ``y`` NaN, ``J_s`` still paid) and
an outlier if it is not dropped and ``u[t, 1] < outlier_prob`` (its measurement noise
``v`` is scaled by ``outlier_scale``). A lost or gated measurement (``gate_prob``) leaves
the prediction as the posterior, with free energy 0. Without faults and gate the stream is
never drawn and the loop is the one above.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError, SimulationError
from ..core.validation import MAX_SEED, MAX_STEPS, as_int, short_repr
from ..inference import (
    Belief,
    clamp_to_grid,
    innovation_nis,
    inside_grid,
    map_prior,
    measurement_update,
    position_xy,
    predict,
    selected_rows,
    selection_index,
    update_map,
)
from ..model import Scenario
from ..model.channel import path_loss_gain, polar_to_xy
from ..planning.base import Planner
from .record import RunRecord, batch_control_costs

__all__ = [
    "Run",
    "simulate",
    "simulate_flights",
    "noise_streams",
    "fault_stream",
    "fault_draws",
    "reading_stream",
    "flight_entropy",
    "MAX_FLIGHTS",
]

#: Largest number of consecutive flights of :func:`simulate_flights`.
MAX_FLIGHTS = 100


def flight_entropy(seed: int, flight: int = 0):
    """The entropy of flight ``flight`` of seed ``seed``: ``seed`` itself for flight 0 (so a
    single run is unchanged), ``[seed, flight]`` for the later flights (fresh noise, still
    paired across planners)."""
    return int(seed) if flight == 0 else [int(seed), int(flight)]


@dataclass(frozen=True, eq=False)
class Run(RunRecord):
    """One closed-loop run of one UAV (:class:`~.record.RunRecord`'s arrays, without the UAV
    axis), plus the SNR each measurement met.

    Attributes
    ----------
    snr : (T,) the linear SNR ``gamma(x_{t+1})`` met by each measurement ``y_1..y_T``.
    dropped : (T,) bool, the measurements lost (``dropout_prob``; ``y`` is NaN there).
    outliers : (T,) bool, the measurements drawn with ``outlier_scale^2 R``.
    gated : (T,) bool, the measurements the filter's gate rejected (``gate_prob``).
    readings : (T,) or None, ``channel = "learned"``: the SNR-offset reading of each step
        in dB (the measured SNR over the nominal and path-loss parts at the predicted
        position; NaN where the echo was lost or the position was off the map's grid).
    map_belief : MapBelief or None, the base station's map belief at the end of the run
        (``channel = "learned"``; design.md, "Channel-map learning").
    flight : int, the flight's index in a sequence (:func:`simulate_flights`; 0 alone).
    map_std_before : (T,) or None, the belief's std (dB) at each step's predicted position
        before its reading (NaN where there was none).
    reading_points : (T, 2) or None, the predicted positions ``(X, Y)`` the readings were
        attributed to (NaN where there was none).
    """

    snr: np.ndarray
    dropped: np.ndarray
    outliers: np.ndarray
    gated: np.ndarray
    readings: np.ndarray | None = None
    map_belief: object = None
    flight: int = 0
    map_std_before: np.ndarray | None = None
    reading_points: np.ndarray | None = None

    def fault_counts(self) -> dict[str, int] | None:
        """``{"dropped", "outliers", "gated"}`` step counts, or None when all are 0."""
        counts = {
            "dropped": int(self.dropped.sum()),
            "outliers": int(self.outliers.sum()),
            "gated": int(self.gated.sum()),
        }
        return counts if any(counts.values()) else None


def noise_streams(seed: int, flight: int = 0) -> tuple[np.random.Generator, ...]:
    """``(process, measurement, planner)`` generators of a seed (see module doc)."""
    ss = np.random.SeedSequence(flight_entropy(seed, flight))
    return tuple(np.random.default_rng(s) for s in ss.spawn(3))


def fault_stream(seed: int, flight: int = 0) -> np.random.Generator:
    """The fault model's generator of a seed: child 3 of ``SeedSequence(seed)``, apart from
    the three of :func:`noise_streams` (see module doc)."""
    return np.random.default_rng(np.random.SeedSequence(flight_entropy(seed, flight)).spawn(4)[3])


def reading_stream(seed: int, flight: int = 0) -> np.random.Generator:
    """The SNR readings' generator of a seed (``channel = "learned"``): child 4 of the same
    ``SeedSequence``, apart from the others (see module doc)."""
    return np.random.default_rng(np.random.SeedSequence(flight_entropy(seed, flight)).spawn(5)[4])


def fault_draws(seed: int, steps: int, sensing, flight: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(dropped, outliers)``, bool (steps,), of a seed's fault stream for a
    :class:`~scc_opt.model.SensingModel`'s ``dropout_prob`` and ``outlier_prob`` (see module
    doc). The same uniforms serve every probability, so on one seed a larger probability
    only adds faults."""
    u = fault_stream(seed, flight).random((steps, 2))
    dropped = u[:, 0] < sensing.dropout_prob
    return dropped, (u[:, 1] < sensing.outlier_prob) & ~dropped


def simulate(
    scenario: Scenario,
    planner: Planner,
    seed: int,
    steps: int | None = None,
    *,
    flight: int = 0,
    map_belief=None,
) -> Run:
    """Run the closed loop for ``steps`` (default ``scenario.steps``) from ``seed``.

    Parameters
    ----------
    scenario : Scenario
    planner : Planner
        Built for ``scenario``.
    seed : int
        In ``0 .. MAX_SEED`` (2**63 - 1).
    steps : int, optional
        In ``1 .. MAX_STEPS`` (10**6).
    flight : int
        The flight's index (its noise: :func:`flight_entropy`; 0: the seed's own streams).
    map_belief : MapBelief, optional
        ``channel = "learned"``: the base station's map belief at the start (default its
        prior, :func:`~scc_opt.inference.map_prior`).

    Returns
    -------
    Run

    Raises
    ------
    ConfigError
        Invalid ``steps`` or ``seed``.
    SimulationError
        At the first step where the planner returns a non-finite ``u`` or a ``k``
        outside ``1..K``, or the state, the belief or a cost is not finite
        (the message names the step, the planner and the seed). Numpy's
        floating-point warnings are silenced during the run: these checks
        replace them.
    """
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"expected a Scenario, got {short_repr(scenario)}", field="scenario")
    if steps is None:
        steps = scenario.steps
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer):
        raise ConfigError(f"expected an integer >= 1, got {short_repr(steps)}", field="steps")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ConfigError(f"expected an integer >= 0, got {short_repr(seed)}", field="seed")
    T = as_int("steps", steps, minimum=1, maximum=MAX_STEPS)
    seed = as_int("seed", seed, minimum=0, maximum=MAX_SEED)
    flight = as_int("flight", flight, minimum=0, maximum=MAX_FLIGHTS)
    with np.errstate(all="ignore"):
        return _simulate(scenario, planner, seed, T, flight, map_belief)


def simulate_flights(
    scenario: Scenario, planner: Planner, seed: int, flights: int, steps: int | None = None
) -> list[Run]:
    """``flights`` consecutive flights of one base station (design.md, "Channel-map
    learning"): each a full run from ``x0`` with fresh noise (:func:`flight_entropy`), the
    map belief carried from one flight to the next (``map_knowledge = "learned"``; with
    ``"prior"`` every flight starts from the prior, with ``"oracle"`` there is none).

    Raises
    ------
    ConfigError
        ``flights`` not in ``1 .. MAX_FLIGHTS`` (100), or the arguments of :func:`simulate`.
    """
    F = as_int("flights", flights, minimum=1, maximum=MAX_FLIGHTS)
    runs: list[Run] = []
    belief = None
    for f in range(F):
        run = simulate(scenario, planner, seed, steps, flight=f, map_belief=belief)
        if getattr(planner, "map_knowledge", None) == "learned":
            belief = run.map_belief
        runs.append(run)
    return runs


def _simulate(
    scenario: Scenario, planner: Planner, seed: int, T: int, flight: int = 0, map_belief=None
) -> Run:
    dyn, sens = scenario.dynamics, scenario.sensing
    A, B, C, Q = dyn.A, dyn.B, dyn.C, dyn.Q
    K = sens.K
    g_proc, g_meas, g_plan = noise_streams(int(seed), flight)
    w = g_proc.standard_normal((T, 4)) @ np.linalg.cholesky(Q).T  # w_t ~ N(0, Q)
    e = g_meas.standard_normal((T, 2))
    planner.reset(g_plan)
    dropped, outliers, gated = np.zeros(T, bool), np.zeros(T, bool), np.zeros(T, bool)
    gate = scenario.gate_prob
    checked = sens.faulty or gate is not None  # False: the fault-free loop, unchanged
    if sens.faulty:
        dropped, outliers = fault_draws(seed, T, sens, flight)
        if outliers.any():  # v ~ N(0, outlier_scale^2 R): the same normals, scaled
            e = e * np.where(outliers, sens.outlier_scale, 1.0)[:, None]
    if gate is not None:
        from scipy.stats import chi2  # only a gated run needs it

        gate_nis = float(chi2.ppf(gate, C.shape[0]))  # the gate's threshold, once

    x = np.empty((T + 1, 4))
    means = np.empty((T + 1, 4))
    covs = np.empty((T + 1, 4, 4))
    ys = np.empty((T, 2))
    us = np.empty((T, 2))
    ks = np.empty(T, dtype=int)
    js, vfe = np.empty(T), np.empty(T)
    t_plan, t_solve, gaps = np.empty(T), np.empty(T), np.empty(T)
    nodes = np.zeros(T, dtype=int)
    statuses = np.empty(T, dtype=object)

    # built once (design.md, "Simulation"): desired states, cost weights, and per-k
    # sensing cost, R(k) and its standard deviations for the k values a run uses
    x_des = scenario.desired(np.arange(T + 1))
    Qg, Rg = np.asarray(scenario.goal.Q_goal), np.asarray(scenario.goal.R_goal)
    per_k: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
    varying = sens.varying
    snr = np.full(T, float(sens.snr))
    rows = selected_rows(C)  # C reads states `rows`: the update's structured form
    sel = None if rows is None else selection_index(rows)  # C x as x[sel]

    def control_costs(n: int) -> np.ndarray:
        """J_c(x_{t+1}, u_t) of the first ``n`` steps, in one batch."""
        return batch_control_costs(x[1 : n + 1] - x_des[1 : n + 1], us[:n], Qg, Rg)

    def stop(t: int, what: str):
        # a control cost is checked in one batch, so an earlier non-finite one is the
        # first failure (it never stops the loop: nothing downstream reads it)
        costs = control_costs(t)
        bad = np.flatnonzero(~np.isfinite(costs))
        if bad.size:
            t = int(bad[0])
            what = f"the control cost is not finite ({short_repr(costs[t])})"
        return SimulationError(what, planner=planner.name, step=t, seed=seed)

    learning = sens.channel == "learned"
    if learning:  # design.md, "Channel-map learning"
        lm = _MapLearning(scenario, planner, seed, flight, T, map_belief)

    x[0], means[0], covs[0] = scenario.x0, scenario.x0, scenario.W0
    for t in range(T):
        if learning:
            lm.tell(planner)
        if t == 0:  # the initial belief is the scenario's, checked once
            try:
                belief = Belief(means[t], covs[t])
            except ConfigError as exc:
                raise stop(t, f"invalid belief: {exc.reason}") from None
        else:  # our own Kalman posterior, finite-checked below at every step
            belief = Belief.trusted(means[t], covs[t])
        t0 = time.perf_counter()
        try:
            plan = planner.plan(belief, t)
        except Exception as exc:  # an earlier step's overflowed control cost is the first failure
            if t and not np.all(np.isfinite(control_costs(t))):
                raise stop(t, "") from None
            if type(exc) is ConfigError:  # a planner refusing its input: name the step
                raise stop(t, f"the planner refused the belief ({exc})") from None
            raise
        t_plan[t] = time.perf_counter() - t0
        u, k = plan.u, plan.k_next
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            raise stop(t, f"the planner's input u is not finite ({short_repr(u.tolist())})")
        if not (isinstance(k, int | np.integer) and 1 <= k <= K):
            raise stop(t, f"planner returned k = {short_repr(k)}, expected an integer in 1..{K}")
        k = int(k)
        us[t], ks[t] = u, k
        x_next = x[t + 1]
        x_next[:] = A @ x[t] + B @ u + w[t]
        m_pred, W_pred = predict(means[t], covs[t], A, B, u, Q)
        if varying:  # R(k, x) at the true state for y, at the predicted mean for the filter
            js[t] = float(scenario.sensing_cost(k, x_next))  # J_s(k, x_{t+1})
            snr[t] = sens.snr_at(x_next)
            ys[t] = C @ x_next + sens.R_chol_diag(k, x_next) * e[t]
            r_var = lm.variances(k, m_pred) if learning else sens.variances(k, m_pred)
        else:
            if k not in per_k:
                R_k = sens.R(k)
                per_k[k] = (float(scenario.sensing_cost(k)), np.diag(R_k), sens.R_chol_diag(k))
            js[t], r_var, r_std = per_k[k]
            ys[t] = (C @ x_next if sel is None else x_next[sel]) + r_std * e[t]
        try:
            if not checked:
                post = measurement_update(m_pred, W_pred, C, rows, r_var, ys[t])
            elif dropped[t]:  # the echo is lost: predict only
                ys[t] = math.nan
                post = (m_pred, W_pred, 0.0)
            elif gate is not None and (
                innovation_nis(m_pred, W_pred, C, r_var, ys[t]) > gate_nis
            ):  # rejected by the gate: predict only
                gated[t] = True
                post = (m_pred, W_pred, 0.0)
            else:
                post = measurement_update(m_pred, W_pred, C, rows, r_var, ys[t])
        except (np.linalg.LinAlgError, ValueError):  # not PD, or non-finite entries
            raise stop(t, "the Kalman update failed (innovation covariance not PD)") from None
        means[t + 1], covs[t + 1], vfe[t] = post
        if learning and not dropped[t]:  # the echo's SNR reading updates the map belief
            lm.read(t, snr[t], k, m_pred, W_pred)
        # one finiteness test per step: a sum is finite only if every term is (u is
        # finite, tested above; the control costs are tested in one batch below)
        total = x_next.sum() + post[0].sum() + post[1].sum()
        if not math.isfinite(total + js[t] + post[2]):
            raise stop(t, _non_finite(u, x_next, post[0], post[1], 0.0, post[2]))
        t_solve[t], gaps[t], nodes[t] = plan.solve_time_s, plan.gap, plan.nodes
        statuses[t] = plan.status
    jc = control_costs(T)  # J_c(x_{t+1}, u_t)
    if not np.all(np.isfinite(jc)):
        raise stop(T, "")
    return Run(
        planner=planner.name,
        seed=int(seed),
        x=x,
        means=means,
        covs=covs,
        y=ys,
        u=us,
        k=ks,
        control_costs=jc,
        sensing_costs=js,
        vfe=vfe,
        plan_times=t_plan,
        solve_times=t_solve,
        statuses=statuses.astype(str),
        gaps=gaps,
        nodes=nodes,
        snr=snr,
        dropped=dropped,
        outliers=outliers,
        gated=gated,
        readings=lm.readings if learning else None,
        map_belief=lm.belief if learning else None,
        flight=flight,
        map_std_before=lm.std_before if learning else None,
        reading_points=lm.points if learning else None,
    )


class _MapLearning:
    r"""The base station's map belief in one run (design.md, "Channel-map learning").

    ``map_knowledge`` (the planner's): ``"learned"`` updates the belief from every reading
    and tells the planner each step's view; ``"prior"`` keeps the prior; ``"oracle"`` knows
    the true map (the filter uses it, as with ``channel = "map"``).

    A reading of step ``t`` is the echo's SNR in dB at the true state plus
    ``N(0, s^2 / k)`` noise (the readings' stream, :func:`reading_stream`), minus the known
    nominal and path-loss parts at the predicted position ``p_hat``: an offset reading
    ``z = o(p) + 10 log10(g(rho) / g(rho_hat)) + e``, attributed to ``p_hat``, its variance
    taking the position error to first order through the mean map's and the path loss's
    slopes (:func:`~scc_opt.inference.reading_variance`). The filter's ranging variance is
    the view's at the predicted mean, times ``exp((sigma ln10 / 10)^2 / 2)`` (the lognormal
    ``E[10^(-o/10)] / 10^(-mu/10)``, ``sigma^2`` the belief's variance there) with
    ``map_filter = "expected"``.
    """

    def __init__(self, scenario, planner, seed, flight, T, belief):
        self.scenario = scenario
        sens = scenario.sensing
        self.sens = sens
        self.know = getattr(planner, "map_knowledge", None) or "learned"
        if self.know == "oracle":
            self.belief = None
            self.view = scenario.known_map()
        else:
            self.belief = belief if (belief is not None and self.know == "learned") else None
            if self.belief is None:
                self.belief = map_prior(sens)
            self.view = scenario.believed(self.belief.mean.reshape(self.belief.shape))
        self.noise = reading_stream(seed, flight).standard_normal(T)
        self.readings = np.full(T, math.nan)
        self.std_before = np.full(T, math.nan)
        self.points = np.full((T, 2), math.nan)
        self.std = sens.snr_reading_std_db
        self.expected = sens.map_filter == "expected" and self.know != "oracle"

    def tell(self, planner) -> None:
        """Hand the planner the current view (learned maps only)."""
        if self.know == "learned":
            planner.use_map(self.view, self.belief)

    def variances(self, k, m_pred):
        """The filter's ``(sigma_r^2, sigma_theta^2)`` at the predicted mean."""
        sr2, st2 = self.view.sensing.variances(k, m_pred)
        if self.expected:
            p = clamp_to_grid(self.belief, np.column_stack(polar_to_xy(m_pred[None, :])))
            var = float(self.belief.offset_var(p)[0])
            sr2 = sr2 * math.exp(0.5 * (math.log(10.0) / 10.0) ** 2 * var)
        return sr2, st2

    def read(self, t, snr_true, k, m_pred, W_pred) -> None:
        """Record step ``t``'s reading; update the belief and the view if learning."""
        sens = self.sens
        z_db = 10.0 * math.log10(snr_true) + self.std / math.sqrt(k) * self.noise[t]
        gain, dgain = path_loss_gain(m_pred[0], sens.ref_range, sens.path_loss_exponent)
        rho = float(m_pred[0])
        z = z_db - 10.0 * math.log10(sens.snr * float(gain))  # the offset reading (dB)
        p_hat, P_pos = position_xy(m_pred, W_pred)
        if self.belief is None or not inside_grid(self.belief, p_hat):
            return
        self.readings[t] = z
        self.points[t] = p_hat
        self.std_before[t] = float(self.belief.offset_std(p_hat[None, :])[0])
        if self.know != "learned":
            return
        # slope of the subtracted path-loss dB in (X, Y): 10/ln10 g'/g along p / rho
        d_db = 10.0 / math.log(10.0) * float(dgain) / float(gain)
        extra = d_db * p_hat / rho if rho > 0 else None  # z carries db(g(rho)) - db(g(rho_hat))
        try:
            self.belief = update_map(self.belief, p_hat, P_pos, z, k, self.std, extra)
        except ConfigError:  # a non-finite reading or position covariance: not used
            self.readings[t] = math.nan
            return
        self.view = self.scenario.believed(self.belief.mean.reshape(self.belief.shape))


def _non_finite(u, x, m, W, jc, vfe) -> str:
    """Which value of a step is not finite (only called once a run has failed)."""
    for name, v in (
        ("the planner's input u", u),
        ("the state", x),
        ("the belief mean", m),
        ("the belief covariance", W),
        ("the control cost", jc),
        ("the free energy", vfe),
    ):
        if not np.all(np.isfinite(v)):
            return f"{name} is not finite ({short_repr(np.asarray(v).tolist(), 80)})"
    return "a value overflowed (the sum of the state, input, covariance and costs)"
