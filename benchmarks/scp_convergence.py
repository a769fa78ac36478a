"""Does the joint planner's SCP converge, and at what closed-loop cost and latency?
(docs/results.md, "Joint planner (SCP)").

For each planner (default ``joint-n10-linear`` and ``joint-n10``) and seed, the closed loop
runs on the same disturbances (paired); every plan's ``scp_status`` and ``scp_iterations``
and its wall time are recorded. Reported per planner: the share of steps whose SCP stopped
on ``scp_tol`` (``converged``), the iterations' median and p95, the plan time's median and
p95 (ms; a measurement on this machine, not an assertion), and the total cost J per seed
with the paired difference of each planner against the first.

Usage::

    python benchmarks/scp_convergence.py --scenario ckm-zones --seeds 4 [--steps 628]
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np

import scc_opt as so
from scc_opt.model import load_scenario
from scc_opt.simulation.single import simulate


def _timed(planner, rec):
    plan = planner.plan

    def wrapped(belief, step):
        t0 = time.perf_counter()
        p = plan(belief, step)
        rec.append((p.info.get("scp_status"), p.info.get("scp_iterations", 0),
                    1e3 * (time.perf_counter() - t0)))  # fmt: skip
        return p

    planner.plan = wrapped


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--planners", nargs="+", default=["joint-n10-linear", "joint-n10"])
    ap.add_argument("--scenario", default="ckm-zones")
    ap.add_argument("--alpha", type=float, default=None)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    over = {} if a.alpha is None else {"alpha": a.alpha}
    sc = load_scenario(a.scenario, **over)
    T = a.steps or sc.steps
    out = {"scenario": a.scenario, "alpha": sc.goal.alpha, "steps": T, "planners": {}}
    Js = {}
    for name in a.planners:
        rec, J = [], []
        for seed in range(a.seeds):
            p = so.load_planner(name, sc)
            _timed(p, rec)
            J.append(float(simulate(sc, p, seed=seed, steps=T).total_cost))
        st = Counter(r[0] for r in rec)
        its = np.array([r[1] for r in rec], dtype=float)
        ms = np.array([r[2] for r in rec])
        Js[name] = np.array(J)
        out["planners"][name] = {
            "converged_share": st.get("converged", 0) / len(rec),
            "statuses": dict(st),
            "iterations_median": float(np.median(its)),
            "iterations_p95": float(np.percentile(its, 95)),
            "plan_ms_median": float(np.median(ms)),
            "plan_ms_p95": float(np.percentile(ms, 95)),
            "J": J,
            "J_mean": float(np.mean(J)),
        }
        r = out["planners"][name]
        print(
            f"{name}: converged {100 * r['converged_share']:.1f}% of {len(rec)} steps,"
            f" iterations median {r['iterations_median']:.0f} p95 {r['iterations_p95']:.0f},"
            f" plan ms median {r['plan_ms_median']:.1f} p95 {r['plan_ms_p95']:.1f},"
            f" J mean {r['J_mean']:.1f}",
            flush=True,
        )
    first = a.planners[0]
    for name in a.planners[1:]:
        d = Js[name] - Js[first]
        out["planners"][name]["dJ_vs_first"] = {
            "mean": float(d.mean()),
            "min": float(d.min()),
            "max": float(d.max()),
        }
        print(f"{name} - {first}: J difference mean {d.mean():.2f} [{d.min():.2f}, {d.max():.2f}]")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
