import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from scc_opt import cli

from .conftest import default_sigint

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args):
    return cli.main([str(a) for a in args])


def test_smoke_experiment_end_to_end(tmp_path):
    out = tmp_path / "smoke"
    assert run_cli("run", ROOT / "experiments" / "smoke.toml", "--out", out) == 0
    for f in (
        "summary.json",
        "runs.csv",
        "report.md",
        "trajectory.png",
        "subcarriers.png",
        "cumulative_costs.png",
        "alpha_tradeoff.png",
    ):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["experiment"] == "smoke" and s["scenario"] == "paper"
    assert s["seeds"] == [0, 1] and s["steps"] == 30
    assert len(s["rows"]) == 4
    row = s["rows"][0]
    assert {
        "planner",
        "params",
        "control_cost",
        "sensing_cost",
        "total_cost",
        "mean_subcarriers",
        "plan_time_ms",
        "status_counts",
    } <= set(row)
    assert set(row["params"]) >= {"alpha", "horizon"}
    lo, hi = row["control_cost"]["ci95"]
    assert lo <= row["control_cost"]["mean"] <= hi
    assert sum(row["status_counts"].values()) == 2 * 30
    lines = (out / "runs.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 4 * 2
    report = (out / "report.md").read_text()
    assert "Against the paper" in report and "Known discrepancies" in report
    assert not list(tmp_path.glob(".*tmp-*"))


def test_numbers_do_not_depend_on_worker_count(tmp_path):
    # solver-based planners too: their solvers keep state between steps within a run
    exp = _write(
        tmp_path,
        "w.toml",
        """
scenario = "paper-as-written"
planners = ["aif-one-step", "efe-n10-limited", "coupled-n10", "random-sensing"]
seeds = 4
steps = 25
""",
    )
    a, b = tmp_path / "w1", tmp_path / "w2"
    assert run_cli("run", exp, "--out", a, "--workers", 1, "--no-figures") == 0
    assert run_cli("run", exp, "--out", b, "--workers", 3, "--no-figures") == 0
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    for ra, rb in zip(sa["rows"], sb["rows"], strict=True):
        for m in ("control_cost", "sensing_cost", "total_cost"):
            assert ra[m] == rb[m]
    ca = [line.split(",")[:7] for line in (a / "runs.csv").read_text().splitlines()]
    cb = [line.split(",")[:7] for line in (b / "runs.csv").read_text().splitlines()]
    assert ca == cb


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD_CASES = {
    "missing file": (None, "file not found|no such experiment"),
    "malformed": ('planners = ["greedy"\n', "malformed TOML"),
    "unknown planner": ('planners = ["gredy"]\n', "no such planner"),
    "unknown key": ('planners = ["greedy"]\nseedz = 3\n', "field 'seedz'"),
    "wrong type": ('planners = ["greedy"]\nseeds = "many"\n', "field 'seeds'"),
    "non-PD": (
        'planners = ["greedy"]\n[scenario_overrides]\nQ = [1, 1, -1, 1]\n',
        "field 'Q'.*positive-definite",
    ),
    "alpha <= 0": ('planners = ["greedy"]\n[sweep]\nalpha = [1e-3, 0.0]\n', "field 'sweep.alpha'"),
    "steps < 1": ('planners = ["greedy"]\nsteps = 0\n', "field 'steps'"),
    "bad sweep key": ('planners = ["greedy"]\n[sweep]\nhorizn = [1, 2]\n', "field 'sweep.horizn'"),
    "steps swept": ('planners = ["greedy"]\n[sweep]\nsteps = [2, 3]\n', "field 'sweep.steps'"),
    "description type": ('planners = ["greedy"]\ndescription = 5\n', "field 'description'"),
    "huge dt": ('planners = ["greedy"]\n[scenario_overrides]\ndt = 1e308\n', "field 'dt'"),
    "scenario name type": (
        'planners = ["greedy"]\n[scenario_overrides]\nname = 5\n',
        "field 'name'",
    ),
    "reference planner": (
        'planners = ["greedy"]\n[[reference]]\nplanner = "aif"\n',
        "field 'reference\\[0\\].planner'",
    ),
    "reference params": (
        'planners = ["greedy"]\n[[reference]]\nplanner = "greedy"\nparams = 3\n',
        "field 'reference\\[0\\].params'",
    ),
    "reference value": (
        'planners = ["greedy"]\n[[reference]]\nplanner = "greedy"\ncontrol_cost = "x"\n',
        "field 'reference\\[0\\].control_cost'",
    ),
    # one section parser each: the section's type, then its contents
    "planners not a list": ('planners = "greedy"\n', "field 'planners': expected a list"),
    "planners missing": ("seeds = 2\n", "field 'planners': missing"),
    "overrides not a table": (
        'planners = ["greedy"]\nscenario_overrides = [1]\n',
        "field 'scenario_overrides': expected a table",
    ),
    "sweep not a table": ('planners = ["greedy"]\nsweep = 5\n', "field 'sweep': expected a table"),
    "reference not a list": (
        'planners = ["greedy"]\nreference = 5\n',
        "field 'reference': expected a list",
    ),
    "paired not a list": ('planners = ["greedy"]\npaired = "a"\n', "field 'paired'"),
    "paired keys": (
        'planners = ["greedy"]\n[[paired]]\na = "greedy"\n',
        "field 'paired\\[0\\]': expected a table with keys",
    ),
    "name with a path": (
        'name = "../x"\nplanners = ["greedy"]\n',
        "field 'name': expected a plain",
    ),
    "seed_start beyond the last seed": (
        'planners = ["greedy"]\nseeds = 3\nseed_start = 9223372036854775807\n',
        "field 'seed_start'",
    ),
    "too many rows": (
        'planners = ["greedy"]\n[sweep]\nalpha = ' + str([1e-3] * 1001) + "\n",
        "field 'sweep.alpha': the sweep has more than 1000 points",
    ),
    "rows x seeds x steps": (
        'planners = ["greedy", "aif-one-step"]\nseeds = 10000\nsteps = 1000\n',
        "10\\*\\*7",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_experiment_input(tmp_path, capsys, case):
    text, pattern = BAD_CASES[case]
    path = tmp_path / "nope.toml" if text is None else _write(tmp_path, "bad.toml", text)
    out = tmp_path / "out"
    assert run_cli("run", path, "--out", out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("scc-opt: error: ")
    assert str(path) in err
    import re

    assert re.search(pattern, err), err
    assert not out.exists()


@pytest.mark.parametrize(
    "planner_toml, field",
    [
        ('type = "fixed-k"\nk = 0\n', "k"),  # k outside 1..K
        # depends on the scenario (K = 64): found when the planner is built, before any run
        ('type = "efe"\nsensing = "coupled"\nk_max = 80\n', "k_max"),
    ],
)
def test_bad_planner_file(tmp_path, capsys, planner_toml, field):
    pl = _write(tmp_path, "p.toml", planner_toml)
    exp = _write(tmp_path, "e.toml", f'planners = ["{pl}"]\nseeds = 1\nsteps = 2\n')
    assert run_cli("run", exp, "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"field '{field}'" in err and str(pl) in err
    assert not (tmp_path / "out").exists()


def test_unknown_planner_option_is_not_ignored(tmp_path, capsys):
    pl = _write(tmp_path, "a.toml", 'type = "aif"\nhorizon = 3\n')
    exp = _write(tmp_path, "e.toml", f'planners = ["{pl}"]\n')
    assert run_cli("run", exp, "--out", tmp_path / "out") == 2
    assert "field 'horizon'" in capsys.readouterr().err


def test_cli_subprocess_exit_code_and_no_traceback(tmp_path):
    bad = _write(tmp_path, "bad.toml", 'planners = ["greedy"]\n[scenario_overrides]\nalpha = -1\n')
    p = subprocess.run(
        [sys.executable, "-m", "scc_opt", "run", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and "field 'alpha'" in p.stderr
    assert not (tmp_path / "o").exists()


def test_interrupt_leaves_no_partial_output(tmp_path, monkeypatch, capsys):
    import scc_opt.output.report as report

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "_write_csv", boom)  # interrupted after summary.json
    out = tmp_path / "out"
    assert run_cli("run", "smoke", "--out", out, "--no-figures") == 130
    assert not out.exists()
    # no temporary folder left either: only the work folder with the saved runs (--resume)
    assert [p.name for p in tmp_path.iterdir()] == [".out.work"]
    assert len(list((tmp_path / ".out.work" / "runs").iterdir())) == 8
    assert "interrupted" in capsys.readouterr().err


def test_list_shows_shipped_configs(capsys):
    assert run_cli("list") == 0
    out = capsys.readouterr().out
    for name in ("aif-one-step", "greedy", "random-sensing", "paper-table", "smoke"):
        assert name in out


def test_bench_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert run_cli("bench", "--planners", "aif-one-step", "efe-n5", "--steps", 5, "--out", out) == 0
    doc = json.loads(out.read_text())
    names = [r["planner"] for r in doc["rows"]]
    assert names == ["aif-one-step", "efe-n5", "efe-n5[cvxpy]"]  # efe: both backends
    for r in doc["rows"]:
        assert r["steps_measured"] == 4
        assert r["plan_ms"]["median"] >= r["solve_ms"]["median"] >= 0
    assert "plan/solve" in capsys.readouterr().out


def test_bench_rejects_bad_arguments(tmp_path, capsys):
    assert run_cli("bench", "--steps", 1, "--out", tmp_path / "b.json") == 2
    assert "field '--steps'" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()
    assert run_cli("bench", "--scenario", "atlantis", "--out", tmp_path / "b.json") == 2
    assert "atlantis" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def _gone(pid) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_bench_under_load_records_it_and_stops_the_busy_processes(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ("bench", "--planners", "aif-one-step", "--steps", 5, "--load", 1, "--out", out)
    assert run_cli(*args) == 0
    doc = json.loads(out.read_text())
    assert doc["load"] == 1 and len(doc["load_pids"]) == 1
    assert all(_gone(pid) for pid in doc["load_pids"])
    assert doc["rows"][0]["plan_ms"]["p99"] >= doc["rows"][0]["plan_ms"]["median"]


def test_bench_load_is_validated(tmp_path, capsys):
    too_many = 4 * (os.cpu_count() or 1) + 1
    for load in (-1, too_many):
        assert run_cli("bench", "--load", load, "--out", tmp_path / "b.json") == 2
        err = capsys.readouterr().err
        assert "field '--load'" in err and "4 per core" in err
    assert run_cli("bench", "--load", 1, "--compare", "--out", tmp_path / "b.json") == 2
    assert "field '--load'" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_busy_processes_are_stopped_on_an_error_or_ctrl_c(error):
    from scc_opt.bench.load import busy_processes

    seen = []
    with pytest.raises(error):
        with busy_processes(2) as pids:
            seen += pids
            assert not any(_gone(pid) for pid in pids)
            raise error()
    assert len(seen) == 2 and all(_gone(pid) for pid in seen)


_TINY_FLEET_BENCH = ("--fleet", "fleet-4", "--uavs", 1, "--planners", "fleet-equal", "--steps", 3)


def _user_file(tmp):
    p = tmp / "b.json"
    p.write_text("user data\n")
    return p


def _user_folder(tmp):
    p = tmp / "b.json"
    p.mkdir()
    return p


def _symlink(tmp):
    (tmp / "victim.txt").write_text("victim\n")
    p = tmp / "b.json"
    p.symlink_to(tmp / "victim.txt")
    return p


def _file_as_parent(tmp):
    (tmp / "pf").write_text("x\n")
    return tmp / "pf" / "b.json"


@pytest.mark.parametrize(
    "make, pattern",
    [
        (_user_file, "was not written by scc-opt bench"),
        (_user_folder, "is not a regular file"),
        (_symlink, "is a symlink"),
        (_file_as_parent, "is not a folder"),
    ],
)
@pytest.mark.parametrize("fleet", [True, False])
def test_bench_never_overwrites_what_it_did_not_write(tmp_path, capsys, make, pattern, fleet):
    out = make(tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    args = _TINY_FLEET_BENCH if fleet else ("--planners", "aif-one-step", "--steps", 3)
    assert run_cli("bench", *args, "--out", out) == 2
    err = capsys.readouterr().err
    assert "field '--out'" in err and pattern in err and "Traceback" not in err
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before  # nothing written, nothing changed


def test_bench_replaces_its_own_json_and_keeps_the_steps_given(tmp_path):
    out = tmp_path / "new" / "b.json"
    args = ("--fleet", "fleet-4", "--uavs", 1, "--planners", "fleet-equal", "--out", out)
    assert run_cli("bench", *args, "--steps", 3) == 0
    assert json.loads(out.read_text())["written_by"] == "scc-opt bench"
    assert run_cli("bench", *args, "--steps", 200) == 0  # an explicit 200 is 200, not 50
    doc = json.loads(out.read_text())
    assert doc["steps"] == 200 and doc["rows"][0]["slots_measured"] == 199
    assert sorted(p.name for p in out.parent.iterdir()) == ["b.json"]  # no temporary left


@pytest.mark.parametrize("fleet", [True, False])
def test_bench_caps_the_repeat_count(tmp_path, capsys, fleet):
    args = _TINY_FLEET_BENCH if fleet else ("--planners", "aif-one-step", "--steps", 3)
    assert run_cli("bench", *args, "--repeat", 10**8, "--out", tmp_path / "b.json") == 2
    assert "field '--repeat': expected an integer in 1..1000" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_fleet_bench_checks_every_planner_before_timing(tmp_path, capsys):
    args = ("--fleet", "fleet-4", "--uavs", 1, "--planners", "fleet-equal", "efe-n10")
    assert run_cli("bench", *args, "--steps", 3, "--out", tmp_path / "b.json") == 2
    cap = capsys.readouterr()
    assert "field 'planner'" in cap.err and "plans for one UAV" in cap.err
    assert cap.out == ""  # refused before the table starts
    assert not (tmp_path / "b.json").exists()


def test_fleet_bench_alpha_override(tmp_path, capsys):
    out = tmp_path / "bf.json"
    args = ("--fleet", "fleet-4", "--uavs", 1, "--planners", "fleet-equal", "--steps", 3)
    assert run_cli("bench", *args, "--alpha", 0.01, "--out", out) == 0
    assert json.loads(out.read_text())["alpha"] == [0.01] * 4
    assert run_cli("bench", "--alpha", 0.01, "--out", tmp_path / "b.json") == 2
    assert "field '--alpha'" in capsys.readouterr().err


def test_bench_on_a_channel_scenario(tmp_path):
    out = tmp_path / "bench.json"
    args = ("--planners", "coupled-n10", "--steps", 4, "--scenario", "ckm-zones", "--out", out)
    assert run_cli("bench", *args) == 0
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "ckm-zones"
    assert [r["planner"] for r in doc["rows"]][0] == "coupled-n10"


def test_paired_differences_match_sweep_points(tmp_path):
    exp_path = _write(
        tmp_path,
        "h.toml",
        """
planners = ["aif-one-step", "efe", "ce"]
seeds = 2
steps = 10
[sweep]
horizon = [1, 3]
[[paired]]
a = "efe"
b = "aif-one-step"
[[paired]]
a = "ce"
b = "efe"
""",
    )
    from scc_opt import load_experiment, run_experiment, summarize

    exp = load_experiment(exp_path)
    s = summarize(exp, run_experiment(exp))
    pairs = [
        (d["a"], d["b"], d["params_a"]["horizon"], d["params_b"]["horizon"])
        for d in s["paired_differences"]
    ]
    # aif is not swept: it pairs with every efe horizon; ce and efe pair at equal horizons
    assert pairs == [
        ("efe", "aif-one-step", 1, 1),
        ("efe", "aif-one-step", 3, 1),
        ("ce", "efe", 1, 1),
        ("ce", "efe", 3, 3),
    ]
    # efe at N = 1 is the paper's closed form: the paired difference is ~0
    d0 = s["paired_differences"][0]["total_cost"]
    assert abs(d0["mean"]) < 1e-6 * 2e3


def test_ctrl_c_with_workers_stops_them_and_writes_nothing(tmp_path):
    import signal
    import time

    out = tmp_path / "out"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scc_opt",
            "run",
            "paper-table",
            "--seeds",
            "100",  # the file's 20 end within seconds: a fast machine could finish by 1.5 s
            "--workers",
            "2",
            "--out",
            str(out),
        ],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    first = p.stderr.readline()  # printed once the experiment is loaded, before the runs
    assert "paper-table" in first
    time.sleep(1.5)  # the workers are running
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    # no partial results folder; at most the work folder of the runs saved so far (--resume)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] in ([], [".out.work"])


def test_out_folder_safety(tmp_path, monkeypatch, capsys):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep me")
    afile = tmp_path / "afile"
    afile.write_text("x")
    monkeypatch.chdir(tmp_path)
    for out, msg in [
        (user, "not a previous results folder"),
        (afile, "not a folder"),
        (".", "current folder"),
        (tmp_path.parent, "current folder"),
    ]:
        assert run_cli("run", "smoke", "--out", out) == 2
        assert msg in capsys.readouterr().err
    assert (user / "notes.txt").read_text() == "keep me"
    # a previous results folder: its own files are replaced, a user's file next to them is kept
    prev = tmp_path / "prev"
    assert run_cli("run", "smoke", "--out", prev, "--no-figures") == 0
    (prev / "stale.txt").write_text("old")
    assert run_cli("run", "smoke", "--out", prev, "--no-figures") == 0
    assert (prev / "stale.txt").read_text() == "old" and (prev / "summary.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "mine", "prev"]


def test_bench_compare_writes_json_with_exact_default_backend(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    args = ("bench", "--compare", "--planners", "efe-n10-limited", "--steps", 12, "--out", out)
    assert run_cli(*args) == 0
    doc = json.loads(out.read_text())
    rows = {r["contender"]: r for r in doc["planners"]["efe-n10-limited"]["rows"]}
    assert {"daqp", "clarabel", "cvxpy"} <= set(rows)
    for name in ("daqp", "clarabel", "cvxpy"):  # every backend certified exact: u0 to 1e-8
        assert rows[name]["statuses"] == {"optimal": 6}
        assert rows[name]["max_u0_err"] <= 1e-8
    assert rows["clarabel"]["ratio_to_clarabel"] == 1.0
    assert "ratio to clarabel" in capsys.readouterr().out
