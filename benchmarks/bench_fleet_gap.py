"""The exact fleet schedule's certified gap against its time limit (design.md, "Fleet").

A closed loop of ``fleet-coupled`` (round) on a fleet gives the UAVs' beliefs at every
slot; at the chosen slots ``fleet-coupled-exact`` then plans from those beliefs with each
time limit in turn (a fresh planner per slot and limit, so no warm start carries over).
Prints, per time limit: the median and max relative gap (``gap / max(1, |objective|)``),
how many slots are proved within the tolerance, the median nodes and nodes per second,
then one line per slot and limit.

Usage: ``python benchmarks/bench_fleet_gap.py [--fleet fleet-4] [--alpha 1e-3]
[--slots 0 10 20 30 39] [--time-limits 1 10] [--tol 1e-6] [--seed 0]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scc_opt import Belief, load_fleet, load_planner, simulate_fleet


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="fleet-4")
    ap.add_argument("--alpha", type=float, default=None, help="default: the fleet's")
    ap.add_argument("--uavs", type=int, default=None, help="the first M UAVs")
    ap.add_argument("--slots", type=int, nargs="+", default=[0, 10, 20, 30, 39])
    ap.add_argument("--time-limits", type=float, nargs="+", default=[1.0, 10.0])
    ap.add_argument("--tol", type=float, default=1e-6, help="relative gap counted as proved")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    over = {} if args.alpha is None else {"alpha": args.alpha}
    if args.uavs is not None:
        over["uavs"] = args.uavs
    fleet = load_fleet(args.fleet, **over)
    steps = max(args.slots) + 1
    run = simulate_fleet(fleet, load_planner("fleet-coupled", fleet), seed=args.seed, steps=steps)
    print(
        f"{args.fleet}: M = {fleet.M}, budget {fleet.slot_budget}, alpha"
        f" {fleet.uavs[0].goal.alpha:g}; slots {args.slots} of a fleet-coupled (round)"
        f" closed loop, seed {args.seed}"
    )
    rows = []
    for tl in args.time_limits:
        for t in args.slots:
            planner = load_planner(
                "fleet-coupled-exact",
                fleet,
                time_limit_s=tl,
                node_limit=10**7,
                sensing_tol=args.tol,
            )
            planner.reset()
            beliefs = [Belief(run.means[t, i], run.covs[t, i]) for i in range(fleet.M)]
            t0 = time.perf_counter()
            plan = planner.plan(beliefs, t)
            wall = time.perf_counter() - t0
            rel = plan.gap / max(1.0, abs(plan.objective))
            rows.append((tl, t, plan.objective, plan.bound, rel, plan.nodes, wall, plan.status))
    print("| time limit s | median rel. gap | max rel. gap | proved | median nodes | nodes/s |")
    print("|---|---|---|---|---|---|")
    for tl in args.time_limits:
        r = [x for x in rows if x[0] == tl]
        rel = np.array([x[4] for x in r])
        nodes = np.array([x[5] for x in r])
        walls = np.array([x[6] for x in r])
        proved = int(np.sum(rel <= args.tol))
        print(
            f"| {tl:g} | {np.median(rel):.2e} | {rel.max():.2e} | {proved}/{len(r)} |"
            f" {np.median(nodes):.0f} | {nodes.sum() / walls.sum():.0f} |"
        )
    for tl, t, obj, bound, rel, nodes, wall, status in rows:
        print(
            f"limit {tl:g} s, slot {t}: objective {obj:.6f}, bound {bound:.6f}, rel. gap"
            f" {rel:.2e}, {nodes} nodes, {wall:.2f} s, {status}"
        )


if __name__ == "__main__":
    main()
