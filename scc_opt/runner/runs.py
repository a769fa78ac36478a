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

__all__ = ["execute", "snr_zones", "SNR_ZONES"]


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
