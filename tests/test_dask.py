"""Sweeps on Dask distributed give the local executor's numbers, also when a worker dies."""

import json

import pytest

from scc_opt import cli

from .plugin_pkg import write_package, write_planner

distributed = pytest.importorskip("distributed")
import dask  # noqa: E402

COSTS = ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers", "status_counts")


def run_cli(*args):
    return cli.main([str(a) for a in args])


def _costs(out):
    s = json.loads((out / "summary.json").read_text())
    rows = [(r["planner"], r["params"], *(r[m] for m in COSTS)) for r in s["rows"]]
    pairs = [(d["a"], d["b"], d["total_cost"]) for d in s["paired_differences"]]
    csv = [line.split(",")[:7] for line in (out / "runs.csv").read_text().splitlines()]
    return rows, pairs, csv


def test_local_cluster_matches_local_executor(tmp_path, capsys):
    exp = tmp_path / "e.toml"
    exp.write_text(
        'scenario = "paper-as-written"\n'
        'planners = ["aif-one-step", "efe-n10-limited", "random-sensing"]\n'
        "seeds = 3\nsteps = 15\n"
        '[[paired]]\na = "efe-n10-limited"\nb = "aif-one-step"\n'
    )
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert run_cli("run", exp, "--out", local, "--no-figures") == 0
    args = ("--executor", "dask", "--workers", 2, "--no-figures")
    assert run_cli("run", exp, "--out", dask, *args) == 0
    assert "dask LocalCluster of 2 worker(s)" in capsys.readouterr().err
    assert _costs(dask) == _costs(local)  # bit for bit: floats compared exactly
    assert len(_costs(dask)[2]) == 1 + 3 * 3


@pytest.fixture
def cluster(tmp_path, monkeypatch):
    site = write_package(tmp_path / "site", "user_pkg_dask")
    monkeypatch.syspath_prepend(str(site))  # the worker processes inherit the path
    monkeypatch.setenv("PYTHONPATH", str(site))
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as c:
        yield c


def test_worker_killed_mid_task_is_retried(tmp_path, cluster, capsys):
    marker = tmp_path / "died-once"
    pl = write_planner(tmp_path / "die.toml", "user_pkg_dask:Echo", die_marker=str(marker))
    exp = tmp_path / "e.toml"
    exp.write_text(f'planners = ["aif-one-step", "{pl}"]\nseeds = 3\nsteps = 12\n')
    dask = tmp_path / "dask"
    args = ("--scheduler", cluster.scheduler_address, "--no-figures")
    assert run_cli("run", exp, "--out", dask, *args) == 0
    assert marker.read_text().startswith("killed")  # a worker process did exit mid-task
    local = tmp_path / "local"
    assert run_cli("run", exp, "--out", local, "--no-figures") == 0  # marker: no exit now
    rows, _, csv = _costs(dask)
    assert len(rows) == 2 and len(csv) == 1 + 2 * 3
    assert _costs(dask) == _costs(local)
    assert rows[0][2:] == rows[1][2:]  # the plugin (gain 1) equals aif-one-step


def test_unreachable_scheduler_exits_2(tmp_path, capsys):
    exp = tmp_path / "e.toml"
    exp.write_text('planners = ["aif-one-step"]\nseeds = 1\nsteps = 2\n')
    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = run_cli("run", exp, "--out", out, "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2
    err = capsys.readouterr().err
    assert "field '--scheduler'" in err and "cannot connect" in err
    assert not out.exists() and not list(tmp_path.glob(".out*"))
