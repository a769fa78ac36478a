r"""Closed-loop simulation of a fleet sharing one base station's subcarriers.

design.md, section "Fleet". Per slot ``t = 0 .. T-1`` with the UAVs' posteriors
``b_{i,t}``:

1. ``plan = planner.plan([b_{1,t}, .., b_{M,t}], t)`` gives ``u_{i,t}`` and the allocation
   ``k_{t+1}`` with ``sum_i k_{i,t+1} <= slot_budget``;
2. for each UAV ``i``: ``x_{i,t+1} = A x_{i,t} + B u_{i,t} + w_{i,t}``, add
   ``J_c(x_{i,t+1}, u_{i,t})``; if ``k_{i,t+1} >= 1``: measure ``y = C x + v``,
   ``v ~ N(0, R_i(k))``, add ``J_s(k)``, Kalman update; if ``k_{i,t+1} = 0`` (a skip):
   no measurement, no sensing cost, the posterior is the prediction. A UAV whose sensing
   model's ``R`` takes a state (a position-dependent channel, ``R(k, x)``) is measured with
   ``R(k, m_pred)`` at its predicted mean, and ``J_s = alpha k^2 + beta log det R``.

Random streams: ``SeedSequence(seed).spawn(3 M)``; UAV ``i`` takes children ``3i, 3i+1,
3i+2`` as its ``(process, measurement, planner)`` streams, drawn up front as in
:func:`~scc_opt.simulation.single.simulate` (``T x 4`` and ``T x 2`` standard normals). UAV 0's
streams are those of :func:`~scc_opt.simulation.single.noise_streams`, so a fleet of one UAV is
:func:`~scc_opt.simulation.single.simulate` bit for bit, and every planner run on a seed meets
the same disturbances (paired comparisons).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigError, PlanningError, SimulationError
from ..core.validation import MAX_SEED, MAX_STEPS, as_int, short_repr
from ..inference import Belief, measurement_update, predict, selected_rows
from ..model.fleet import Fleet
from .record import RunRecord, batch_control_costs

__all__ = ["FleetRun", "simulate_fleet", "fleet_noise_streams"]


@dataclass(frozen=True, eq=False)
class FleetRun(RunRecord):
    """One closed-loop fleet run: :class:`~.record.RunRecord`'s arrays with a UAV axis of
    ``M`` after the step axis (``x`` (T+1, M, 4), ``k`` (T, M), ``control_costs`` (T, M),
    ...); the plan times, statuses, gaps and nodes are per slot, (T,).

    Attributes
    ----------
    uav_names : tuple of str, (M,)
    slot_budget : int
    bounds : (T,) certified bounds of the slots' allocation programs.
    """

    uav_names: tuple
    slot_budget: int
    bounds: np.ndarray

    @property
    def M(self) -> int:
        return int(self.k.shape[1])

    @property
    def per_uav_control(self) -> np.ndarray:
        """(M,) control cost of each UAV over the run."""
        return self.control_costs.sum(axis=0)

    @property
    def per_uav_sensing(self) -> np.ndarray:
        return self.sensing_costs.sum(axis=0)

    @property
    def per_uav_total(self) -> np.ndarray:
        return self.per_uav_control + self.per_uav_sensing

    @property
    def per_uav_mean_k(self) -> np.ndarray:
        """(M,) mean subcarriers of each UAV (skips count as 0)."""
        return self.k.mean(axis=0)


def fleet_noise_streams(seed: int, M: int) -> list[tuple[np.random.Generator, ...]]:
    """``[(process, measurement, planner)]`` of each UAV (module docstring)."""
    kids = np.random.SeedSequence(seed).spawn(3 * M)
    gens = [np.random.default_rng(s) for s in kids]
    return [tuple(gens[3 * i : 3 * i + 3]) for i in range(M)]


def simulate_fleet(fleet: Fleet, planner, seed: int, steps: int | None = None) -> FleetRun:
    """Run the fleet's closed loop for ``steps`` (default ``fleet.steps``) from ``seed``.

    Parameters
    ----------
    fleet : Fleet
    planner : FleetPlanner
        Built for ``fleet`` (:func:`~scc_opt.planning.specs.load_planner`).
    seed : int
        In ``0 .. MAX_SEED``.
    steps : int, optional
        In ``1 .. MAX_STEPS``.

    Returns
    -------
    FleetRun

    Raises
    ------
    ConfigError
        Invalid arguments.
    SimulationError
        At the first step whose allocation leaves ``k_min..K`` or exceeds the slot budget,
        or whose input, state, belief or cost is not finite.
    """
    if not isinstance(fleet, Fleet):
        raise ConfigError(f"expected a Fleet, got {short_repr(fleet)}", field="fleet")
    pf = getattr(planner, "fleet", None)
    if pf is None or pf.uav_names != fleet.uav_names or pf.slot_budget != fleet.slot_budget:
        raise ConfigError("expected a fleet planner built for this fleet", field="planner")
    if steps is None:
        steps = fleet.steps
    for name, v in (("steps", steps), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ConfigError(f"expected an integer, got {short_repr(v)}", field=name)
    T = as_int("steps", steps, minimum=1, maximum=MAX_STEPS)
    seed = as_int("seed", seed, minimum=0, maximum=MAX_SEED)
    with np.errstate(all="ignore"):
        return _simulate(fleet, planner, seed, T)


def _simulate(fleet: Fleet, planner, seed: int, T: int) -> FleetRun:
    M, K, budget = fleet.M, fleet.K, fleet.slot_budget
    streams = fleet_noise_streams(int(seed), M)
    uavs = fleet.uavs
    dyn = [sc.dynamics for sc in uavs]
    w = [streams[i][0].standard_normal((T, 4)) @ np.linalg.cholesky(dyn[i].Q).T for i in range(M)]
    e = [streams[i][1].standard_normal((T, 2)) for i in range(M)]
    planner.reset([streams[i][2] for i in range(M)])

    x = np.empty((T + 1, M, 4))
    means = np.empty((T + 1, M, 4))
    covs = np.empty((T + 1, M, 4, 4))
    ys = np.full((T, M, 2), np.nan)
    us = np.empty((T, M, 2))
    ks = np.empty((T, M), dtype=int)
    jc, js, vfe = np.zeros((T, M)), np.zeros((T, M)), np.zeros((T, M))
    t_plan, t_solve = np.empty(T), np.empty(T)
    gaps, bounds = np.full(T, np.nan), np.full(T, np.nan)
    nodes = np.zeros(T, dtype=int)
    statuses = np.empty(T, dtype=object)

    def stop(t, what):
        return SimulationError(what, planner=planner.name, step=t, seed=seed)

    x_des = [sc.desired(np.arange(T + 1)) for sc in uavs]
    Qg = [np.asarray(sc.goal.Q_goal) for sc in uavs]
    Rg = [np.asarray(sc.goal.R_goal) for sc in uavs]
    per_k: list[dict] = [{} for _ in range(M)]
    # a position-dependent channel is evaluated every slot (R(k, x) at the true state for
    # y and J_s, at the predicted mean for the filter); a constant one once per k value
    varying = [sc.sensing.varying for sc in uavs]
    sel_rows = [selected_rows(sc.dynamics.C) for sc in uavs]  # as simulate's update
    for i, sc in enumerate(uavs):
        x[0, i], means[0, i], covs[0, i] = sc.x0, sc.x0, sc.W0

    for t in range(T):
        beliefs = []
        for i in range(M):
            if t == 0:
                try:
                    beliefs.append(Belief(means[t, i], covs[t, i]))
                except ConfigError as exc:
                    raise stop(t, f"invalid belief of UAV {i}: {exc.reason}") from None
            else:
                beliefs.append(Belief.trusted(means[t, i], covs[t, i]))
        t0 = time.perf_counter()
        try:
            plan = planner.plan(beliefs, t)
        except PlanningError as exc:  # with the run's planner and seed
            raise stop(t, exc.reason) from None
        t_plan[t] = time.perf_counter() - t0
        k_all = np.asarray(plan.k)
        if (
            k_all.shape != (M,)
            or k_all.dtype.kind not in "iu"
            or k_all.min() < fleet.k_min
            or k_all.max() > K
            or int(k_all.sum()) > budget
        ):
            raise stop(
                t,
                f"allocation {short_repr(k_all.tolist())} is not {M} integers in"
                f" {fleet.k_min}..{K} summing to at most {budget}",
            )
        for i in range(M):
            sc, d = uavs[i], dyn[i]
            A, B, C, Q = d.A, d.B, d.C, d.Q
            u = plan.u[i]
            if not (math.isfinite(u[0]) and math.isfinite(u[1])):
                raise stop(t, f"UAV {i}: the input u is not finite ({short_repr(u.tolist())})")
            k = int(k_all[i])
            x[t + 1, i] = A @ x[t, i] + B @ u + w[i][t]
            err = x[t + 1, i] - x_des[i][t + 1]
            jc[t, i] = float(batch_control_costs(err[None], u[None], Qg[i], Rg[i])[0])
            m_pred, W_pred = predict(means[t, i], covs[t, i], A, B, u, Q)
            if k == 0:  # not measured in this slot
                means[t + 1, i], covs[t + 1, i] = m_pred, W_pred
            else:
                if varying[i]:  # as simulate: y and J_s at the true state, the filter's R
                    xt = x[t + 1, i]  # at the predicted mean (design.md, "Channel models")
                    js_k = float(sc.sensing_cost(k, xt))
                    r_std = sc.sensing.R_chol_diag(k, xt)
                    r_var = sc.sensing.variances(k, m_pred)
                else:
                    if k not in per_k[i]:
                        per_k[i][k] = (
                            float(sc.sensing_cost(k)),
                            np.diag(sc.sensing.R(k)),
                            sc.sensing.R_chol_diag(k),
                        )
                    js_k, r_var, r_std = per_k[i][k]
                js[t, i] = js_k
                ys[t, i] = C @ x[t + 1, i] + r_std * e[i][t]
                try:
                    means[t + 1, i], covs[t + 1, i], vfe[t, i] = measurement_update(
                        m_pred, W_pred, C, sel_rows[i], r_var, ys[t, i]
                    )
                except (np.linalg.LinAlgError, ValueError):
                    raise stop(t, f"UAV {i}: the Kalman update failed") from None
            total = u.sum() + x[t + 1, i].sum() + means[t + 1, i].sum() + covs[t + 1, i].sum()
            if not math.isfinite(total + jc[t, i] + js[t, i] + vfe[t, i]):
                raise stop(t, f"UAV {i}: a state, belief or cost is not finite")
            us[t, i] = u
        ks[t] = k_all
        t_solve[t], gaps[t], bounds[t], nodes[t] = (
            plan.solve_time_s,
            plan.gap,
            plan.bound,
            plan.nodes,
        )
        statuses[t] = plan.status
    return FleetRun(
        planner=planner.name,
        seed=int(seed),
        uav_names=fleet.uav_names,
        slot_budget=budget,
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
        bounds=bounds,
        nodes=nodes,
    )
