"""joint-n10 with an azimuth corridor on ckm-zones, closed loop (docs/results.md, "Azimuth
corridor"): does the planned azimuth stay within the corridor at every step, how far does
the flown one stray, and what does the corridor cost against aware coupled-n10?

For each seed the closed loop runs ``--planner`` (default ``joint-n10-corridor``, whose
``psi_corridor`` is read from the planner) and ``--reference`` (default ``coupled-n10``) on
the same disturbances (paired). Reported per seed: the largest planned azimuth error
``max_t max_tau |psi(mu_tau) - psi_des(t + tau)|`` (from each plan's ``planned_mean``), the
largest flown error ``max_t |psi_t - psi_des(t)|``, the total cost J of both; then the
paired difference J(planner) - J(reference) with its 95% t interval.

Usage::

    python benchmarks/corridor_check.py --seeds 20 --alpha 1e-2 [--steps 628] [--out F.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy import stats

import scc_opt as so
from scc_opt.model import load_scenario
from scc_opt.simulation.single import simulate


def _recording(planner):
    """``planner`` whose plans record the largest planned azimuth error in ``errs``."""
    errs = []
    plan = planner.plan

    def wrapped(belief, step):
        p = plan(belief, step)
        mu = p.info.get("planned_mean")
        if mu is not None:
            xd = planner.control.desired.window(step)
            errs.append(float(np.abs(np.asarray(mu)[:, 1] - xd[:, 1]).max()))
        return p

    planner.plan = wrapped
    return errs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--planner", default="joint-n10-corridor")
    ap.add_argument("--reference", default="coupled-n10")
    ap.add_argument("--scenario", default="ckm-zones")
    ap.add_argument("--alpha", type=float, default=1e-2)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    sc = load_scenario(a.scenario, alpha=a.alpha)
    T = a.steps or sc.steps
    rows = []
    for seed in range(a.seeds):
        p = so.load_planner(a.planner, sc)
        errs = _recording(p)
        run = simulate(sc, p, seed=seed, steps=T)
        ref = simulate(sc, so.load_planner(a.reference, sc), seed=seed, steps=T)
        xd = sc.desired(np.arange(1, T + 1))
        flown = float(np.abs(run.x[1:, 1] - xd[:, 1]).max())
        rows.append(
            {
                "seed": seed,
                "planned_max": max(errs),
                "flown_max": flown,
                "J": float(run.total_cost),
                "J_ref": float(ref.total_cost),
            }
        )
        r = rows[-1]
        print(
            f"seed {seed:2d}: planned max {r['planned_max']:.4f} rad, flown max"
            f" {r['flown_max']:.4f} rad, J {r['J']:.1f}, J_ref {r['J_ref']:.1f}",
            flush=True,
        )
    d = np.array([r["J"] - r["J_ref"] for r in rows])
    half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size) if d.size > 1 else 0
    corridor = (
        p.options.control_options().psi_corridor if hasattr(p.options, "control_options") else None
    )
    summary = {
        "planner": a.planner,
        "reference": a.reference,
        "scenario": a.scenario,
        "alpha": a.alpha,
        "steps": T,
        "psi_corridor": corridor,
        "planned_max": max(r["planned_max"] for r in rows),
        "flown_max": max(r["flown_max"] for r in rows),
        "J_mean": float(np.mean([r["J"] for r in rows])),
        "J_ref_mean": float(np.mean([r["J_ref"] for r in rows])),
        "dJ_mean": float(d.mean()),
        "dJ_ci95": [float(d.mean() - half), float(d.mean() + half)],
        "runs": rows,
    }
    print(json.dumps({k: v for k, v in summary.items() if k != "runs"}, indent=1))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(summary, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
