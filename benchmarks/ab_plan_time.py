"""Median plan time of planners in two source trees, measured side by side (A/B).

Each measurement is a fresh process that imports ``scc_opt`` from one tree (``PYTHONPATH``),
records 120 closed-loop beliefs of the planner on the paper scenario (seed 0), warms the
planner up on the first 20 and times ``plan()`` on the other 100; the median is kept. The two
trees alternate (A B A B ...) for ``--pairs`` pairs, and the ratio reported is the median of
B over the median of A, with the per-pair ratios beside it. Only public tools are used.

Usage (e.g. a checkout of an older commit beside this one)::

    git worktree add ../old <commit>
    python benchmarks/ab_plan_time.py ../old . --planners efe-n10 coupled-n10 \\
        "coupled-one-step:cvxpy" --pairs 4

A planner given as ``name:backend`` is built with that control backend.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

CHILD = r"""
import sys, time, numpy as np, scc_opt as so
name, backend = sys.argv[1], sys.argv[2]
sc = so.Scenario.paper()
kw = {"backend": backend} if backend else {}
p = so.load_planner(name, sc, **kw)
r = so.simulate(sc, so.load_planner(name, sc), seed=0, steps=120)
bel = [so.Belief(r.means[t], r.covs[t]) for t in range(120)]
for t in range(20):
    p.plan(bel[t], t)
ts = []
for t in range(20, 120):
    t0 = time.perf_counter()
    p.plan(bel[t], t)
    ts.append(time.perf_counter() - t0)
print(np.median(ts) * 1e3)
"""


def measure(tree: Path, planner: str) -> float:
    name, _, backend = planner.partition(":")
    env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, name, backend],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="tree A (the reference)")
    ap.add_argument("b", type=Path, help="tree B")
    ap.add_argument("--planners", nargs="+", required=True)
    ap.add_argument("--pairs", type=int, default=4)
    args = ap.parse_args(argv)
    print("| planner | A median ms | B median ms | B/A | per-pair B/A |")
    print("|---|---|---|---|---|")
    for planner in args.planners:
        a, b = [], []
        for _ in range(args.pairs):
            a.append(measure(args.a, planner))
            b.append(measure(args.b, planner))
        a, b = np.array(a), np.array(b)
        pairs = " ".join(f"{x:.2f}" for x in b / a)
        ratio = np.median(b) / np.median(a)
        print(f"| {planner} | {np.median(a):.3f} | {np.median(b):.3f} | {ratio:.2f} | {pairs} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
