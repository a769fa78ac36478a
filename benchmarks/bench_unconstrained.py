"""Unconstrained control QP: our plan() against a bare Cholesky solve of the same system.

For ``efe-n10`` and ``ce-n10`` (default backend) on the closed-loop beliefs of one paper
run (seed 0, every step), in the run's order, the planner reset before each of 5 repeats;
per step the min over the repeats, then medians:

* ``plan``: ``planner.plan(belief, step)`` (the step's data from the belief, the solve,
  the KKT certificate, the plan checks, the sensing rule, the ``Plan``);
* ``bare``: scipy's ``cho_factor(H)`` + ``cho_solve`` of the step's ``H`` and ``f``
  when ``H`` changed since the previous step (the covariance changed, or the first step),
  ``cho_solve`` with the kept factor when it did not (the covariance reaches its fixed
  point and stays there, bit for bit). Building ``H`` and ``f`` is not timed.

Each step times ``plan`` and then ``bare``, so both see the same machine. Rows: the steps
where the covariance changed, the steps where it repeated, and all steps.

Run: ``python benchmarks/bench_unconstrained.py [--steps T] [--repeat R]``.
"""

import argparse
import time

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from scc_opt import Belief, Scenario, load_planner, simulate


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="steps (default: the run's)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    sc = Scenario.paper()
    steps = args.steps or sc.steps
    clock = time.perf_counter
    for name in ("efe-n10", "ce-n10"):
        planner = load_planner(name, sc)
        run = simulate(sc, planner, seed=0, steps=steps)
        cq = planner.control.exact.cq
        beliefs = [Belief(run.means[t], run.covs[t]) for t in range(steps)]
        data = [
            cq.fill(b.mean, b.cov, planner.control.desired.window(t), np.zeros(2))
            for t, b in enumerate(beliefs)
        ]
        neg_f = [-d.f for d in data]
        new = np.array(
            [t == 0 or not np.array_equal(data[t].H, data[t - 1].H) for t in range(steps)]
        )
        plan_t = np.full((args.repeat, steps), np.inf)
        bare_t = np.full((args.repeat, steps), np.inf)
        for rep in range(args.repeat):
            planner.reset()
            factor = None
            for t, b in enumerate(beliefs):
                t0 = clock()
                planner.plan(b, t)
                t1 = clock()
                if new[t]:
                    factor = cho_factor(data[t].H)
                cho_solve(factor, neg_f[t])
                t2 = clock()
                plan_t[rep, t], bare_t[rep, t] = t1 - t0, t2 - t1
        p, s = plan_t.min(axis=0) * 1e6, bare_t.min(axis=0) * 1e6
        for label, sel in (
            ("covariance changed", new),
            ("covariance repeated", ~new),
            ("all steps", np.ones(steps, bool)),
        ):
            if not sel.any():
                continue
            mp, ms = np.median(p[sel]), np.median(s[sel])
            print(
                f"{name}, {label} ({sel.sum()} steps): plan {mp:.1f} us, bare {ms:.1f} us,"
                f" plan / bare = {mp / ms:.2f}"
            )


if __name__ == "__main__":
    main()
