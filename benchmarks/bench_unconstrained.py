"""Unconstrained control QP: our plan() against a bare Cholesky solve of the same system.

For ``efe-n10`` and ``ce-n10`` (default backend) on 200 closed-loop beliefs of the paper
scenario, interleaved per belief, min over 5 repeats, then medians:

* ``plan``: ``planner.plan(belief, step)`` (condensed fill, solve, KKT certificate, plan
  checks, the sensing rule, the ``Plan``);
* ``fill``: the condensed data alone (``H``, ``f`` from the belief);
* ``bare``: ``scipy.linalg.cho_factor(H)`` + ``cho_solve`` of that ``H`` and ``f``.

Run: ``python benchmarks/bench_unconstrained.py``.
"""

import time

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from scc_opt import Belief, Scenario, load_planner, simulate


def best(fn, repeat=5):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main():
    sc = Scenario.paper()
    for name in ("efe-n10", "ce-n10"):
        planner = load_planner(name, sc)
        run = simulate(sc, planner, seed=0, steps=200)
        cq = planner.control.exact.cq
        plan_t, fill_t, bare_t = [], [], []
        for t in range(200):
            b = Belief(run.means[t], run.covs[t])
            xd = planner.control.desired.window(t)
            data = cq.fill(b.mean, b.cov, xd, np.zeros(2))
            plan_t.append(best(lambda b=b, t=t, p=planner: p.plan(b, t)))
            fill_t.append(best(lambda b=b, xd=xd, c=cq: c.fill(b.mean, b.cov, xd, np.zeros(2))))
            bare_t.append(best(lambda d=data: cho_solve(cho_factor(d.H), -d.f)))
        p, f, s = (1e6 * np.median(x) for x in (plan_t, fill_t, bare_t))
        print(
            f"{name}: plan {p:.1f} us, fill {f:.1f} us, bare cho_factor+cho_solve {s:.1f} us,"
            f" plan / bare = {p / s:.2f}"
        )


if __name__ == "__main__":
    main()
