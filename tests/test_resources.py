"""Config names resolve from ./planners, ./experiments first, then the installed copies."""

import importlib.resources
from pathlib import Path

from scc_opt import cli
from scc_opt.core import resources
from scc_opt.planning.specs import find_config

ROOT = Path(__file__).resolve().parents[1]


def test_current_folder_first_then_installed(tmp_path, monkeypatch, capsys):
    (tmp_path / "planners").mkdir()
    (tmp_path / "experiments").mkdir()
    (tmp_path / "planners" / "greedy.toml").write_text('type = "greedy"\ndescription = "mine"\n')
    (tmp_path / "planners" / "mine.toml").write_text('type = "aif"\ndescription = "my own"\n')
    (tmp_path / "experiments" / "mine-exp.toml").write_text('planners = ["mine"]\n')
    monkeypatch.chdir(tmp_path)
    assert find_config("planners", "greedy").resolve() == tmp_path / "planners" / "greedy.toml"
    assert find_config("planners", "aif-one-step").resolve() == ROOT / "planners" / (
        "aif-one-step.toml"
    )
    assert cli.main(["list"]) == 0
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines() if ln[:2] == "  "}
    assert "./planners (shadows installed)" in lines["greedy"] and "mine" in lines["greedy"]
    assert "./planners" in lines["mine"] and "shadows" not in lines["mine"]
    assert " installed " in lines["aif-one-step"]
    assert "./experiments" in lines["mine-exp"] and " installed " in lines["paper-table"]


def test_installed_copy_comes_from_package_data(tmp_path, monkeypatch):
    # a wheel carries the configs as scc_opt/_data/<kind>; importlib.resources finds them
    fake_pkg = tmp_path / "site" / "scc_opt"
    (fake_pkg / "_data" / "planners").mkdir(parents=True)
    (fake_pkg / "_data" / "planners" / "only-in-wheel.toml").write_text('type = "aif"\n')
    real = importlib.resources.files

    def files(package):
        return fake_pkg if package == "scc_opt" else real(package)

    monkeypatch.setattr(importlib.resources, "files", files)
    monkeypatch.chdir(tmp_path)
    assert resources.installed_dir("planners") == fake_pkg / "_data" / "planners"
    assert find_config("planners", "only-in-wheel").name == "only-in-wheel.toml"
    # no copy in the package: a source checkout's own folders are the installed copies
    assert resources.installed_dir("experiments") == ROOT / "experiments"
