"""The documentation's links resolve, the design sections the code cites exist, and the
plugin example of docs/extending.md is the README's (which tests/test_plugins.py runs)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _strip_code_blocks(text: str) -> str:
    """``text`` without its fenced blocks (no headings live there)."""
    return re.sub(r"^```.*?^```[^\n]*$", "", text, flags=re.S | re.M)


def _strip_code(text: str) -> str:
    """``text`` without fenced blocks and inline code spans (no links live there)."""
    return re.sub(r"`[^`\n]*`", "", _strip_code_blocks(text))


def slug(heading: str) -> str:
    """The anchor a Markdown renderer (GitHub's rules) gives a heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    out, seen = set(), {}
    for h in re.findall(r"^#{1,6}\s+(.+?)\s*#*$", _strip_code_blocks(text), flags=re.M):
        s = slug(h)
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(text: str) -> list[str]:
    return re.findall(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", _strip_code(text))


def test_slug():
    assert slug("What `--out` replaces (and `--force`)") == "what---out-replaces-and---force"
    assert slug("Planner files (`planners/*.toml`)") == "planner-files-plannerstoml"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(doc):
    text = doc.read_text()
    bad = []
    for target in links(text):
        if re.match(r"[a-z][a-z0-9+.\-]*:", target):  # http:, https:, mailto: ...
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            bad.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text()):
            bad.append(f"{target} (no such heading)")
    assert not bad, f"{doc.name}: broken links: {bad}"


def _cited_sections() -> dict[str, set[str]]:
    """Every section title cited as ``design.md, "Title"`` (or ``design.md, sections "A" and
    "B"``, ``section "A" and section "B"``) in the package's source, with the files citing it."""
    cited: dict[str, set[str]] = {}
    quoted = r'"[^"]+"'
    pattern = re.compile(
        rf"design\.md,?\s+(?:sections?\s+)?"
        rf"({quoted}(?:(?:,\s*|,?\s+and\s+)(?:sections?\s+)?{quoted})*)"
    )
    for f in sorted((ROOT / "scc_opt").rglob("*.py")):
        lines = [re.sub(r"^\s*#:?\s?", "", ln) for ln in f.read_text().splitlines()]
        text = re.sub(r"\s+", " ", " ".join(lines))
        for m in pattern.finditer(text):
            for title in re.findall(r'"([^"]+)"', m.group(1)):
                cited.setdefault(title, set()).add(f.relative_to(ROOT).as_posix())
    return cited


#: short forms the code uses for a section -> the heading they mean
SHORT_CITATIONS = {"Statuses": "Statuses and fallback"}  # planning/control/solution.py


def test_design_sections_cited_by_the_code_exist():
    cited = _cited_sections()
    assert {"Fleet", "Backends", "The condensed QP"} <= set(cited)
    design = (ROOT / "docs" / "design.md").read_text()
    headings = set(re.findall(r"^#{1,6}\s+(.+?)\s*$", _strip_code_blocks(design), flags=re.M))
    missing = {
        t: sorted(fs)
        for t, fs in cited.items()
        if t not in headings and SHORT_CITATIONS.get(t) not in headings
    }
    assert not missing, f"sections cited by the code but not headings of design.md: {missing}"


def _holdk(path: Path) -> str:
    blocks = re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)
    (code,) = [b for b in blocks if "class HoldK" in b]
    return code


def test_extending_plugin_example_is_the_readmes():
    assert _holdk(ROOT / "docs" / "extending.md") == _holdk(ROOT / "README.md")
