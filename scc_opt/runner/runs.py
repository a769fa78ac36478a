"""One (row, seed) run of an experiment -> the numbers it returns.

:func:`execute` computes a :class:`~.runspec.RunSpec` (the row's planner spec and scenario
or fleet, the seed, the number of steps) and returns a plain dict of numbers. A run depends
on its spec only, so every executor (:mod:`.executors`) gives the same numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .runspec import RunSpec

__all__ = ["execute", "snr_zones", "SNR_ZONES", "map_calibration", "UNEXPLORED_STD_RATIO"]

#: A step is in an unexplored area when the map's posterior std at its predicted position,
#: before its reading, is above this fraction of the prior std (design.md, "Channel-map
#: learning").
UNEXPLORED_STD_RATIO = 0.5


# planners built in this process: {(batch, row): planner}; cleared when a new batch comes
_PLANNERS: dict[tuple[str, int], Any] = {}


def execute(spec: RunSpec, planners: dict | None = None) -> dict:
    """Compute one run; returns its numbers as a plain dict (picklable, JSON-able).

    Parameters
    ----------
    spec : RunSpec
        The run.
    planners : dict, optional
        Cache of built planners keyed by ``(batch, row)`` (default: this process's).

    Returns
    -------
    dict
        ``row``, ``seed``, ``control_cost``, ``sensing_cost``, ``total_cost``,
        ``mean_subcarriers``, ``plan_times``, ``solve_times``, ``status_counts``,
        ``gap_max``, ``nodes_mean``, ``fault_counts`` (``dropped``, ``outliers``, ``gated``;
        only when one is non-zero), ``tracking`` (the RMS errors of
        :func:`~scc_opt.simulation.record.tracking_errors`) and, with ``keep_trace``, ``trace``.
    """
    cache = _PLANNERS if planners is None else planners
    key = (spec.batch, spec.row)
    planner = cache.get(key)
    if planner is None:  # build once per process and row (convex programs are built here)
        if any(b != spec.batch for b, _ in cache):
            cache.clear()
        planner = cache[key] = spec.planner.build(spec.scenario)
    # the loops are imported here, once the planner is built, deliberately: a worker process
    # starts by importing this module, and the numerical stack comes with the first run
    from ..model import Fleet
    from ..simulation import simulate

    if isinstance(spec.scenario, Fleet):  # design.md, "Fleet"
        return fleet_result(spec, planner)
    from ..simulation.record import tracking_errors

    flights = getattr(spec, "flights", 1)
    if flights > 1 or spec.scenario.sensing.channel == "learned":
        return flights_result(spec, planner)
    run = simulate(spec.scenario, planner, spec.seed, spec.steps)
    out = {"row": spec.row, "seed": spec.seed, **run.numbers()}
    x_des = spec.scenario.desired(np.arange(spec.steps + 1))
    out["tracking"] = tracking_errors(run.x, run.means, x_des)
    faults = run.fault_counts()
    if faults is not None:  # design.md, "Simulation": only runs with a fault or a gated step
        out["fault_counts"] = faults
    if spec.scenario.sensing.varying:
        out["snr_zones"] = snr_zones(run.snr, run.k, spec.scenario.sensing.snr)
    if spec.keep_trace:
        out["trace"] = {
            "x": run.x,
            "x_des": x_des,
            "k": run.k,
            "cum_control": np.cumsum(run.control_costs),
            "cum_sensing": np.cumsum(run.sensing_costs),
            "snr": run.snr,
        }
    return out


#: SNR zones of a varying channel, by the SNR met against the nominal one, in dB
#: (design.md, "Channel models"): below -3 dB, within +-3 dB, above +3 dB.
SNR_ZONES = (("low", -math.inf, -3.0), ("nominal", -3.0, 3.0), ("high", 3.0, math.inf))


def snr_zones(snr: np.ndarray, k: np.ndarray, nominal: float) -> dict:
    """Steps and the sum of ``k`` in each of :data:`SNR_ZONES` (``snr``, ``k``: (T,))."""
    rel_db = 10.0 * np.log10(np.asarray(snr, float) / nominal)
    out = {}
    for name, lo, hi in SNR_ZONES:
        sel = (rel_db >= lo) & (rel_db < hi)
        out[name] = {"steps": int(sel.sum()), "k_sum": int(np.asarray(k)[sel].sum())}
    return out


def fleet_result(spec: RunSpec, planner) -> dict:
    """One experiment run of a fleet as a plain dict (the keys of
    :func:`execute`, plus ``per_uav``: ``names``, ``control``,
    ``sensing``, ``mean_k``, each (M,)); with ``keep_trace`` the trace arrays are (T, M)."""
    from ..simulation import simulate_fleet  # lazy, as in execute
    from ..simulation.record import tracking_errors

    fleet = spec.scenario
    run = simulate_fleet(fleet, planner, spec.seed, spec.steps)
    out = {"row": spec.row, "seed": spec.seed, **run.numbers()}
    T = spec.steps
    x_des = np.stack([sc.desired(np.arange(T + 1)) for sc in fleet.uavs], axis=1)
    out["tracking"] = tracking_errors(run.x, run.means, x_des)
    out["per_uav"] = {
        "names": list(run.uav_names),
        "control": run.per_uav_control.tolist(),
        "sensing": run.per_uav_sensing.tolist(),
        "mean_k": run.per_uav_mean_k.tolist(),
    }
    if spec.keep_trace:
        out["trace"] = {
            "x": run.x,
            "x_des": x_des,
            "k": run.k,
            "cum_control": np.cumsum(run.control_costs, axis=0),
            "cum_sensing": np.cumsum(run.sensing_costs, axis=0),
        }
    return out


def map_calibration(belief, true_map, visited) -> dict:
    """How well a map belief knows the true map on the ``visited`` nodes (a bool (n,) mask):
    ``visited_nodes``, ``coverage95`` (the fraction of them with ``|mu - o| <= 1.96 std``),
    ``rmse_db`` (of ``mu - o``) and ``mean_std_db``; ``o`` is the true map at the nodes."""
    nodes = belief.nodes
    truth = true_map.offset(nodes[:, 0], nodes[:, 1])
    mu, sd = np.asarray(belief.mean), belief.node_std
    sel = np.asarray(visited, bool)
    n = int(sel.sum())
    if n == 0:
        return {"visited_nodes": 0, "coverage95": None, "rmse_db": None, "mean_std_db": None}
    err = mu[sel] - truth[sel]
    return {
        "visited_nodes": n,
        "coverage95": float(np.mean(np.abs(err) <= 1.96 * sd[sel])),
        "rmse_db": float(np.sqrt(np.mean(err**2))),
        "mean_std_db": float(np.mean(sd[sel])),
    }


def _visited(belief, runs) -> np.ndarray:
    """Nodes at a corner of a cell some reading of ``runs`` was attributed to (n,) bool."""
    mask = np.zeros(belief.n, bool)
    for run in runs:
        pts = run.reading_points
        ok = np.all(np.isfinite(pts), axis=1)
        if ok.any():
            idx, _ = belief.weights(pts[ok])
            mask[idx.ravel()] = True
    return mask


def flights_result(spec: RunSpec, planner) -> dict:
    """A run of ``spec.flights`` consecutive flights (design.md, "Channel-map learning"):
    the keys of :func:`execute` summed (costs) or pooled (times, statuses, ``k``) over the
    flights, plus ``flights``: one dict per flight with its ``control_cost``,
    ``sensing_cost``, ``total_cost``, ``mean_subcarriers``, the mean ``k`` and steps in
    unexplored areas (:data:`UNEXPLORED_STD_RATIO`) and, on a learned map, the belief's
    :func:`map_calibration` at the flight's end on the nodes visited so far."""
    from ..simulation import simulate_flights  # lazy, as in execute
    from ..simulation.record import tracking_errors

    sc = spec.scenario
    runs = simulate_flights(sc, planner, spec.seed, getattr(spec, "flights", 1), spec.steps)
    per = [r.numbers() for r in runs]
    counts: dict[str, int] = {}
    for p in per:
        for k, v in p["status_counts"].items():
            counts[k] = counts.get(k, 0) + v
    gaps = [p["gap_max"] for p in per if math.isfinite(p["gap_max"])]
    out = {
        "row": spec.row,
        "seed": spec.seed,
        "control_cost": float(sum(p["control_cost"] for p in per)),
        "sensing_cost": float(sum(p["sensing_cost"] for p in per)),
        "total_cost": float(sum(p["total_cost"] for p in per)),
        "mean_subcarriers": float(np.mean([r.k.mean() for r in runs])),
        "plan_times": np.concatenate([p["plan_times"] for p in per]),
        "solve_times": np.concatenate([p["solve_times"] for p in per]),
        "status_counts": dict(sorted(counts.items())),
        "gap_max": max(gaps) if gaps else math.nan,
        "nodes_mean": float(np.mean([p["nodes_mean"] for p in per])),
    }
    x_des = sc.desired(np.arange(spec.steps + 1))
    # RMS over the steps 1..T of every flight (tracking_errors drops the first row)
    out["tracking"] = tracking_errors(
        np.concatenate([runs[0].x[:1], *(r.x[1:] for r in runs)]),
        np.concatenate([runs[0].means[:1], *(r.means[1:] for r in runs)]),
        np.concatenate([x_des[:1], *([x_des[1:]] * len(runs))]),
    )
    learned = sc.sensing.channel == "learned"
    prior_std = sc.sensing.map_prior_std_db if learned else None
    flights = []
    for f, (run, p) in enumerate(zip(runs, per, strict=True)):
        entry = {
            "flight": f,
            "control_cost": p["control_cost"],
            "sensing_cost": p["sensing_cost"],
            "total_cost": p["total_cost"],
            "mean_subcarriers": p["mean_subcarriers"],
        }
        if learned and run.map_std_before is not None:
            unexplored = run.map_std_before > UNEXPLORED_STD_RATIO * prior_std
            entry["unexplored_steps"] = int(unexplored.sum())
            entry["unexplored_mean_k"] = (
                float(run.k[unexplored].mean()) if unexplored.any() else None
            )
        if learned and run.map_belief is not None:
            b = run.map_belief
            entry["map"] = map_calibration(b, sc.sensing.true_map, _visited(b, runs[: f + 1]))
        flights.append(entry)
    out["flights"] = flights
    faults = [r.fault_counts() for r in runs]
    if any(fc is not None for fc in faults):
        out["fault_counts"] = {
            key: int(sum(fc[key] for fc in faults if fc))
            for key in ("dropped", "outliers", "gated")
        }
    if sc.sensing.varying:
        zones = [snr_zones(r.snr, r.k, sc.sensing.snr) for r in runs]
        out["snr_zones"] = {
            z: {m: sum(zz[z][m] for zz in zones) for m in ("steps", "k_sum")} for z in zones[0]
        }
    if spec.keep_trace:
        first = runs[0]
        out["trace"] = {
            "x": first.x,
            "x_des": x_des,
            "k": first.k,
            "cum_control": np.cumsum(first.control_costs),
            "cum_sensing": np.cumsum(first.sensing_costs),
            "snr": first.snr,
            "flight_x": np.stack([r.x for r in runs]),
        }
        if learned and runs[-1].map_belief is not None:
            b = runs[-1].map_belief
            out["trace"]["map_x"], out["trace"]["map_y"] = np.array(b.x), np.array(b.y)
            out["trace"]["map_mean"] = np.stack([np.array(r.map_belief.mean) for r in runs])
            out["trace"]["map_std"] = np.stack([r.map_belief.node_std for r in runs])
    return out
