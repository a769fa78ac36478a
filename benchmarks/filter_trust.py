"""Does a filter that trusts its range measurements more or less than their true variance
change the control cost?  (docs/results.md, "Channel-map learning".)

On a learned scenario with a flat true map (every offset 0 dB, so the channel is the nominal
path loss), a zero prior mean and ``map_filter = "mean"`` (so the filter's ranging variance is
the true one up to the readings' noise in the learnt mean), that variance is scaled by a
factor ``c`` (``c = 1``: the true variance) while the measurements keep their true noise. Prints
the mean control cost over seeds per planner and ``c``. The scaling wraps the loop's private
``_MapLearning.variances``: a diagnostic, not an option of the library.

Usage: ``python benchmarks/filter_trust.py [--seeds 6] [--steps 120]``
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import scc_opt.simulation.single as single
from scc_opt.model import load_scenario
from scc_opt.planning.specs import load_planner
from scc_opt.simulation import simulate

FACTORS = (0.1, 0.3, 1.0, 3.0)
PLANNERS = ("aif-one-step", "coupled-n10", "ce-n10", "coupled-ra-n10")


def flat_map(path: Path) -> None:
    ax = list(range(-250, 251, 50))
    rows = ",\n".join("  [" + ", ".join("0.0" for _ in ax) + "]" for _ in ax)
    path.write_text(f"x = {ax}\ny = {ax}\noffset_db = [\n{rows}\n]\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=120)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flat.toml"
        flat_map(path)
        sc = load_scenario(
            "experiments/scenarios/ckm-learning.toml",
            alpha=1e-2,
            true_map=str(path),
            map_filter="mean",
            steps=args.steps,
        )
        original = single._MapLearning.variances
        print(f"mean control cost over {args.seeds} seeds, {args.steps} steps")
        print("planner".ljust(16) + "".join(f"c = {c:g}".rjust(12) for c in FACTORS))
        try:
            for name in PLANNERS:
                cells = []
                for c in FACTORS:

                    def scaled(self, k, m, c=c):
                        sr2, st2 = original(self, k, m)
                        return c * sr2, st2

                    single._MapLearning.variances = scaled
                    pl = load_planner(name, sc)
                    cost = [simulate(sc, pl, s).control_cost for s in range(args.seeds)]
                    cells.append(f"{np.mean(cost):12.1f}")
                print(name.ljust(16) + "".join(cells))
        finally:
            single._MapLearning.variances = original


if __name__ == "__main__":
    main()
