"""Exact sensing on closed-loop beliefs, with and without the integer envelope
(docs/results.md, "Exact sensing at every alpha").

For each alpha, ``coupled-n10-exact`` flies the paper scenario's closed loop (seed 0) twice
per repeat, interleaved: with the integer envelope (the default) and without it
(``CoupledSensing.envelope = False``, the search before it). Both fly the same
disturbances, so their beliefs agree as long as their schedules do (the two searches prove
the same optimum within ``sensing_tol``). Reported per alpha and variant: the plan time's
median and p95 (ms; a measurement on this machine), the B&B nodes' median and max, the
statuses ("optimal": proven within ``sensing_tol``, absolute and relative), the largest
certified gap (absolute), and whether the two variants' schedules
agree at every step.

Usage::

    python benchmarks/exact_sensing.py [--alphas 1e-3 1e-2 1e-1] [--steps 100] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from scc_opt import load_planner, load_scenario
from scc_opt.simulation.single import simulate


def fly(alpha: float, steps: int, envelope: bool):
    sc = load_scenario("paper", alpha=alpha)
    planner = load_planner("coupled-n10-exact", sc)
    planner.rule.program.envelope = envelope
    return simulate(sc, planner, seed=0, steps=steps), planner.rule.program.tol


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alphas", type=float, nargs="+", default=[1e-3, 1e-2, 1e-1])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    out = []
    print(
        f"{'alpha':>7s} {'envelope':>8s} {'median ms':>10s} {'p95 ms':>8s} "
        f"{'nodes med/max':>14s} {'max gap':>9s}  statuses"
    )
    for alpha in args.alphas:
        times = {True: [], False: []}
        runs = {}
        for _ in range(args.repeat):
            for env in (False, True):  # interleaved: drift in the machine hits both
                run, tol = fly(alpha, args.steps, env)
                times[env].append(1e3 * np.asarray(run.plan_times[1:]))  # step 0: warm-up
                runs[env] = run
        same_k = bool(np.array_equal(runs[True].k, runs[False].k))
        for env in (False, True):
            run = runs[env]
            t = np.concatenate(times[env])
            gaps = np.asarray(run.gaps, float)
            nodes = np.asarray(run.nodes)
            row = {
                "alpha": alpha,
                "envelope": env,
                "steps": args.steps,
                "repeat": args.repeat,
                "plan_ms_median": float(np.median(t)),
                "plan_ms_p95": float(np.percentile(t, 95)),
                "nodes_median": float(np.median(nodes)),
                "nodes_max": int(nodes.max()),
                "gap_max": float(np.nanmax(gaps)),
                "statuses": dict(Counter(str(s) for s in run.statuses)),
                "same_schedule": same_k,
                "sensing_tol": tol,
            }
            out.append(row)
            print(
                f"{alpha:7.0e} {str(env):>8s} {row['plan_ms_median']:10.1f} "
                f"{row['plan_ms_p95']:8.1f} {row['nodes_median']:>7.0f}/{row['nodes_max']:<6d} "
                f"{row['gap_max']:9.2e}  {row['statuses']}"
            )
        print(f"{'':7s} schedules equal at every step: {same_k}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
