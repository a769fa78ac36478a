"""Saved runs: --resume after SIGKILL, refusals, progress, and ``scc-opt report``."""

import io
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scc_opt import cli
from scc_opt.runner.progress import Progress

from .plugin_pkg import write_package, write_planner

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("plan_time_ms", "solve_time_ms")


def run_cli(*args):
    return cli.main([str(a) for a in args])


def _summary(out):
    """summary.json without the wall-clock fields (they are measured, not computed)."""
    s = json.loads((out / "summary.json").read_text())
    for r in s["rows"]:
        for k in TIMING:
            r.pop(k)
    return s


def _csv(out):
    lines = (out / "runs.csv").read_text().splitlines()
    col = lines[0].split(",").index("plan_time_median_ms")
    return [[c for i, c in enumerate(line.split(",")) if i != col] for line in lines]


def test_resume_after_sigkill_reruns_only_missing_runs(tmp_path, monkeypatch):
    site = write_package(tmp_path / "site", "user_pkg_resume")
    log = tmp_path / "runs.log"
    pl = write_planner(tmp_path / "slow.toml", "user_pkg_resume:Echo", log=str(log))
    exp = tmp_path / "e.toml"
    exp.write_text(f'planners = ["{pl}", "aif-one-step"]\nseeds = 5\nsteps = 15\n')
    out = tmp_path / "out"
    work = tmp_path / ".out.work" / "runs"
    env = {**os.environ, "PYTHONPATH": str(site), "ECHO_SLEEP_S": "0.04"}
    cmd = [sys.executable, "-m", "scc_opt", "run", str(exp), "--out", str(out), "--no-figures"]
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (work.is_dir() and len(list(work.glob("r*.json"))) >= 2):
        assert p.poll() is None and time.monotonic() < deadline, "no run was saved"
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)  # no clean-up of any kind
    p.wait(timeout=30)
    saved = len(list(work.glob("r*.json")))
    assert 2 <= saved < 5, saved  # killed mid-run: the slow plugin's 5 runs take > 3 s
    assert not out.exists()
    runs_before = len(log.read_text().splitlines())

    env["ECHO_SLEEP_S"] = "0"
    r = subprocess.run([*cmd, "--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"resuming: {saved} of 10 runs saved" in r.stderr
    # the plugin row has 5 runs: only the ones not saved ran again (the rest are aif's)
    redone_plugin = len(log.read_text().splitlines()) - runs_before
    assert redone_plugin == 5 - saved
    assert not (tmp_path / ".out.work").exists()
    assert len(list((out / "saved-runs" / "runs").glob("r*.json"))) == 10

    monkeypatch.syspath_prepend(str(site))
    ref = tmp_path / "ref"
    assert run_cli("run", exp, "--out", ref, "--no-figures") == 0  # uninterrupted
    assert _summary(out) == _summary(ref)
    assert _csv(out) == _csv(ref)


def _interrupted_smoke(tmp_path, monkeypatch, n_runs):
    """Run smoke into tmp/out and stop it (KeyboardInterrupt) after ``n_runs`` saved runs."""
    import scc_opt.runner.runstore as runstore

    fixed = tmp_path / "fk.toml"
    fixed.write_text('type = "fixed-k"\nk = 8\n')
    exp = tmp_path / "smoke.toml"  # 4 rows x 2 seeds, like the shipped smoke experiment
    exp.write_text(
        f'planners = ["aif-one-step", "{fixed}"]\nseeds = 2\nsteps = 30\n'
        "[sweep]\nalpha = [1e-3, 1e-1]\n"
    )
    real = runstore.RunStore.save
    count = {"n": 0}

    def save(self, result, experiment):
        if count["n"] == n_runs:
            raise KeyboardInterrupt
        count["n"] += 1
        real(self, result, experiment)

    monkeypatch.setattr(runstore.RunStore, "save", save)
    assert run_cli("run", exp, "--out", tmp_path / "out", "--no-figures") == 130
    monkeypatch.setattr(runstore.RunStore, "save", real)
    return exp


def test_ctrl_c_then_resume_gives_the_same_summary(tmp_path, monkeypatch, capsys):
    exp = _interrupted_smoke(tmp_path, monkeypatch, 3)
    err = capsys.readouterr().err
    assert "3 of 8 runs are saved" in err and "--resume" in err
    import scc_opt.runner.executors as executors

    calls = []
    real = executors.execute
    monkeypatch.setattr(executors, "execute", lambda spec, p=None: calls.append(1) or real(spec, p))
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--no-figures", "--resume") == 0
    assert len(calls) == 8 - 3
    # a finished run: --resume again redoes nothing and rewrites the same summary
    calls.clear()
    first = _summary(out)
    assert run_cli("run", exp, "--out", out, "--no-figures", "--resume") == 0
    assert calls == [] and _summary(out) == first
    ref = tmp_path / "ref"
    assert run_cli("run", exp, "--out", ref, "--no-figures") == 0
    assert _summary(out) == _summary(ref) and _csv(out) == _csv(ref)


def test_ctrl_c_names_the_work_folder_and_the_command_that_resumes(tmp_path, monkeypatch, capsys):
    exp = _interrupted_smoke(tmp_path, monkeypatch, 3)
    out, work = tmp_path / "out", tmp_path / ".out.work"
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    command = f"scc-opt run {exp} --out {out} --no-figures --resume"
    assert err[-2] == (
        f"scc-opt: 3 of 8 runs are saved in {work}/; to compute only the missing ones,"
        f" run: {command}"
    ), err
    assert err[-1] == "scc-opt: interrupted; no results written"
    # that command, as printed, resumes the run
    words = shlex.split(command)
    assert run_cli(*words[1:]) == 0 and not work.exists()
    assert f"resuming: 3 of 8 runs saved in {work}" in capsys.readouterr().err

    # Ctrl-C while the results are written: every run is saved, nothing is computed again
    import scc_opt.output.report as report
    import scc_opt.runner.executors as executors

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_outputs", interrupted)
    again = tmp_path / "again"
    assert run_cli("run", exp, "--out", again, "--quiet") == 130
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert err[-2] == (
        f"scc-opt: all 8 runs are saved in {tmp_path / '.again.work'}/; to write the results"
        f" without computing them again, run: scc-opt run {exp} --out {again} --quiet --resume"
    ), err
    monkeypatch.undo()
    monkeypatch.setattr(executors, "execute", lambda *a: pytest.fail("nothing to compute"))
    assert run_cli("run", exp, "--out", again, "--quiet", "--resume") == 0
    assert _summary(again) == _summary(out)


@pytest.mark.parametrize("change", ["experiment", "planner option", "code version"])
def test_resume_refuses_a_changed_experiment(tmp_path, monkeypatch, capsys, change):
    exp = _interrupted_smoke(tmp_path, monkeypatch, 2)
    work = tmp_path / ".out.work"

    def files():
        return sorted((str(p), p.read_bytes()) for p in work.rglob("*") if p.is_file())

    before = files()
    assert len(before) == 1 + 2  # the manifest and two runs
    if change == "experiment":
        exp.write_text(exp.read_text().replace("steps = 30", "steps = 31"))
    elif change == "planner option":
        (tmp_path / "fk.toml").write_text('type = "fixed-k"\nk = 9\n')
    else:
        import scc_opt.runner.session as session

        monkeypatch.setattr(session, "code_hash", lambda types: "0" * 64)
    capsys.readouterr()
    assert run_cli("run", exp, "--out", tmp_path / "out", "--resume") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "field '--resume'" in err, err
    what = "different code version" if change == "code version" else "different experiment"
    assert what in err and "hash" in err, err
    assert not (tmp_path / "out").exists()
    assert files() == before
    # without --resume the run starts over, as before
    assert run_cli("run", exp, "--out", tmp_path / "out", "--no-figures") == 0
    assert not work.exists()


def test_foreign_work_folder_is_left_alone(tmp_path, capsys):
    work = tmp_path / ".out.work"
    work.mkdir()
    (work / "notes.txt").write_text("mine")
    assert run_cli("run", "smoke", "--out", tmp_path / "out") == 2
    assert "not made by scc-opt" in capsys.readouterr().err
    assert (work / "notes.txt").read_text() == "mine" and not (tmp_path / "out").exists()


def test_report_rebuilds_from_saved_runs_without_running(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    assert run_cli("run", "smoke", "--out", out, "--no-figures") == 0
    report = (out / "report.md").read_text()
    (out / "report.md").unlink()
    (out / "notes.txt").write_text("keep")
    import scc_opt.runner.executors as executors
    import scc_opt.simulation.single as simulation

    def boom(*a, **k):
        raise AssertionError("report must not run anything")

    monkeypatch.setattr(executors, "execute", boom)
    monkeypatch.setattr(simulation, "simulate", boom)
    monkeypatch.chdir(tmp_path)  # from another folder: the run's folder is used to reload
    assert run_cli("report", out, "--no-figures") == 0
    assert (out / "report.md").read_text() == report
    assert run_cli("report", out) == 0  # now with the figures
    for f in ("trajectory.png", "subcarriers.png", "cumulative_costs.png", "alpha_tradeoff.png"):
        assert (out / f).stat().st_size > 0 and f"![{f}]({f})" in (out / "report.md").read_text()
    assert (out / "notes.txt").read_text() == "keep"
    assert not list(tmp_path.glob(".out.re*"))  # no temporary folder left


@pytest.mark.parametrize("value", [12345.0, float("nan"), "abc", None])
def test_a_saved_run_edited_since_is_not_reused(tmp_path, value):
    from scc_opt.runner.runstore import RunStore

    out = tmp_path / "out"
    assert run_cli("run", "smoke", "--out", out, "--no-figures") == 0
    store = RunStore(out / "saved-runs")
    exp_hash = store.manifest()["experiment_hash"]
    saved = store.load(exp_hash)
    files = store.run_files()
    assert len(saved) == len(files) >= 2
    doc = json.loads(files[0].read_text())
    doc["result"]["control_cost"] = value
    files[0].write_text(json.dumps(doc))
    again = store.load(exp_hash)
    assert len(again) == len(saved) - 1  # that run would be computed again
    doc = json.loads(files[1].read_text())
    doc["result"]["trace"] = {**doc["result"].get("trace", {}), "k": [999]}
    files[1].write_text(json.dumps(doc))
    assert len(store.load(exp_hash)) == len(saved) - 2


def _snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_report_never_overwrites_an_edited_report_or_reads_changed_runs(tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli("run", "smoke", "--out", out, "--no-figures") == 0
    with open(out / "report.md", "a") as fh:
        fh.write("MY NOTES\n")
    before = _snapshot(out)
    capsys.readouterr()
    assert run_cli("report", out, "--no-figures") == 2
    err = capsys.readouterr().err
    assert "report.md is changed since the tool's marker" in err, err
    assert _snapshot(out) == before  # the notes are kept, nothing rewritten
    (out / "report.md").write_text(before[out / "report.md"].decode().replace("MY NOTES\n", ""))
    assert run_cli("report", out, "--no-figures") == 0  # unchanged again: rewritten
    run_file = next((out / "saved-runs" / "runs").glob("r*.json"))
    doc = json.loads(run_file.read_text())
    doc["result"]["control_cost"] = 12345.0
    run_file.write_text(json.dumps(doc))
    before = _snapshot(out)
    capsys.readouterr()
    assert run_cli("report", out, "--no-figures") == 2
    assert "is not the tool's unchanged saved runs" in capsys.readouterr().err
    assert _snapshot(out) == before


def test_report_refuses_bad_folders(tmp_path, capsys):
    plain = tmp_path / "plain"
    plain.mkdir()
    assert run_cli("report", plain) == 2
    assert "not a results folder with saved runs" in capsys.readouterr().err
    exp = tmp_path / "e.toml"
    exp.write_text('planners = ["greedy"]\nseeds = 2\nsteps = 3\n')
    out = tmp_path / "out"
    assert run_cli("run", exp, "--out", out, "--no-figures") == 0
    exp.write_text('planners = ["greedy"]\nseeds = 2\nsteps = 4\n')
    capsys.readouterr()
    assert run_cli("report", out) == 2
    err = capsys.readouterr().err
    assert "changed since the runs were made" in err and len(err.strip().splitlines()) == 1


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_line_shows_done_total_elapsed_eta():
    now = {"t": 100.0}
    stream = _Tty()
    p = Progress(8, done=2, stream=stream, clock=lambda: now["t"])
    now["t"] = 110.0
    p(4, 8)  # 2 runs in 10 s, 4 left: 20 s
    assert stream.getvalue().endswith("runs 4/8  elapsed 0:10  ETA 0:20\x1b[K")
    quiet = io.StringIO()  # not a terminal
    q = Progress(8, stream=quiet)
    q(8, 8)
    q.close()
    assert quiet.getvalue() == ""


def test_cli_progress_on_a_terminal_and_quiet(tmp_path, monkeypatch):
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert run_cli("run", "smoke", "--out", tmp_path / "a", "--no-figures") == 0
    assert "runs 8/8" in tty.getvalue() and "ETA" in tty.getvalue()
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert run_cli("run", "smoke", "--out", tmp_path / "b", "--no-figures", "--quiet") == 0
    assert tty.getvalue() == ""


def test_the_code_fingerprint_sees_code_not_docstrings_or_comments(tmp_path):
    """--resume's code hash is over each module's syntax tree without docstrings: editing a
    docstring or a comment keeps the saved runs; a changed constant or statement does not."""
    from scc_opt.runner.runstore import _code_digest, code_hash

    base = 'def f(x):\n    """Doc."""\n    return 2 * x  # double\n'
    same = [
        'def f(x):\n    """Another doc, longer."""\n    return 2 * x  # a new comment\n',
        "def f(x):\n    return 2 * x\n",  # the docstring removed
        '"""A module doc."""\n\n\ndef f(x):\n    """Doc."""\n\n    return 2 * x\n',
    ]
    changed = [
        'def f(x):\n    """Doc."""\n    return 3 * x\n',
        'def f(y):\n    """Doc."""\n    return 2 * y\n',
        'def f(x):\n    """Doc."""\n    x = x + 0\n    return 2 * x\n',
    ]
    d0 = _code_digest(base.encode(), "m.py")
    for text in same:
        assert _code_digest(text.encode(), "m.py") == d0, text
    for text in changed:
        assert _code_digest(text.encode(), "m.py") != d0, text
    # a docstring that is the whole body leaves a valid tree, unlike an empty body
    assert _code_digest(b'def g():\n    """Only a doc."""\n', "m.py") == _code_digest(
        b"def g():\n    pass\n", "m.py"
    )
    # the package's own hash is stable from call to call and a hex SHA-256
    h = code_hash()
    assert h == code_hash() and len(h) == 64 and int(h, 16) >= 0
