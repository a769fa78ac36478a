"""``scc-opt bench --fleet``: per-slot plan latency of fleet planners against fleet size.

For each fleet size ``M`` (the first ``M`` UAVs of the fleet file) and each fleet planner,
``repeat`` closed-loop runs of ``steps`` slots (seeds 0..repeat-1); per slot the wall time
of the fleet's ``plan()`` (every UAV's control plan plus the allocation). The first slot
of a run (solver set-up, no warm start) is left out. Reported: median and p95 in ms, the
allocation program's certified gap (absolute and relative to ``max(1, |objective|)``),
nodes, and the statuses. Timings are measurements, not assertions.
"""

from __future__ import annotations

import platform
import sys

import numpy as np

from ..core.errors import ConfigError
from ..core.files import RESULTS_DIR, check_output_file, write_output_file
from ..model.fleet import load_fleet
from ..planning.specs import load_planner
from ..simulation.fleet import simulate_fleet
from .planners import MAX_REPEAT

__all__ = ["bench_fleet", "run_fleet_bench", "DEFAULT_FLEET_PLANNERS", "DEFAULT_SIZES"]

DEFAULT_FLEET_PLANNERS = ["fleet-equal", "fleet-coupled", "fleet-coupled-exact"]
DEFAULT_SIZES = [1, 2, 4, 8, 16]


def bench_fleet(planner: str, fleet, steps: int, repeat: int) -> dict:
    """Latency statistics of one fleet planner on one fleet (module docstring)."""
    p = load_planner(planner, fleet)
    plan_t, gaps, rel, nodes, statuses = [], [], [], [], {}
    for seed in range(repeat):
        run = simulate_fleet(fleet, p, seed=seed, steps=steps)
        plan_t.append(run.plan_times[1:])
        g = run.gaps[1:]
        obj = g + run.bounds[1:]
        gaps.append(g)
        rel.append(g / np.maximum(1.0, np.abs(obj)))
        nodes.append(run.nodes[1:])
        for k, v in run.status_counts().items():
            statuses[k] = statuses.get(k, 0) + v
    ms = np.concatenate(plan_t) * 1e3
    g, r, nd = np.concatenate(gaps), np.concatenate(rel), np.concatenate(nodes)
    out = {
        "planner": planner,
        "uavs": fleet.M,
        "slot_budget": fleet.slot_budget,
        "slots_measured": int(ms.size),
        "plan_ms": {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95))},
        "status_counts": statuses,
    }
    if np.isfinite(g).any():
        out["gap"] = {"median": float(np.nanmedian(g)), "max": float(np.nanmax(g))}
        out["gap_rel"] = {"median": float(np.nanmedian(r)), "max": float(np.nanmax(r))}
        out["nodes"] = {"median": float(np.median(nd)), "max": int(nd.max())}
    return out


def run_fleet_bench(
    fleet: str,
    planners: list[str] | None = None,
    sizes: list[int] | None = None,
    steps: int = 50,
    repeat: int = 1,
    out: str | None = None,
    stream=None,
    alpha: float | None = None,
) -> int:
    """Benchmark fleet planners on the first ``M`` UAVs of ``fleet`` for each ``M`` in
    ``sizes`` (with ``alpha``, the fleet's shared ``alpha`` overridden); print a table and
    write JSON (default ``results/bench-fleet.json``)."""
    stream = sys.stdout if stream is None else stream
    if steps < 2:
        raise ConfigError(f"expected an integer >= 2, got {steps}", field="--steps")
    if not 1 <= repeat <= MAX_REPEAT:
        raise ConfigError(f"expected an integer in 1..{MAX_REPEAT}, got {repeat}", field="--repeat")
    path = check_output_file(out if out else RESULTS_DIR / "bench-fleet.json")
    base = load_fleet(fleet) if alpha is None else load_fleet(fleet, alpha=alpha)
    sizes = sizes or [m for m in DEFAULT_SIZES if m <= base.M]
    for m in sizes:
        if not 1 <= m <= base.M:
            raise ConfigError(f"expected fleet sizes in 1..{base.M}, got {m}", field="--uavs")
    names = planners or DEFAULT_FLEET_PLANNERS
    for name in names:  # every planner checked before the first is timed
        load_planner(name, base)
    rows = []
    print(
        f"{'planner':<24} {'M':>3} {'plan med':>9} {'p95':>9} {'gap max':>9} {'rel gap':>9}"
        f" {'nodes':>6}  [ms]",
        file=stream,
    )
    for m in sizes:
        fl = base.replace(uavs=m)
        for name in names:
            r = bench_fleet(name, fl, steps, repeat)
            rows.append(r)
            gap = f"{r['gap']['max']:>9.2e}" if "gap" in r else f"{'-':>9}"
            rg = f"{r['gap_rel']['max']:>9.2e}" if "gap_rel" in r else f"{'-':>9}"
            nd = f"{r['nodes']['median']:>6.0f}" if "nodes" in r else f"{'-':>6}"
            print(
                f"{name:<24} {m:>3} {r['plan_ms']['median']:>9.3f} {r['plan_ms']['p95']:>9.3f}"
                f" {gap} {rg} {nd}",
                file=stream,
                flush=True,
            )
    doc = {
        "fleet": base.name,
        "alpha": [float(sc.goal.alpha) for sc in base.uavs],
        "steps": steps,
        "repeat": repeat,
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "rows": rows,
    }
    write_output_file(path, doc)
    print(f"wrote {path}", file=stream)
    return 0
