"""Property-based tests: hostile config files and --out targets through the CLI, in-process.

- Random mutations of the shipped experiment, planner and scenario TOMLs (values
  replaced by nasty ones, keys removed or added, bytes flipped or cut): the exit
  code is 0 or 2; on 2, stderr is one line ``scc-opt: error: ...`` and nothing
  is written. Valid mutants run at a tiny size (``--seeds 1 --steps 3
  --no-figures``).
- Random ``--out`` targets in a folder holding user files, symlinks, results
  folders and forged markers: no file the tool did not create is ever removed
  or changed (except, with ``--force``, a file with one of the tool's output
  names directly inside the target).

Example counts: ``ci`` profile (default, derandomized) 130 + 100 + 100 configs
and 40 targets; ``HYPOTHESIS_PROFILE=dev`` runs ten times as many, randomized.
"""

import hashlib
import json
import math
import os
import tempfile
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scc_opt import cli
from scc_opt.core.files import MARKER, OUTPUT_NAMES, SAVED_RUNS

ROOT = Path(__file__).resolve().parents[1]
SCALE = 10 if os.environ.get("HYPOTHESIS_PROFILE") == "dev" else 1
EXPERIMENTS = sorted((ROOT / "experiments").glob("*.toml"))
PLANNERS = sorted((ROOT / "planners").glob("*.toml"))
SCENARIO = {
    "base": "paper",
    "alpha": 1e-3,
    "beta": 1.0,
    "snr": 10.0,
    "K": 64,
    "bandwidth_hz": 2e8,
    "sigma_theta_deg": 5.0,
    "dt": 0.1,
    "steps": 100,
    "rho_offset": 100.0,
    "omega_des": 0.1,
    "x0": [100.0, 0.0, 5.0, 0.1],
    "Q": [1e-2, 1e-3, 1e-2, 1e-3],
    "W0": [[1e-2, 0, 0, 0], [0, 1e-3, 0, 0], [0, 0, 1e-2, 0], [0, 0, 0, 1e-3]],
    "Q_goal": [10.0, 1.0, 0.1, 0.1],
    "R_goal": [0.01, 0.01],
}
TINY = ["--seeds", "1", "--steps", "3", "--no-figures"]

# -- a TOML writer (every value inline, so any structure can be written back) ---------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in doc.items())


# -- nasty values and mutations -----------------------------------------------------------------

NASTY_SCALARS = st.one_of(
    st.sampled_from(
        [0, 1, 2, 3, -1, 64, 65, 500, 501, 2**31, 2**63 - 1, -(2**63), 10**9, 10**12]
        + [0.0, -0.0, 0.5, 1e-3, 1e308, -1e308, 5e-324, 1e-300, 1e200, 1e50, 1e-50]
        + [math.nan, math.inf, -math.inf, True, False]
        + ["", "nan", "inf", "/dev/zero", "a\0b", "x" * 300, "paper", "greedy", "../..", "\n"]
    ),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
NASTY = st.recursive(
    NASTY_SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.dictionaries(st.sampled_from(["a", "b", "planner", "alpha"]), inner, max_size=3),
    ),
    max_leaves=8,
)
KEYS = st.sampled_from(
    sorted(SCENARIO)
    + ["name", "description", "scenario", "seeds", "seed_start", "planners", "sweep"]
    + ["scenario_overrides", "reference", "paired", "type", "horizon", "max_iter", "k"]
    + ["backend", "sensing", "integer", "budget", "k_min", "k_max", "node_limit", "bogus"]
)


def _paths(doc, prefix=()):
    """Every (path, value) inside a parsed document."""
    for k, v in doc.items() if isinstance(doc, dict) else enumerate(doc):
        yield (*prefix, k), v
        if isinstance(v, dict | list):
            yield from _paths(v, (*prefix, k))


@st.composite
def mutated(draw, doc: dict) -> bytes:
    doc = json.loads(json.dumps(doc))  # a deep copy (the shipped files hold no NaN)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        op = draw(st.sampled_from(["replace", "replace", "delete", "add", "keep"]))
        if op in ("replace", "delete") and paths:
            path, _ = draw(st.sampled_from(paths))
            parent = doc
            for p in path[:-1]:
                parent = parent[p]
            if op == "replace":
                parent[path[-1]] = draw(NASTY)
            else:
                del parent[path[-1]]
        elif op == "add":
            doc[draw(KEYS)] = draw(NASTY)
    data = to_toml(doc).encode("utf-8", "surrogatepass")
    if draw(st.integers(0, 9)) == 0:  # byte-level damage: cut, insert, flip
        i = draw(st.integers(0, len(data)))
        how = draw(st.sampled_from(["cut", "insert", "flip"]))
        if how == "cut":
            data = data[:i]
        elif how == "insert":
            data = data[:i] + draw(st.binary(min_size=1, max_size=4)) + data[i:]
        elif data:
            j = min(i, len(data) - 1)
            data = data[:j] + bytes([data[j] ^ 0xFF]) + data[j + 1 :]
    return data


def _listing(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _run_cli(capsys, argv):
    capsys.readouterr()
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _check_exit(code, err, before, root, out):
    assert code in (0, 2), err
    lines = err.strip().splitlines()
    if code == 2:
        assert lines and lines[-1].startswith("scc-opt: error: "), err
        # one line; a run stopped by a non-finite value follows the start line
        assert len(lines) == 1 or (len(lines) == 2 and " rows x " in lines[0]), err
        assert _listing(root) == before, "an error exit wrote something"
    else:
        assert (out / "summary.json").is_file() and (out / MARKER).is_file()


def _fuzz(capsys, files: dict[str, bytes]):
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        for name, data in files.items():
            (root / name).write_bytes(data)
        before = _listing(root)
        out = root / "parent" / "out"
        code, err = _run_cli(capsys, ["run", root / "exp.toml", "--out", out, *TINY])
        _check_exit(code, err, before, root, out)


@settings(max_examples=130 * SCALE)
@given(data=st.data())
def test_mutated_experiment_files(capsys, data):
    src = data.draw(st.sampled_from(EXPERIMENTS))
    text = data.draw(mutated(tomllib.loads(src.read_text())))
    _fuzz(capsys, {"exp.toml": text})


@settings(max_examples=100 * SCALE)
@given(data=st.data())
def test_mutated_planner_files(capsys, data):
    src = data.draw(st.sampled_from(PLANNERS))
    text = data.draw(mutated(tomllib.loads(src.read_text())))
    exp = b'planners = ["p.toml"]\nseeds = 1\nsteps = 3\n'
    _fuzz(capsys, {"exp.toml": exp, "p.toml": text})


@settings(max_examples=100 * SCALE)
@given(data=st.data())
def test_mutated_scenario_files(capsys, data):
    keys = data.draw(st.sets(st.sampled_from(sorted(SCENARIO)), min_size=1))
    text = data.draw(mutated({k: SCENARIO[k] for k in sorted(keys)}))
    planners = data.draw(st.sampled_from(['["aif-one-step"]', '["greedy", "efe-n5"]']))
    exp = f'scenario = "s.toml"\nplanners = {planners}\n'.encode()
    _fuzz(capsys, {"exp.toml": exp, "s.toml": text})


# -- --out targets ------------------------------------------------------------------------------


def _populate(root: Path) -> None:
    """User files, symlinks, an old results folder, a forged marker, a real results folder."""
    (root / "thesis.tex").write_text("my thesis")
    (root / "user").mkdir()
    (root / "user" / "notes.txt").write_text("notes")
    (root / "user" / "report.md").write_text("my own report")
    (root / "old").mkdir()  # a results folder of an older version: no marker
    (root / "old" / "summary.json").write_text("{}")
    (root / "old" / "thesis.tex").write_text("thesis next to results")
    (root / "forged").mkdir()
    (root / "forged" / "runs.csv").write_text("user data")
    (root / "forged" / MARKER).write_text(
        json.dumps({"tool": "scc-opt", "files": {"runs.csv": ["0" * 64], "notes.txt": []}})
    )
    (root / "link-dir").symlink_to(root / "user")
    (root / "link-file").symlink_to(root / "thesis.tex")
    (root / "dangling").symlink_to(root / "nowhere")
    (root / "empty").mkdir()


def _owned(folder: Path) -> set[str]:
    """Names in ``folder`` that its marker lists with their current content (the oracle)."""
    try:
        doc = json.loads((folder / MARKER).read_text())
        files = doc["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    owned = set()
    for name, hashes in files.items() if isinstance(files, dict) else ():
        p = folder / name
        if name in OUTPUT_NAMES and p.is_file() and not p.is_symlink():
            if hashlib.sha256(p.read_bytes()).hexdigest() in hashes:
                owned.add(name)
        elif name == SAVED_RUNS and p.is_dir() and not p.is_symlink():
            if _tree_digest(p) in hashes:
                owned.add(name)
    return owned


def _tree_digest(folder: Path) -> str:
    """The documented tree hash of the saved-runs folder: SHA-256 over its files' sorted
    ``relative/path NUL sha256 NL`` lines."""
    lines = sorted(
        f"{f.relative_to(folder).as_posix()}\0{hashlib.sha256(f.read_bytes()).hexdigest()}\n"
        for f in folder.rglob("*")
        if f.is_file()
    )
    return hashlib.sha256("".join(lines).encode()).hexdigest()


def _valid_marker(folder: Path) -> bool:
    try:
        return json.loads((folder / MARKER).read_text()).get("tool") == "scc-opt"
    except (OSError, ValueError, AttributeError):
        return False


TARGETS = st.sampled_from(
    [
        "res",
        "a/b/res",
        "user",
        "user/",
        "user/sub",
        "old",
        "forged",
        "link-dir",
        "link-dir/",
        "link-file",
        "dangling",
        "dangling/x",
        "thesis.tex",
        "thesis.tex/x",
        "empty",
        ".",
        "..",
        "res",  # twice: the second run meets a results folder
        None,  # the default, results/<name>
    ]
)


@settings(max_examples=40 * SCALE)
@given(targets=st.lists(st.tuples(TARGETS, st.booleans()), min_size=1, max_size=3))
def test_random_out_targets_never_destroy_a_users_file(capsys, targets):
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as d:
        root = Path(d) / "work"
        root.mkdir()
        _populate(root)
        os.chdir(root)
        try:
            for target, force in targets:
                before = _listing(root)
                argv = ["run", "smoke", "--seeds", "1", "--steps", "2", "--no-figures"]
                if target is not None:
                    argv += ["--out", target]
                if force:
                    argv.append("--force")
                out = root / (target or "results/smoke")
                real = out.resolve() if not out.is_symlink() else None
                is_dir = real is not None and real.is_dir()
                owned = _owned(real) if is_dir else set()
                marked = is_dir and _valid_marker(real)
                code, err = _run_cli(capsys, argv)
                assert code in (0, 2), err
                after = _listing(root)
                if code == 2:
                    assert len(err.strip().splitlines()) == 1, err
                    assert after == before
                    continue
                for rel, digest in before.items():
                    p = root / rel
                    inside = real is not None and p.parent == real and not (root / rel).is_dir()
                    replaceable = inside and (
                        p.name in owned or (force and p.name in (*OUTPUT_NAMES, MARKER))
                    )
                    if real is not None and SAVED_RUNS in owned and real / SAVED_RUNS in p.parents:
                        continue  # inside the tool's own, unchanged saved runs: replaceable
                    if p.name == MARKER and inside and (force or marked):
                        replaceable = True  # the tool's own marker (or any, with --force)
                    if not replaceable:
                        assert after.get(rel) == digest, f"{rel} was changed or removed"
                    elif p.name not in owned and p.name != MARKER:
                        assert rel in after, f"{rel} (not the tool's) was removed"
                assert not any(".tmp-" in r or ".old-" in r for r in after)
        finally:
            os.chdir(cwd)


def test_the_generators_make_valid_and_invalid_configs(capsys):
    """The fuzzers reach both outcomes (else they would test nothing)."""
    codes = set()
    # two files that name no file of their own (copied alone to a temporary folder)
    alone = [p for p in EXPERIMENTS if p.stem in ("coupled-alpha-sweep", "paper-table")]
    assert len(alone) == 2
    for src in alone:
        for text in (src.read_bytes(), b"planners = 5\n"):
            with tempfile.TemporaryDirectory() as d:
                (Path(d) / "exp.toml").write_bytes(text)
                argv = ["run", Path(d) / "exp.toml", "--out", Path(d) / "o", *TINY]
                code, _ = _run_cli(capsys, argv)
                codes.add(code)
    assert codes == {0, 2}


@pytest.mark.parametrize("value", [math.nan, -math.inf, 1e308, "x", [1, [2]], {"a": True}])
def test_toml_writer_round_trips(value):
    assert json.dumps(tomllib.loads(to_toml({"k": value}))) == json.dumps({"k": value})
