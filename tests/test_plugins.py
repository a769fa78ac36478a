"""User planners from another package, by ``module:Class`` and by entry point, via the CLI."""

import json
import re
from pathlib import Path

import pytest

from scc_opt import cli

from .plugin_pkg import write_package, write_planner


def run_cli(*args):
    return cli.main([str(a) for a in args])


def _experiment(tmp_path, planners, seeds=2, steps=12):
    names = ", ".join(f'"{p}"' for p in planners)
    path = tmp_path / "exp.toml"
    path.write_text(f"planners = [{names}]\nseeds = {seeds}\nsteps = {steps}\n")
    return path


def _rows(out):
    return json.loads((out / "summary.json").read_text())["rows"]


def test_module_class_plugin_through_the_cli(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(write_package(tmp_path / "site", "user_pkg_mc")))
    log = tmp_path / "runs.log"
    same = write_planner(tmp_path / "echo.toml", "user_pkg_mc:Echo", log=str(log))
    half = write_planner(tmp_path / "half.toml", "user_pkg_mc:Echo", gain=0.5)
    exp = _experiment(tmp_path, ["aif-one-step", same, half])
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--no-figures") == 0
    aif, echo, echo_half = _rows(out)
    assert (echo["planner"], echo["type"]) == ("echo", "user_pkg_mc:Echo")
    # gain 1 plans exactly like the shipped closed form; gain 0.5 does not
    for m in ("control_cost", "sensing_cost", "total_cost"):
        assert echo[m] == aif[m]
    assert echo_half["control_cost"]["mean"] != aif["control_cost"]["mean"]
    assert len(log.read_text().splitlines()) == 2  # the plugin computed both seeds


def test_entry_point_plugin_through_the_cli(tmp_path, monkeypatch, capsys):
    site = write_package(tmp_path / "site", "user_pkg_ep", entry_point="echo-ep")
    monkeypatch.syspath_prepend(str(site))
    pl = write_planner(tmp_path / "ep.toml", "echo-ep", gain=0.5)
    ref = write_planner(tmp_path / "ref.toml", "user_pkg_ep:Echo", gain=0.5)
    exp = _experiment(tmp_path, [pl, ref])
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--no-figures") == 0
    by_ep, by_ref = _rows(out)
    assert by_ep["type"] == "echo-ep"
    assert by_ep["control_cost"] == by_ref["control_cost"]
    capsys.readouterr()
    assert run_cli("list") == 0
    assert "echo-ep (user_pkg_ep:Echo)" in capsys.readouterr().out


BROKEN = {
    "import error": ("no_such_user_pkg:Echo", {}, "cannot import module 'no_such_user_pkg'"),
    "no such class": ("{pkg}:Missing", {}, "has no attribute 'Missing'"),
    "not a Planner": ("{pkg}:NotAPlanner", {}, "is not a subclass of scc_opt.Planner"),
    "no plan()": ("{pkg}:NoPlan", {}, "does not implement plan"),
    "bad Options class": ("{pkg}:BadOptions", {}, "Options must be a dataclass"),
    "unknown option": ("{pkg}:Echo", {"gian": 2.0}, "field 'gian'.*valid options are"),
    "rejected option": ("{pkg}:Echo", {"gain": -1.0}, "rejected its options.*gain must be > 0"),
    "bad reference": ("{pkg}:", {}, "expected 'package.module:ClassName'"),
    "unknown type": ("no-such-type", {}, "unknown planner type 'no-such-type'"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_plugin_exits_2_naming_it(tmp_path, monkeypatch, capsys, case):
    monkeypatch.syspath_prepend(str(write_package(tmp_path / "site", "user_pkg_bad")))
    ptype, options, pattern = BROKEN[case]
    ptype = ptype.format(pkg="user_pkg_bad")
    pl = write_planner(tmp_path / "p.toml", ptype, **options)
    exp = _experiment(tmp_path, [pl])
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("scc-opt: error: "), err
    assert str(pl) in err and re.search(pattern, err), err
    if case != "unknown type":
        assert f"plugin planner '{ptype}'" in err
    assert not out.exists() and not (tmp_path / ".out.work").exists()


MISBEHAVING = {
    "raises": r"at step 2: plan\(\) failed \(RuntimeError: plan boom\)",
    "exits": r"at step 2: plan\(\) failed \(SystemExit: 0\)",
    "returns-none": r"at step 2: plan\(\) returned NoneType, expected a Plan",
    "k-float": r"at step 2: plan\(\) failed \(ValueError: k_next must be an integer, got 3\.5\)",
    "k-bool": r"at step 2: plan\(\) failed \(ValueError: k_next must be an integer, got True\)",
    "k-nan": r"at step 2: plan\(\) failed \(ValueError: cannot convert float NaN",
    "u3": r"at step 2: plan\(\) failed \(ValueError: cannot reshape",
    "k-mismatch": r": planner 'p' at step 2: subcarriers array\(\[\d+\]\) outside 1\.\.64",
    "reset-raises": r": reset\(\) failed \(KeyError: 'no state'\)",
}


@pytest.mark.parametrize(
    "how, workers", [(h, 1) for h in sorted(MISBEHAVING)] + [("raises", 2), ("exits", 2)]
)
def test_a_misbehaving_plugin_stops_the_run_with_exit_2(
    tmp_path, monkeypatch, capsys, how, workers
):
    monkeypatch.syspath_prepend(str(write_package(tmp_path / "site", "user_pkg_mis")))
    pl = write_planner(tmp_path / "p.toml", "user_pkg_mis:Echo", misbehave=how)
    exp = _experiment(tmp_path, [pl], seeds=2, steps=5)
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--workers", workers) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("scc-opt: error: plugin planner 'user_pkg_mis:Echo'"), err
    assert re.search(MISBEHAVING[how], err[-1]), err[-1]
    assert not any("Traceback" in line for line in err)
    assert not out.exists()


def test_a_plugin_module_that_exits_on_import_is_refused(tmp_path, monkeypatch, capsys):
    site = tmp_path / "site"
    site.mkdir()
    (site / "user_exits_on_import.py").write_text("import sys\nsys.exit(0)\n")
    monkeypatch.syspath_prepend(str(site))
    pl = write_planner(tmp_path / "p.toml", "user_exits_on_import:P")
    exp = _experiment(tmp_path, [pl])
    assert run_cli("run", exp, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "cannot import module 'user_exits_on_import' (SystemExit: 0)" in err


def test_broken_entry_point_names_it(tmp_path, monkeypatch, capsys):
    site = tmp_path / "site"
    dist = site / "broken_ep-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-ep\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[scc_opt.planners]\nbroken-ep = gone_pkg:Gone\n")
    monkeypatch.syspath_prepend(str(site))
    exp = _experiment(tmp_path, [write_planner(tmp_path / "p.toml", "broken-ep")])
    assert run_cli("run", exp, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "plugin planner 'broken-ep' (entry point 'gone_pkg:Gone')" in err
    assert "cannot import module 'gone_pkg'" in err and "Traceback" not in err


def test_readme_plugin_example_runs_through_the_cli(tmp_path, monkeypatch, capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    (code,) = [b for b in re.findall(r"```python\n(.*?)```", readme, re.S) if "HoldK" in b]
    (tmp_path / "site" / "my_planners").mkdir(parents=True)
    (tmp_path / "site" / "my_planners" / "__init__.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    pl = write_planner(tmp_path / "hold.toml", "my_planners:HoldK", k=8)
    out = tmp_path / "out"
    assert run_cli("run", _experiment(tmp_path, [pl]), "--out", out, "--no-figures") == 0
    (row,) = _rows(out)
    assert row["mean_subcarriers"] == 8 and row["status_counts"] == {"closed_form": 2 * 12}
    assert row["control_cost"]["mean"] < 1e4  # it tracks: the greedy baseline is ~3e3 here
    write_planner(tmp_path / "hold.toml", "my_planners:HoldK", k=0)
    assert run_cli("run", _experiment(tmp_path, [pl]), "--out", out) == 2
    assert "k must be an integer in 1..64" in capsys.readouterr().err


FLEET_PLUGIN = '''
"""A user's fleet planner (written by the scc_opt tests): every UAV gets budget // M."""

import numpy as np

from scc_opt.planning.fleet import FleetPlanner


class EvenSplit(FleetPlanner):
    type_name = "even-split"

    def allocate(self, beliefs, plans, step):
        fl = self.fleet
        k = min(fl.K, fl.slot_budget // fl.M)
        return np.full((fl.M, self.horizon), k, dtype=int), {}
'''


def test_a_plugin_adds_a_fleet_planner(tmp_path, monkeypatch, capsys):
    """A FleetPlanner subclass by module:Class plans a fleet experiment through the CLI (its
    numbers equal fleet-equal's where the budget splits evenly: 64 over 4 UAVs), and is
    refused, naming what it plans for, in a single-UAV experiment."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "user_fleet_pkg.py").write_text(FLEET_PLUGIN)
    monkeypatch.syspath_prepend(str(site))
    even = tmp_path / "even.toml"
    even.write_text('type = "user_fleet_pkg:EvenSplit"\nname = "even"\ncontrol = "efe-n5"\n')
    equal = tmp_path / "equal.toml"
    equal.write_text('type = "fleet-equal"\nname = "equal"\ncontrol = "efe-n5"\n')
    fleet = Path(__file__).resolve().parents[1] / "experiments" / "fleets" / "fleet-4.toml"
    exp = tmp_path / "fleet.toml"
    exp.write_text(f'fleet = "{fleet}"\nplanners = ["{even}", "{equal}"]\nseeds = 2\nsteps = 6\n')
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--no-figures", "--quiet") == 0
    mine, ref = _rows(out)
    assert (mine["planner"], mine["type"]) == ("even", "user_fleet_pkg:EvenSplit")
    assert mine["per_uav"]["mean_k"] == [16.0] * 4 == ref["per_uav"]["mean_k"]
    for m in ("control_cost", "sensing_cost", "total_cost"):
        assert mine[m] == ref[m]
    capsys.readouterr()
    single = _experiment(tmp_path, [even])
    assert run_cli("run", single, "--out", tmp_path / "out2", "--no-figures") == 2
    err = capsys.readouterr().err
    assert "plans for a fleet: it needs a fleet experiment" in err and "Traceback" not in err
    assert not (tmp_path / "out2").exists()
