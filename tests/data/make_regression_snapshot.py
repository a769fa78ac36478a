"""Write ``regression_snapshot.json``: per-run numbers of every shipped experiment, small size.

Run by hand (``python tests/data/make_regression_snapshot.py``) only when a change is *meant*
to move the numbers; ``tests/test_regression_snapshot.py`` checks the tree against the file.
The file committed before the planning-package redesign pins the numbers that the redesign
must not move (design.md, "Reproducibility").
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from scc_opt import load_experiment, run_experiment

HERE = Path(__file__).resolve().parent
EXPERIMENTS = HERE.parents[1] / "experiments"
SEEDS, STEPS = 2, 30
METRICS = ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers")


def snapshot(names=None) -> dict:
    """The numbers of the shipped experiments ``names`` (default: every one)."""
    out = {"seeds": SEEDS, "steps": STEPS, "experiments": {}}
    for path in sorted(EXPERIMENTS.glob("*.toml")):
        if names is not None and path.stem not in names:
            continue
        exp = load_experiment(path, seeds=SEEDS, steps=STEPS)
        results = run_experiment(exp)
        runs = []
        for r in results:
            row = exp.rows[r["row"]]
            runs.append(
                {
                    "row": row.label,
                    "seed": r["seed"],
                    **{m: r[m] for m in METRICS},
                    "status_counts": r["status_counts"],
                }
            )
        out["experiments"][path.stem] = runs
    return out


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "regression_snapshot.json"
    target.write_text(json.dumps(snapshot(), indent=1) + "\n")
    print(f"wrote {target}")
