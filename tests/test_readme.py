"""The README's Python example runs, its test command is the one .ci/run runs, it stays
short, and the paths of its Layout block exist."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_README_LINES = 300


def test_readme_python_example_runs(capsys):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    exec(compile(blocks[0], "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and "optimal" in out[1]
    snr = [float(v) for v in out[2].strip("[] ").split()]
    assert len(snr) == 5 and all(v > 0 for v in snr)


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    cmd = 'pip install -e ".[test]" && python -m pytest -q'
    assert cmd in readme and cmd in ci


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES})"


#: the first token of a Layout line: a path relative to the repository root, a folder with "/"
_PATH = re.compile(r"[A-Za-z0-9_.][A-Za-z0-9_.\-]*(/[A-Za-z0-9_.][A-Za-z0-9_.\-]*)*/?")


def layout_paths(readme: str) -> list[str]:
    """The paths of the first fenced block under the README's "## Layout" heading: the first
    token of every non-blank line (each line must start with one)."""
    m = re.search(r"^## Layout\n(.*?)(?=^## |\Z)", readme, flags=re.S | re.M)
    assert m, 'README has no "## Layout" section'
    block = re.search(r"^```[^\n]*\n(.*?)^```", m.group(1), flags=re.S | re.M)
    assert block, "the Layout section has no fenced block"
    paths = []
    for line in block.group(1).splitlines():
        if not line.strip():
            continue
        token = line.split()[0]
        assert _PATH.fullmatch(token) and ("/" in token or "." in token), (
            f"Layout line does not start with a path: {line!r}"
        )
        paths.append(token)
    return paths


def test_layout_parser():
    text = "## Layout\n\ntext\n\n```\na/b.py   x y\nc/   folder\n\n```\n\n## Next\n```\nz\n```\n"
    assert layout_paths(text) == ["a/b.py", "c/"]


def test_layout_paths_exist():
    # Paths of the package layout after the restructure; they exist once it has landed.
    paths = layout_paths((ROOT / "README.md").read_text())
    assert len(paths) >= 10
    missing = []
    for p in paths:
        target = ROOT / p
        ok = target.is_dir() if p.endswith("/") else target.is_file()
        if not ok:
            missing.append(p)
    assert not missing, f"the README's Layout names paths that do not exist: {missing}"
