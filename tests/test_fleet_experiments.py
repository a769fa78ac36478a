"""Fleet experiments through ``scc-opt run``: summary rows with ``per_uav``, the report's
fleet table and figures, paired seeds, and bad fleet experiments (exit 2, nothing written)."""

import json
from pathlib import Path

import numpy as np
import pytest

from scc_opt import cli, load_experiment, run_experiment
from scc_opt.model.fleet import load_fleet
from scc_opt.planning.specs import load_planner
from scc_opt.simulation.fleet import simulate_fleet

ROOT = Path(__file__).resolve().parents[1]

FLEET = """
planners = ["fleet-equal", "fleet-paper", "fleet-coupled"]
seeds = 2
steps = 6
[fleet]
slot_budget = 40
[[fleet.uav]]
name = "a"
[[fleet.uav]]
name = "b"
Q_goal = [100.0, 10.0, 1.0, 1.0]
[[paired]]
a = "fleet-coupled"
b = "fleet-equal"
"""


def _write(tmp_path, text, name="e.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_fleet_experiment_end_to_end(tmp_path):
    exp = _write(tmp_path, FLEET)
    out = tmp_path / "out"
    assert cli.main(["run", str(exp), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert len(s["rows"]) == 3 and s["steps"] == 6
    for row in s["rows"]:
        assert {"control_cost", "sensing_cost", "total_cost", "mean_subcarriers"} <= set(row)
        pu = row["per_uav"]
        assert pu["names"] == ["a", "b"] and len(pu["control"]) == len(pu["mean_k"]) == 2
        np.testing.assert_allclose(sum(pu["control"]), row["control_cost"]["mean"], rtol=1e-12)
        assert row["params"]["uavs"] == 2 and row["params"]["slot_budget"] == 40
    eq = s["rows"][0]["per_uav"]["mean_k"]
    assert eq == [20.0, 20.0]  # the equal split of 40
    assert s["paired_differences"][0]["a"] == "fleet-coupled"
    report = (out / "report.md").read_text()
    assert "## Fleet" in report and "Known discrepancies" not in report
    for f in ("subcarriers.png", "uav_costs.png", "trajectory.png"):
        assert (out / f).is_file(), f


def test_shipped_fleet_experiments_load():
    for name in ("fleet-4", "fleet-scaling"):
        exp = load_experiment(ROOT / "experiments" / f"{name}.toml", seeds=1, steps=2)
        assert all(r.planner.type.startswith("fleet-") for r in exp.rows)
    exp = load_experiment(ROOT / "experiments" / "fleet-scaling.toml", seeds=1, steps=2)
    assert [r.scenario.M for r in exp.rows if r.planner.name == "fleet-equal"] == [1, 2, 4, 8, 16]


def test_experiment_runs_equal_direct_fleet_runs():
    exp = load_experiment(ROOT / "experiments" / "fleet-4.toml", seeds=1, steps=4)
    res = run_experiment(exp)
    for row, r in zip(exp.rows, res, strict=True):
        run = simulate_fleet(row.scenario, load_planner(row.planner.name, row.scenario), 0, 4)
        assert r["total_cost"] == run.total_cost
        assert r["per_uav"]["mean_k"] == run.per_uav_mean_k.tolist()
    assert load_fleet("fleet-4").uav_names == exp.rows[0].scenario.uav_names


@pytest.mark.parametrize(
    "text, pattern",
    [
        ('planners = ["fleet-equal"]\n', r"planners\[0\]'.*needs a fleet experiment"),
        (
            FLEET.replace('"fleet-paper", ', '"efe-n10", '),
            r"planners\[1\]'.*plans for one UAV",
        ),
        ('scenario = "paper"\n' + FLEET, r"field 'scenario': give either"),
        (FLEET.replace('name = "a"', 'name = "a"\nfoo = 1'), r"field 'fleet.uav\[0\].foo'"),
        (FLEET.replace("slot_budget = 40", "slot_budget = 1"), r"field 'fleet.slot_budget'"),
        (FLEET + "[sweep]\nuavs = [1, 3]\n", r"field 'sweep.uavs'"),
        ('fleet = "nope"\nplanners = ["fleet-equal"]\n', r"field 'fleet'.*no such fleet"),
        ('fleet = ""\nplanners = ["fleet-equal"]\n', r"field 'fleet': expected a path, got an"),
        ('fleet = "."\nplanners = ["fleet-equal"]\n', r"field 'fleet': \.: not a regular file"),
        (
            FLEET.replace("slot_budget = 40", "slot_budget = 40\ndescription = 5"),
            r"field 'fleet.description': expected a text",
        ),
    ],
)
def test_bad_fleet_experiments_exit_2_and_write_nothing(tmp_path, capsys, text, pattern):
    exp = _write(tmp_path, text)
    out = tmp_path / "out"
    assert cli.main(["run", str(exp), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(exp) in err
    import re

    assert re.search(pattern, err), err
    assert not out.exists()
