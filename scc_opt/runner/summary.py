"""The ``summary.json`` document of an experiment: per-row means, CIs and paired differences.

Each row's metrics over its seeds are a mean, a sample std and a Student-t 95% CI
(:func:`stat`); :func:`summarize` builds the document from the per-run results of
:mod:`.runs` in row/seed order; ``docs/cli.md`` describes its schema.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from ..planning.base import OPTIMAL_STATUSES
from ..simulation.record import TRACKING_METRICS as TRACKING
from .experiment import METRICS, Experiment

__all__ = ["summarize", "stat", "closure_stat", "TRACKING"]


def stat(values: np.ndarray) -> dict:
    """``{"mean", "std", "ci95": [lo, hi]}`` of ``values`` (n,): the sample std (ddof 1) and
    the Student-t 95% interval of the mean (0 and ``[mean, mean]`` for one value)."""
    n = values.size
    mean = float(values.mean())
    std = float(values.std(ddof=1)) if n > 1 else 0.0
    half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else 0.0
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half]}


def summarize(exp: Experiment, results: list[dict]) -> dict:
    """The ``summary.json`` document (schema: ``docs/cli.md``) of ``results`` (one dict per
    run, from :func:`~.runs.execute`)."""
    rows_out = []
    by_row: dict[int, list[dict]] = {}
    for r in results:
        by_row.setdefault(r["row"], []).append(r)
    for i, row in enumerate(exp.rows):
        rs = by_row[i]
        plan_ms = np.concatenate([r["plan_times"] for r in rs]) * 1e3
        solve_ms = np.concatenate([r["solve_times"] for r in rs]) * 1e3
        counts: dict[str, int] = {}
        for r in rs:
            for k, v in r["status_counts"].items():
                counts[k] = counts.get(k, 0) + v
        out = {
            "planner": row.planner.name,
            "type": row.planner.type,
            "params": row.params,
            **{m: stat(np.array([r[m] for r in rs])) for m in METRICS[:3]},
            "mean_subcarriers": float(np.mean([r["mean_subcarriers"] for r in rs])),
            "plan_time_ms": {
                "median": float(np.median(plan_ms)),
                "p95": float(np.percentile(plan_ms, 95)),
            },
            "solve_time_ms": {"median": float(np.median(solve_ms))},
            "status_counts": dict(sorted(counts.items())),
            "non_optimal_steps": int(
                sum(v for k, v in counts.items() if k not in OPTIMAL_STATUSES)
            ),
        }
        zoned = [r["snr_zones"] for r in rs if "snr_zones" in r]
        if zoned:  # a varying channel: the mean k met in each SNR zone, pooled over seeds
            out["k_by_snr_zone"] = {}
            for zone in zoned[0]:
                n = sum(z[zone]["steps"] for z in zoned)
                ksum = sum(z[zone]["k_sum"] for z in zoned)
                out["k_by_snr_zone"][zone] = {
                    "steps": n,
                    "mean_k": ksum / n if n else None,
                }
        faulty = [r["fault_counts"] for r in rs if "fault_counts" in r]
        if faulty:  # steps dropped, corrupted and gated, summed over seeds
            out["fault_counts"] = {
                key: int(sum(f[key] for f in faulty)) for key in ("dropped", "outliers", "gated")
            }
        if "per_uav" in rs[0]:  # a fleet: per-UAV means over seeds (design.md, "Fleet")
            out["per_uav"] = {
                "names": list(rs[0]["per_uav"]["names"]),
                **{
                    m: np.mean([r["per_uav"][m] for r in rs], axis=0).tolist()
                    for m in ("control", "sensing", "mean_k")
                },
            }
        gaps = [r["gap_max"] for r in rs if np.isfinite(r["gap_max"])]
        if gaps:
            out["integer_gap_max"] = float(max(gaps))
            out["nodes_mean"] = float(np.mean([r["nodes_mean"] for r in rs]))
        if "flights" in rs[0]:  # design.md, "Channel-map learning": per flight over seeds
            out["per_flight"] = _per_flight(rs)
        tracked = [r["tracking"] for r in rs if "tracking" in r]
        if tracked:  # means over seeds of each run's RMS errors (design.md, "Simulation")
            out["tracking"] = {m: stat(np.array([t[m] for t in tracked])) for m in TRACKING}
            out["tracking"]["max_azimuth_rad"] = float(max(t["max_azimuth_rad"] for t in tracked))
        rows_out.append(out)
    return {
        "experiment": exp.name,
        "description": exp.description,
        "scenario": exp.scenario.name,
        "seeds": list(exp.seeds),
        "steps": exp.steps,
        "rows": rows_out,
        "paired_differences": _paired(exp, results),
        "references": list(exp.references),
        **({"flights": exp.flights} if exp.flights > 1 else {}),
        **({"closure": _closure(exp, results)} if exp.closure else {}),
    }


def _mean_of(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _per_flight(rs: list[dict]) -> list[dict]:
    """Per flight: the costs' :func:`stat` over seeds, the mean ``k``, the steps and mean
    ``k`` in unexplored areas and the map's calibration, averaged over seeds."""
    out = []
    for f in range(len(rs[0]["flights"])):
        fl = [r["flights"][f] for r in rs]
        entry = {
            "flight": f + 1,
            **{m: stat(np.array([x[m] for x in fl])) for m in METRICS[:3]},
            "mean_subcarriers": float(np.mean([x["mean_subcarriers"] for x in fl])),
        }
        if "unexplored_steps" in fl[0]:
            entry["unexplored_steps"] = float(np.mean([x["unexplored_steps"] for x in fl]))
            entry["unexplored_mean_k"] = _mean_of(x["unexplored_mean_k"] for x in fl)
        if "map" in fl[0]:
            cov = [x["map"]["coverage95"] for x in fl if x["map"]["coverage95"] is not None]
            entry["map"] = {
                "visited_nodes": float(np.mean([x["map"]["visited_nodes"] for x in fl])),
                "coverage95": _mean_of(cov),
                "coverage95_min": float(min(cov)) if cov else None,
                "rmse_db": _mean_of(x["map"]["rmse_db"] for x in fl),
                "mean_std_db": _mean_of(x["map"]["mean_std_db"] for x in fl),
            }
        out.append(entry)
    return out


#: Bootstrap resamples of a closure's CI, and the fixed seed of their generator (the summary
#: is reproducible).
CLOSURE_RESAMPLES, CLOSURE_SEED = 4000, 0


def closure_stat(j_blind, j_learned, j_oracle) -> dict:
    """``closure = mean(J_blind - J_learned) / mean(J_blind - J_oracle)`` over paired seeds
    ((n,) each), with the 95% percentile interval of :data:`CLOSURE_RESAMPLES` paired
    bootstrap resamples of the seeds (generator seeded with :data:`CLOSURE_SEED`)."""
    b, l, o = (np.asarray(v, dtype=float) for v in (j_blind, j_learned, j_oracle))
    num, den = b - l, b - o
    value = float(num.mean() / den.mean()) if den.mean() != 0 else math.nan
    n = b.size
    if n < 2:
        return {"closure": value, "ci95": [value, value], "gap_blind_oracle": float(den.mean())}
    rng = np.random.default_rng(CLOSURE_SEED)
    idx = rng.integers(0, n, size=(CLOSURE_RESAMPLES, n))
    dm = den[idx].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        boot = num[idx].mean(axis=1) / dm
    boot = boot[np.isfinite(boot)]
    lo, hi = np.percentile(boot, [2.5, 97.5]) if boot.size else (math.nan, math.nan)
    return {"closure": value, "ci95": [float(lo), float(hi)], "gap_blind_oracle": float(den.mean())}


def _closure(exp: Experiment, results: list[dict]) -> list[dict]:
    """Each ``[[closure]]`` table's closure per flight and over all flights, at every
    scenario point where the three rows exist."""
    per_row: dict[int, dict[int, dict]] = {}
    for r in results:
        per_row.setdefault(r["row"], {})[r["seed"]] = r
    out = []
    for tb in exp.closure:
        for il, rl in enumerate(exp.rows):
            if rl.planner.name != tb["learned"]:
                continue
            match = {}
            for role in ("blind", "oracle"):
                for i, rr in enumerate(exp.rows):
                    if rr.planner.name == tb[role] and rr.scenario_point == rl.scenario_point:
                        match[role] = i
            if len(match) < 2:
                continue
            ib, io = match["blind"], match["oracle"]

            def costs(i, f=None):
                if f is None:
                    return [per_row[i][s]["total_cost"] for s in exp.seeds]
                return [per_row[i][s]["flights"][f]["total_cost"] for s in exp.seeds]

            entry = {**tb, "params": rl.params}
            if "flights" in per_row[il][exp.seeds[0]]:
                F = len(per_row[il][exp.seeds[0]]["flights"])
                entry["per_flight"] = [
                    {"flight": f + 1, **closure_stat(costs(ib, f), costs(il, f), costs(io, f))}
                    for f in range(F)
                ]
            entry["cumulative"] = closure_stat(costs(ib), costs(il), costs(io))
            out.append(entry)
    return out


def _paired(exp: Experiment, results: list[dict]) -> list[dict]:
    """Per-seed differences ``a - b`` of each metric, at matching scenario parameters."""
    out = []
    per_row = {}
    for r in results:
        per_row.setdefault(r["row"], {})[r["seed"]] = r
    for a, b in exp.paired:
        for ia, ra in enumerate(exp.rows):
            if ra.planner.name != a:
                continue
            for ib, rb in enumerate(exp.rows):
                if rb.planner.name != b or ra.scenario_point != rb.scenario_point:
                    continue
                oa, ob = dict(ra.swept_options), dict(rb.swept_options)
                if any(oa[k] != ob[k] for k in oa.keys() & ob.keys()):
                    continue  # both swept on this option: pair equal values only
                entry = {"a": a, "b": b, "params_a": ra.params, "params_b": rb.params}
                for m in ("control_cost", "sensing_cost", "total_cost"):
                    d = np.array([per_row[ia][s][m] - per_row[ib][s][m] for s in exp.seeds])
                    entry[m] = stat(d)
                if "flights" in per_row[ia][exp.seeds[0]]:  # per flight too
                    F = len(per_row[ia][exp.seeds[0]]["flights"])
                    entry["per_flight_total_cost"] = [
                        stat(
                            np.array(
                                [
                                    per_row[ia][s]["flights"][f]["total_cost"]
                                    - per_row[ib][s]["flights"][f]["total_cost"]
                                    for s in exp.seeds
                                ]
                            )
                        )
                        for f in range(F)
                    ]
                lo, hi = entry["total_cost"]["ci95"]
                entry["verdict"] = "a lower" if hi < 0 else ("a higher" if lo > 0 else "tie")
                out.append(entry)
    return out
