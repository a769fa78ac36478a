"""Benchmark of the coupled sensing program (scc_opt.planning.sensing) at N = 10.

Beliefs: the posterior covariances a Kalman filter running the paper's sensing rule ``k*``
reaches from ``W0`` (steps 0, 1, 2, 5, 20), plus random SPD covariances with eigenvalues in
``[1e-3 s, s]``, ``s ~ U(1e-3, 1)`` (as in the tests' ``random_belief``).

Prints, per integer mode and bound backend: median / p95 wall time per :meth:`solve`, time
inside the relaxation solver, B&B node counts, gaps and statuses.

Usage: ``python benchmarks/bench_sensing.py [--horizon 10] [--random 5] [--alpha 1e-3]``
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from scc_opt import load_scenario
from scc_opt.planning.sensing import CoupledSensing


def kalman_beliefs(sc, steps):
    A, C, Q = np.array(sc.dynamics.A), np.array(sc.dynamics.C), np.array(sc.dynamics.Q)
    R = sc.sensing.R(sc.k_star())
    P, out = np.array(sc.W0), {}
    for t in range(max(steps) + 1):
        if t in steps:
            out[t] = P.copy()
        M = A @ P @ A.T + Q
        P = np.linalg.inv(np.linalg.inv(M) + C.T @ np.linalg.solve(R, C))
        P = 0.5 * (P + P.T)
    return [out[t] for t in steps]


def random_cov(rng):
    Qm, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    scale = rng.uniform(1e-3, 1.0)
    M = Qm @ np.diag(scale * np.exp(rng.uniform(np.log(1e-3), 0.0, 4))) @ Qm.T
    return 0.5 * (M + M.T)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--random", type=int, default=5, help="number of random beliefs")
    ap.add_argument("--alpha", type=float, default=1e-3)
    ap.add_argument("--reps", type=int, default=3, help="repeats of the fast modes")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    sc = load_scenario("paper", alpha=args.alpha)
    rng = np.random.default_rng(args.seed)
    beliefs = kalman_beliefs(sc, [0, 1, 2, 5, 20]) + [random_cov(rng) for _ in range(args.random)]
    N = args.horizon
    print(f"paper scenario, alpha={args.alpha:g}, N={N}, {len(beliefs)} beliefs, k*={sc.k_star()}")
    header = (
        f"{'mode':8s} {'bound':9s} {'median ms':>10s} {'p95 ms':>8s} {'solver ms':>10s} "
        f"{'nodes med/max':>14s} {'gap med':>10s} {'gap max':>10s}  status"
    )
    print(header)
    for mode in ("relaxed", "round", "exact"):
        for bound in ("riccati", "clarabel"):
            cs = CoupledSensing(sc, N, integer=mode, relaxation=bound)
            cs.solve(beliefs[0])  # warm-up (cvxpy compiles the DPP problem on first solve)
            reps = 1 if mode == "exact" else args.reps
            times, stimes, nodes, gaps, status = [], [], [], [], Counter()
            for W in beliefs:
                for _ in range(reps):
                    t0 = time.perf_counter()
                    r = cs.solve(W)
                    times.append(time.perf_counter() - t0)
                    stimes.append(r.solve_time_s)
                    nodes.append(r.nodes)
                    gaps.append(r.gap)
                    status[r.status] += 1
            t_ms = 1e3 * np.array(times)
            print(
                f"{mode:8s} {bound:9s} {np.median(t_ms):10.2f} {np.percentile(t_ms, 95):8.2f} "
                f"{1e3 * np.median(stimes):10.2f} {int(np.median(nodes)):>7d}/{max(nodes):<6d} "
                f"{np.median(gaps):10.2e} {max(gaps):10.2e}  {dict(status)}"
            )


if __name__ == "__main__":
    main()
