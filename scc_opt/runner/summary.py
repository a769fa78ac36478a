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

__all__ = ["summarize", "stat", "TRACKING"]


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
    }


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
                lo, hi = entry["total_cost"]["ci95"]
                entry["verdict"] = "a lower" if hi < 0 else ("a higher" if lo > 0 else "tie")
                out.append(entry)
    return out
