"""--out never destroys a file the tool did not write."""

import json
import os
from pathlib import Path

import pytest

from scc_opt import cli
from scc_opt.core.files import MARKER, inspect_output_dir, install_outputs


def run(*args):
    return cli.main([str(a) for a in args])


def _writer(files):
    def write(tmp: Path):
        for name, text in files.items():
            (tmp / name).write_text(text)
        return list(files)

    return write


def _tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): (os.readlink(p) if p.is_symlink() else p.read_text())
        for p in sorted(root.rglob("*"))
        if p.is_symlink() or p.is_file()
    }


def test_new_folder_gets_a_marker_listing_what_was_written(tmp_path):
    out = tmp_path / "a" / "b" / "res"
    install_outputs(out, _writer({"summary.json": "{}", "report.md": "r"}), info={"x": 1})
    doc = json.loads((out / MARKER).read_text())
    assert doc["tool"] == "scc-opt" and doc["x"] == 1
    assert sorted(doc["files"]) == ["report.md", "summary.json"]
    assert all(len(h) == 1 and len(h[0]) == 64 for h in doc["files"].values())
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "report.md", "summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]  # no temporary folder left


def test_replaces_only_listed_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "res"
    install_outputs(out, _writer({"summary.json": "1", "horizon.png": "old figure"}))
    (out / "thesis.tex").write_text("my thesis")
    install_outputs(out, _writer({"summary.json": "2", "report.md": "r2"}))
    assert (out / "thesis.tex").read_text() == "my thesis"
    assert (out / "summary.json").read_text() == "2"
    assert not (out / "horizon.png").exists()  # the tool's own stale figure is removed
    assert sorted(json.loads((out / MARKER).read_text())["files"]) == ["report.md", "summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_a_folder_of_only_the_tools_files_is_replaced_as_a_whole(tmp_path):
    out = tmp_path / "res"
    install_outputs(out, _writer({"summary.json": "1", "runs.csv": "c"}))
    inode = out.stat().st_ino
    install_outputs(out, _writer({"summary.json": "2"}))
    assert out.stat().st_ino != inode  # a new folder, renamed into place
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


@pytest.mark.parametrize(
    "prepare, pattern",
    [
        (lambda d: (d / "notes.txt").write_text("x"), "not a previous results folder"),
        (lambda d: (d / "summary.json").write_text("{}"), "not a previous results folder"),
        (lambda d: (d / MARKER).write_text("not json"), "not a previous results folder"),
        (
            lambda d: (d / MARKER).write_text(
                json.dumps({"tool": "scc-opt", "files": {"thesis.tex": ["0" * 64]}})
            ),
            "not a previous results folder",
        ),
    ],
)
def test_a_folder_the_tool_does_not_own_is_refused(tmp_path, prepare, pattern):
    out = tmp_path / "res"
    out.mkdir()
    prepare(out)
    (out / "thesis.tex").write_text("mine")
    before = _tree(tmp_path)
    with pytest.raises(ValueError, match=pattern):
        install_outputs(out, _writer({"summary.json": "new"}))
    assert _tree(tmp_path) == before


def test_a_changed_or_unlisted_output_file_is_refused(tmp_path):
    out = tmp_path / "res"
    install_outputs(out, _writer({"summary.json": "1"}))
    (out / "report.md").write_text("the user's own report")
    with pytest.raises(ValueError, match="report.md is not listed"):
        install_outputs(out, _writer({"summary.json": "2", "report.md": "r"}))
    (out / "report.md").unlink()
    (out / "summary.json").write_text("edited by hand")
    with pytest.raises(ValueError, match="summary.json is changed since"):
        install_outputs(out, _writer({"summary.json": "2"}))
    assert (out / "summary.json").read_text() == "edited by hand"


def test_force_overwrites_only_output_names(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    (out / "report.md").write_text("my report")
    (out / "trajectory.png").write_text("my figure, not written again")
    install_outputs(out, _writer({"summary.json": "s", "report.md": "r"}), force=True)
    assert (out / "thesis.tex").read_text() == "mine"
    assert (out / "trajectory.png").read_text() == "my figure, not written again"
    assert (out / "report.md").read_text() == "r"
    assert sorted(json.loads((out / MARKER).read_text())["files"]) == ["report.md", "summary.json"]


def test_symlinks(tmp_path):
    target = tmp_path / "target"
    target.mkdir()
    (target / "keep.txt").write_text("k")
    link = tmp_path / "link"
    link.symlink_to(target)
    for force in (False, True):
        with pytest.raises(ValueError, match="symbolic link"):
            inspect_output_dir(link, force=force)
    with pytest.raises(ValueError, match="symbolic link"):
        install_outputs(link, _writer({"summary.json": "s"}), force=True)
    assert link.is_symlink() and _tree(target) == {"keep.txt": "k"}
    # a symlink inside a results folder with an output name: never followed
    out = tmp_path / "res"
    out.mkdir()
    (out / "summary.json").symlink_to(target / "keep.txt")
    with pytest.raises(ValueError, match="not a previous results folder"):
        install_outputs(out, _writer({"summary.json": "s"}))
    install_outputs(out, _writer({"summary.json": "s"}), force=True)
    assert (target / "keep.txt").read_text() == "k" and (out / "summary.json").read_text() == "s"


def test_an_output_name_that_is_a_folder_is_refused(tmp_path):
    out = tmp_path / "res"
    (out / "summary.json").mkdir(parents=True)
    with pytest.raises(ValueError, match="is a folder"):
        install_outputs(out, _writer({"summary.json": "s"}), force=True)


def test_failure_while_writing_leaves_nothing_not_even_the_parents(tmp_path):
    def boom(tmp):
        (tmp / "summary.json").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        install_outputs(tmp_path / "p" / "q" / "res", boom)
    assert list(tmp_path.iterdir()) == []


def test_cli_out_rules(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    user = tmp_path / "mine"
    user.mkdir()
    (user / "summary.json").write_text("{}")  # an old results folder, no marker
    (user / "thesis.tex").write_text("keep me")
    assert run("run", "smoke", "--out", user, "--no-figures", "--steps", 3) == 2
    assert "--force" in capsys.readouterr().err
    assert _tree(user) == {"summary.json": "{}", "thesis.tex": "keep me"}
    assert run("run", "smoke", "--out", user, "--no-figures", "--steps", 3, "--force") == 0
    assert (user / "thesis.tex").read_text() == "keep me"
    assert (user / "summary.json").read_text() != "{}"
    # now it carries the marker: no --force needed, the thesis still survives
    assert run("run", "smoke", "--out", user, "--steps", 3) == 0
    assert (user / "thesis.tex").read_text() == "keep me" and (user / "trajectory.png").is_file()
    listed = json.loads((user / MARKER).read_text())["files"]
    assert "trajectory.png" in listed and "thesis.tex" not in listed
    # a symlink as --out is refused, and so is a missing parent's creation on an error exit
    (tmp_path / "ln").symlink_to(user)
    assert run("run", "smoke", "--out", tmp_path / "ln", "--steps", 3) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert run("run", "nope", "--out", tmp_path / "x" / "y") == 2
    assert not (tmp_path / "x").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ln", "mine"]


def test_a_failing_write_creates_no_parent(tmp_path, monkeypatch, capsys):
    import scc_opt.output.report as report

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report, "_write_csv", boom)
    out = tmp_path / "new" / "deeper" / "out"
    assert run("run", "smoke", "--out", out, "--no-figures", "--steps", 3) == 2
    assert "No space left" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_saved_runs_folder_is_owned_through_the_marker(tmp_path, capsys):
    out = tmp_path / "out"
    args = ("run", "smoke", "--out", out, "--no-figures", "--steps", 3, "--seeds", 1)
    assert run(*args) == 0
    marker = json.loads((out / ".scc-opt-results.json").read_text())
    assert "saved-runs" in marker["files"]
    assert len(list((out / "saved-runs" / "runs").glob("r*.json"))) == 4
    (out / "thesis.tex").write_text("mine")
    assert run(*args) == 0  # the tool's own saved runs are replaced, the user's file kept
    assert (out / "thesis.tex").read_text() == "mine"
    assert run("report", out, "--no-figures") == 0
    # a changed saved-runs folder is not the tool's any more: refused, even with --force
    (out / "saved-runs" / "notes.txt").write_text("also mine")
    capsys.readouterr()
    assert run(*args) == 2
    assert "saved-runs is not the tool's unchanged saved runs" in capsys.readouterr().err
    assert run(*args, "--force") == 2
    assert (out / "saved-runs" / "notes.txt").read_text() == "also mine"
