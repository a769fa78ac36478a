"""The closed-loop cost of a plan deadline, paired against no deadline (docs/results.md,
"Plan deadlines").

For each planner and seed the closed loop runs twice on the same disturbances, without a
deadline and with ``deadline_ms``, beside ``--load`` busy processes (the spin loops of
``scc-opt bench --load``); reported: the per-seed total cost J of both and their paired
difference (mean and range), plan-time p50/p99 [ms] of both, and the statuses of the runs
with the deadline. Whether the deadline is reached depends on the machine and its load, so
these are measurements, not assertions.

Usage::

    python benchmarks/deadline_cost.py --planners coupled-n10-exact joint-n10 \\
        --scenario path-loss --seeds 4 --steps 60 --deadline-ms 20 --load 2
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

import scc_opt as so
from scc_opt.bench.load import busy_processes
from scc_opt.model import load_scenario
from scc_opt.simulation.single import simulate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--planners", nargs="+", default=["coupled-n10-exact", "joint-n10"])
    ap.add_argument("--scenario", default="path-loss")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--deadline-ms", type=float, default=20.0)
    ap.add_argument("--load", type=int, default=2)
    ap.add_argument("--out", help="write the numbers as JSON here")
    a = ap.parse_args(argv)
    sc = load_scenario(a.scenario)
    doc = {"scenario": sc.name, "steps": a.steps, "deadline_ms": a.deadline_ms, "load": a.load}
    rows = []
    with busy_processes(a.load):
        for name in a.planners:
            cost = {"none": [], "deadline": []}
            times = {"none": [], "deadline": []}
            statuses = Counter()
            for seed in range(a.seeds):
                for key, kw in (("none", {}), ("deadline", {"deadline_ms": a.deadline_ms})):
                    run = simulate(sc, so.load_planner(name, sc, **kw), seed=seed, steps=a.steps)
                    cost[key].append(run.total_cost)
                    times[key].append(run.plan_times[1:] * 1e3)
                    if key == "deadline":
                        statuses.update(run.status_counts())
            d = np.array(cost["deadline"]) - np.array(cost["none"])
            pct = {k: np.percentile(np.concatenate(v), [50, 99]).tolist() for k, v in times.items()}
            row = {
                "planner": name,
                "J_none": cost["none"],
                "J_deadline": cost["deadline"],
                "dJ_mean": float(d.mean()),
                "dJ_min": float(d.min()),
                "dJ_max": float(d.max()),
                "plan_ms_p50_p99": pct,
                "statuses_with_deadline": dict(statuses),
            }
            rows.append(row)
            print(
                f"{name:<20} J none {np.mean(cost['none']):10.2f}  J deadline"
                f" {np.mean(cost['deadline']):10.2f}  dJ mean {d.mean():+9.3f}"
                f" [{d.min():+.3f}, {d.max():+.3f}]  p50/p99 none {pct['none'][0]:.1f}/"
                f"{pct['none'][1]:.1f}  deadline {pct['deadline'][0]:.1f}/{pct['deadline'][1]:.1f}"
                f" ms  {dict(statuses)}",
                flush=True,
            )
    doc["rows"] = rows
    if a.out:
        with open(a.out, "w") as f:
            json.dump(doc, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
