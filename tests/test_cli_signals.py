"""Ctrl-C at any moment, including start-up: exit 130 and no traceback; lazy package import."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import scc_opt

from .conftest import default_sigint
from .plugin_pkg import write_package, write_planner

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).with_name("scc-opt")


def test_importing_the_command_does_not_import_the_numerical_stack():
    code = (
        "import sys, scc_opt.cli\n"
        "heavy = [m for m in ('numpy', 'scipy', 'cvxpy', 'clarabel') if m in sys.modules]\n"
        "print(heavy)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "[]"


def test_public_names_are_unchanged_and_resolve():
    expected = {
        "Belief", "CoupledSensing", "EFEOptions", "EFEPlanner", "SensingResult", "ConfigError",
        "Dynamics", "Experiment", "GoalPrior", "Plan", "Planner", "PlannerSpec", "Run",
        "Scenario", "SensingModel", "Trajectory", "free_energy", "gaussian_vfe",
        "load_experiment", "load_planner", "load_planner_spec", "load_scenario",
        "planner_types", "predict", "run_experiment", "simulate", "summarize", "update",
        # added with the planning package split
        "ConstraintSet", "ControlOptions", "StageConstraint", "OneHotOptions", "OneHotPlanner",
        "SensingOptions",
        # added with user planner plugins
        "PlannerOptions",
        # added with the joint planner
        "JointOptions", "JointPlanner",
        # added with fleets
        "Fleet", "FleetRun", "load_fleet", "simulate_fleet",
        # added with the channel models
        "ChannelMap", "load_channel_map",
    }  # fmt: skip
    assert set(scc_opt.__all__) == expected and len(scc_opt.__all__) == len(expected)
    from scc_opt import inference, model, simulation

    assert scc_opt.Belief is inference.Belief and scc_opt.Scenario is model.Scenario
    assert scc_opt.simulate is simulation.simulate
    for name in scc_opt.__all__:
        assert getattr(scc_opt, name) is not None
    assert set(scc_opt.__all__) <= set(dir(scc_opt))
    with pytest.raises(AttributeError, match="no_such_name"):
        scc_opt.no_such_name  # noqa: B018


@pytest.mark.parametrize("delay", [0.3, 0.8, 1.5, 4.0])
def test_ctrl_c_at_any_moment_exits_130_without_traceback(tmp_path, delay):
    cmd = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "scc_opt"]
    out = tmp_path / "out"
    # 100 seeds (the file has 20): the run outlasts the longest delay on a fast machine
    # (the paper table alone takes about 4 s, so at 4 s it could finish first)
    p = subprocess.Popen(
        [*cmd, "run", "paper-table", "--seeds", "100", "--out", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
        preexec_fn=default_sigint,
    )
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    # 130: our handler ran; -SIGINT: the signal came before Python could handle it (a
    # shell reports both as 130)
    assert p.returncode in (130, -signal.SIGINT), (p.returncode, err)
    if p.returncode == 130:
        assert err.strip().splitlines()[-1] == "scc-opt: interrupted; no results written"
    # no results folder; at most the work folder of the runs saved so far (for --resume)
    assert not out.exists()
    left = list(tmp_path.iterdir())
    assert left in ([], [tmp_path / ".out.work"]), left
    if left:
        work = left[0]
        assert {p.name for p in work.iterdir()} <= {"run.json", "runs"}
        assert all(f.name.startswith("r") for f in (work / "runs").iterdir())


def test_ctrl_c_during_imports_is_handled(tmp_path, monkeypatch):
    # deterministic version of an early Ctrl-C: the first heavy import raises it
    code = (
        "import builtins, sys\n"
        "real = builtins.__import__\n"
        "def imp(name, *a, **k):\n"
        "    if name == 'numpy' or name.startswith('numpy.'):\n"
        "        raise KeyboardInterrupt\n"
        "    return real(name, *a, **k)\n"
        "builtins.__import__ = imp\n"
        "from scc_opt.cli import main\n"
        "sys.exit(main())\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code, "run", "smoke", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert p.returncode == 130, p.stderr
    assert "Traceback" not in p.stderr and "interrupted" in p.stderr
    assert list(tmp_path.iterdir()) == []


def test_python_m_exits_130_after_a_ctrl_c_in_code_run_from_a_string(tmp_path):
    # CPython's `python -m` remembers a KeyboardInterrupt that escaped an exec() of a string
    # even when it was caught (dataclasses, namedtuple and multiprocessing build code that
    # way), and would die by SIGINT (-2) instead of exiting with the 130 main() returned
    site = write_package(tmp_path / "site", "user_pkg_int")
    pl = write_planner(tmp_path / "p.toml", "user_pkg_int:Echo", misbehave="ctrl-c-in-exec")
    exp = tmp_path / "exp.toml"
    exp.write_text(f'planners = ["{pl}"]\nseeds = 1\nsteps = 5\n')
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "scc_opt", "run", str(exp), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(site)])},
    )
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.strip().splitlines()[-1] == "scc-opt: interrupted; no results written"
    assert "Traceback" not in p.stderr and not out.exists()
