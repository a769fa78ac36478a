"""Benchmark of the channel-map belief's per-reading update (scc_opt.inference.channel_map).

A 50 x 50 grid (n = 2500 nodes, 10 m spacing), readings at uniform random points with a
position covariance of 1 m^2, k = 16. Prints the median / p95 wall time of one
:func:`update` as a function of the number ``m`` of readings absorbed since the last fold
(the update is O(n m)), the time of one fold (O(n^2 m), every ``fold_every`` readings), the
amortised time per reading over a run of ``--readings`` readings, and, for comparison, the
dense rank-1 update of an explicit (n, n) covariance (a pure one copies it; in place does
not).

Usage: ``python benchmarks/bench_map_update.py [--nodes 50] [--readings 1000] [--repeat 200]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scc_opt.inference.channel_map import MapBelief, update


def _belief(nodes: int, fold_every):
    ax = 10.0 * np.arange(nodes)
    return MapBelief.prior(ax, ax, 3.0, 30.0, fold_every=fold_every)


def _absorb(b, rng, count):
    hi = b.x[-1]
    for _ in range(count):
        b = update(b, rng.uniform(0, hi, 2), np.eye(2), rng.normal(), 16)
    return b


def per_reading_at(nodes, m, repeat, rng):
    """Median and p95 (ms) of one update from a belief with ``m`` rows (branching copies
    the rows, so each timed call starts from a fresh copy at ``m``)."""
    b = _absorb(_belief(nodes, None), rng, m)
    hi = b.x[-1]
    times = []
    for _ in range(repeat):
        p = rng.uniform(0, hi, 2)
        t0 = time.perf_counter()
        b = update(b, p, np.eye(2), rng.normal(), 16)  # appends in place (b owns the tail)
        times.append(time.perf_counter() - t0)
    t = 1e3 * np.array(times)
    return float(np.median(t)), float(np.percentile(t, 95)), b._m


def run_amortised(nodes, readings, fold_every, rng):
    b = _belief(nodes, fold_every)
    hi = b.x[-1]
    times = []
    for _ in range(readings):
        p = rng.uniform(0, hi, 2)
        t0 = time.perf_counter()
        b = update(b, p, np.eye(2), rng.normal(), 16)
        times.append(time.perf_counter() - t0)
    t = 1e3 * np.array(times)
    return float(np.median(t)), float(t.mean()), float(t.max())


def dense_rank1(nodes, repeat, rng):
    n = nodes * nodes
    S = np.eye(n)
    out = {}
    for label, pure in (("pure (copy)", True), ("in place", False)):
        times = []
        for _ in range(repeat):
            c = rng.standard_normal(n)
            t0 = time.perf_counter()
            T = S.copy() if pure else S
            T -= np.outer(c, c / 10.0)
            times.append(time.perf_counter() - t0)
            if not pure:
                S += np.outer(c, c / 10.0)
        out[label] = float(np.median(1e3 * np.array(times)))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=50, help="nodes per axis (n = nodes^2)")
    ap.add_argument("--readings", type=int, default=1000, help="readings of the amortised run")
    ap.add_argument("--repeat", type=int, default=200, help="timed updates per m")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.nodes**2
    print(f"grid {args.nodes} x {args.nodes}, n = {n}")
    print("per-reading update, median / p95 (ms), by rows m since the last fold:")
    for m in (0, 100, 300, 600, 1000):
        med, p95, _ = per_reading_at(args.nodes, m, args.repeat, rng)
        print(f"  m = {m:5d} .. {m + args.repeat:5d}: {med:7.3f} / {p95:7.3f}")
    for fold in (None, 256, 1024):
        med, mean, mx = run_amortised(args.nodes, args.readings, fold, rng)
        print(
            f"run of {args.readings} readings, fold_every = {fold}: median {med:.3f} ms,"
            f" mean (amortised) {mean:.3f} ms, max {mx:.1f} ms"
        )
    d = dense_rank1(args.nodes, max(10, args.repeat // 10), rng)
    print("dense (n, n) rank-1 update for comparison, median (ms):", d)


if __name__ == "__main__":
    main()
