"""Outliers with and without the innovation gate: control and total cost against fault-free.

The paper scenario over ``--seeds`` paired seeds (0 ..) and the full 628 steps, for each
planner (default ``efe-n10`` and ``coupled-n10``) in three settings:

* ``fault-free``: the paper's numbers (no faults, no gate);
* ``ungated``: ``outlier_prob = 0.02``, ``outlier_scale = 30`` (design.md, "Simulation");
* ``gated``: the same outliers and ``gate_prob = 0.999`` (design.md, "Inference").

The fault stream is its own, so every setting and planner meets the same process and
measurement noise and the same outlier steps. Printed: a markdown table of the mean control
cost ``sum J_c`` and total cost ``J`` over the seeds, the control cost against the
fault-free one (ratio of the means, and the median and max of the per-seed ratios), and the
outliers and gated steps per run.

Run: ``python benchmarks/outlier_gate.py [--seeds 20] [--steps 628] [--workers 2]``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from scc_opt import load_planner, load_scenario, simulate

SETTINGS = {
    "fault-free": {},
    "ungated": {"outlier_prob": 0.02, "outlier_scale": 30.0},
    "gated": {"outlier_prob": 0.02, "outlier_scale": 30.0, "gate_prob": 0.999},
}


def _one(args):
    planner_name, setting, seeds, steps = args
    sc = load_scenario("paper", **SETTINGS[setting])
    planner = load_planner(planner_name, sc)
    out = []
    for seed in seeds:
        run = simulate(sc, planner, seed, steps)
        out.append(
            (run.control_cost, run.total_cost, int(run.outliers.sum()), int(run.gated.sum()))
        )
    return planner_name, setting, np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=628)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--planners", nargs="+", default=["efe-n10", "coupled-n10"])
    a = ap.parse_args(argv)
    seeds = list(range(a.seeds))
    tasks = [(p, s, seeds, a.steps) for p in a.planners for s in SETTINGS]
    with ProcessPoolExecutor(a.workers) as pool:
        res = {(p, s): v for p, s, v in pool.map(_one, tasks)}
    print(
        "| planner | setting | control cost | total J | control / fault-free"
        " | per-seed ratio median (max) | outliers / run | gated / run |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for p in a.planners:
        ref = res[(p, "fault-free")][:, 0]
        for s in SETTINGS:
            v = res[(p, s)]
            ratio = v[:, 0] / ref
            print(
                f"| {p} | {s} | {v[:, 0].mean():.4g} | {v[:, 1].mean():.4g}"
                f" | {v[:, 0].mean() / ref.mean():.3f} | {np.median(ratio):.3f}"
                f" ({ratio.max():.3g}) | {v[:, 2].mean():.1f} | {v[:, 3].mean():.1f} |"
            )


if __name__ == "__main__":
    main()
