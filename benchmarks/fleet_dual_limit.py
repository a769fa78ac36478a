"""How tight can a bound that prices the fleet's slot rows be? (design.md, "Fleet").

Every relaxation of the fleet program that dualizes the slot rows ``sum_i k_{i,tau} <= b``
with prices ``mu >= 0`` and bounds each UAV's priced program on its own, however exactly,
is at most the Lagrangian dual

.. math:: \\max_{\\mu \\ge 0} \\sum_i \\min_{k_i \\in \\{1..K\\}^N} (f_i(k_i^2) + \\mu^\\top k_i)
    - \\mu^\\top b \\mathbf{1},

which equals the Dantzig-Wolfe master LP over *all* integer schedules of every UAV (each UAV
a convex combination of its schedules, the slot rows on the combination). The master LP over
any *subset* of schedules is at least that LP, so its value is an **upper bound on every
such bound**, whichever schedules were used: this script computes it by column generation
(pricing by a local search, which only affects how low the LP gets, not the validity of that
statement), and the integer master over the same columns (a schedule, by HiGHS).

A closed loop of ``fleet-coupled`` (round) on the fleet gives the beliefs at every slot; at
each chosen slot a fresh ``fleet-coupled`` (no previous schedule to shift) plans from them,
and its schedule seeds the columns. Prints one line per slot: the objective of the fresh
plan and its certified bound, the objective of the loop's own plan at that slot (which
started from its previous schedule too), the master LP value (the ceiling of any price
bound), the integer master's value, and ``(objective - LP) / max(1, |objective|)`` for the
loop's plan and the fresh one: the least relative gap any price-decomposition bound can
certify for them.

Usage: ``python benchmarks/fleet_dual_limit.py [--fleet fleet-16] [--uavs 16]
[--slots 1 20 40 60 80] [--seed 0] [--seeds-cols 40] [--max-rounds 40] [--milp-time 60]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, linprog, milp

from scc_opt import Belief, load_fleet, load_planner, simulate_fleet


def price_response(obj, Ws, i, mu, starts, K):
    """A local minimum of ``f_i(k^2) + mu' k`` over ``{1..K}^N`` from each start (moves of
    one coordinate by 1, 3 or 8) -> the best ``(value, k)``."""
    N = mu.size
    E = np.eye(N, dtype=int)
    moves = np.concatenate([s * E for s in (1, -1, 3, -3, 8, -8)])
    best = (np.inf, None)
    for k0 in starts:
        k = np.clip(np.asarray(k0, dtype=int), 1, K)
        fk = obj.f_int(Ws, k[None, None, :], uavs=[i])[0, 0] + mu @ k
        while True:
            C = k[None, :] + moves
            C = C[(C >= 1).all(1) & (C <= K).all(1)]
            v = obj.f_int(Ws, C[None], uavs=[i])[0] + C @ mu
            m = int(np.argmin(v))
            if not v[m] < fk - 1e-12:
                break
            k, fk = C[m], float(v[m])
        if fk < best[0]:
            best = (fk, k.copy())
    return best


def master(obj, Ws, cols, b, integer=False, time_limit=60.0):
    """The Dantzig-Wolfe master over the columns ``cols[i]`` (schedules of UAV ``i``) ->
    ``(value, slot prices mu, UAV prices nu)`` (LP) or ``(value, proved, None)`` (integer;
    ``proved``: HiGHS ended optimal rather than at its time limit)."""
    M, N = len(cols), cols[0][0].size
    idx = [(i, q) for i in range(M) for q in range(len(cols[i]))]
    c = np.array([obj.f_int(Ws, cols[i][q][None, None, :], uavs=[i])[0, 0] for i, q in idx])
    Aub = np.array([[cols[i][q][t] for i, q in idx] for t in range(N)], dtype=float)
    Aeq = np.array([[1.0 if i == u else 0.0 for i, _ in idx] for u in range(M)])
    if integer:
        cons = [LinearConstraint(Aub, -np.inf, np.full(N, b)), LinearConstraint(Aeq, 1, 1)]
        r = milp(
            c,
            constraints=cons,
            integrality=np.ones(c.size),
            bounds=Bounds(0, 1),
            options={"time_limit": time_limit},
        )
        return float(r.fun), r.status == 0, None
    r = linprog(
        c, A_ub=Aub, b_ub=np.full(N, b), A_eq=Aeq, b_eq=np.ones(M), bounds=(0, None), method="highs"
    )
    if r.status != 0:
        raise RuntimeError(f"master LP: {r.message}")
    return float(r.fun), -np.asarray(r.ineqlin.marginals), np.asarray(r.eqlin.marginals)


def dual_limit(obj, Ws, k_round, b, K, rng, n_seed_prices=40, max_rounds=40):
    """Column generation from the round schedule -> ``(LP value, columns)``."""
    M, N = k_round.shape
    cols = [[k_round[i].copy()] for i in range(M)]
    f0 = obj.f_int(Ws, k_round[:, None, :])[:, 0]
    E = np.eye(N, dtype=int)
    up = obj.f_int(Ws, np.minimum(k_round[:, None, :] + E[None], K))
    dn = obj.f_int(Ws, np.maximum(k_round[:, None, :] - E[None], 1))
    # slot prices between the largest gain of +1 and the least loss of -1 at the schedule
    mu0 = np.maximum(0.0, 0.5 * ((f0[:, None] - up).max(0) + (dn - f0[:, None]).min(0)))
    for _ in range(n_seed_prices):  # columns for a spread of prices (a stable start)
        mu = mu0 * rng.uniform(0.6, 1.6) * rng.uniform(0.8, 1.25, N)
        for i in range(M):
            _, k = price_response(obj, Ws, i, mu, [k_round[i], np.full(N, 3), np.full(N, 12)], K)
            if not any(np.array_equal(k, c) for c in cols[i]):
                cols[i].append(k)
    lp = np.inf
    for _ in range(max_rounds):
        lp, mu, nu = master(obj, Ws, cols, b)
        added = 0
        for i in range(M):
            starts = cols[i][-3:] + [np.full(N, 3), np.full(N, 12), rng.integers(1, 20, N)]
            v, k = price_response(obj, Ws, i, mu, starts, K)
            if v < nu[i] - 1e-9 and not any(np.array_equal(k, c) for c in cols[i]):
                cols[i].append(k)
                added += 1
        if added == 0:
            break
    return lp, cols


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="fleet-16")
    ap.add_argument("--uavs", type=int, default=None, help="the first M UAVs")
    ap.add_argument("--slots", type=int, nargs="+", default=[1, 20, 40, 60, 80])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds-cols", type=int, default=40, help="price vectors seeding columns")
    ap.add_argument("--max-rounds", type=int, default=40)
    ap.add_argument("--milp-time", type=float, default=60.0)
    args = ap.parse_args(argv)

    fleet = load_fleet(args.fleet, **({} if args.uavs is None else {"uavs": args.uavs}))
    run = simulate_fleet(
        fleet, load_planner("fleet-coupled", fleet), seed=args.seed, steps=max(args.slots) + 1
    )
    print(
        f"{args.fleet}: M = {fleet.M}, budget {fleet.slot_budget}, alpha"
        f" {fleet.uavs[0].goal.alpha:g}; slots {args.slots} of a fleet-coupled (round)"
        f" closed loop, seed {args.seed}"
    )
    print(
        f"{'slot':>4} {'fresh obj':>11} {'its bound':>11} {'loop obj':>11} {'master LP':>11}"
        f" {'int master':>12} {'rel loop':>9} {'rel fresh':>9} {'cols':>5} {'s':>5}"
    )
    rels, rels_loop = [], []
    for t in args.slots:
        planner = load_planner("fleet-coupled", fleet)
        planner.reset()
        beliefs = [Belief(run.means[t, i], run.covs[t, i]) for i in range(fleet.M)]
        plan = planner.plan(beliefs, t)
        prog = planner.program
        Ws = [np.asarray(b.cov) for b in beliefs]
        k_round = np.asarray(plan.k_schedule, dtype=int)
        t0 = time.perf_counter()
        rng = np.random.default_rng(args.seed + t)
        lp, cols = dual_limit(
            prog.obj, Ws, k_round, prog.budget, prog.K, rng, args.seeds_cols, args.max_rounds
        )
        mi, proved, _ = master(
            prog.obj, Ws, cols, prog.budget, integer=True, time_limit=args.milp_time
        )
        obj = float(plan.objective)
        loop = float(run.gaps[t] + run.bounds[t])
        rel = (obj - lp) / max(1.0, abs(obj))
        rel_loop = (loop - lp) / max(1.0, abs(loop))
        rels.append(rel)
        rels_loop.append(rel_loop)
        print(
            f"{t:>4} {obj:>11.4f} {float(plan.bound):>11.4f} {loop:>11.4f} {lp:>11.4f}"
            f" {mi:>11.4f}{' ' if proved else '*'} {rel_loop:>9.2e} {rel:>9.2e}"
            f" {sum(map(len, cols)):>5} {time.perf_counter() - t0:>5.0f}",
            flush=True,
        )
    print(
        "median over slots of (objective - LP) / max(1, |objective|):"
        f" {np.median(rels_loop):.3e} (loop), {np.median(rels):.3e} (fresh)"
    )
    print("* the integer master stopped at its time limit (its best schedule so far)")


if __name__ == "__main__":
    main()
