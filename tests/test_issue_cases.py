"""Every bad-input case of the reliability issue: one line on stderr, exit 2, nothing written.

Each case is run through the CLI in-process (``scc_opt.cli.main``); the output
folder is inside a not-yet-existing parent, which must not be created either.
"""

import errno
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from scc_opt import cli

ROOT = Path(__file__).resolve().parents[1]
LONG = "n" * 300
GREEDY = 'planners = ["greedy"]\nseeds = 1\nsteps = 3\n'


def _over(body: str) -> str:
    return GREEDY + "[scenario_overrides]\n" + body


# case -> (experiment file bytes or text, extra files {name: text}, regex on the message)
CASES = {
    # -- tracebacks before --------------------------------------------------------------
    "non-UTF-8 bytes": (b'planners = ["greedy"]\ndescription = "caf\xe9"\n', {}, "UTF-8 at line 2"),
    "scenario /dev/zero": (GREEDY + 'scenario = "/dev/zero"\n', {}, "character device"),
    "scenario NUL byte": (GREEDY + 'scenario = "a\\u0000b.toml"\n', {}, "NUL byte"),
    "scenario 300-char name": (GREEDY + f'scenario = "{LONG}.toml"\n', {}, "name too long"),
    "planner NUL byte": ('planners = ["gre\\u0000edy"]\n', {}, r"planners\[0\].*NUL"),
    "planner 300-char name": (f'planners = ["{LONG}"]\n', {}, r"planners\[0\].*too long"),
    "reference planner = [1]": (
        GREEDY + "[[reference]]\nplanner = [1]\n",
        {},
        r"field 'reference\[0\]\.planner'",
    ),
    "paired a = [1]": (
        GREEDY + '[[paired]]\na = [1]\nb = "greedy"\n',
        {},
        r"field 'paired\[0\]\.a'",
    ),
    "scenario base = [1]": (
        GREEDY + 'scenario = "s.toml"\n',
        {"s.toml": "base = [1]\n"},
        "field 'base'",
    ),
    "sigma_theta_deg = 1e308": (_over("sigma_theta_deg = 1e308\n"), {}, "'sigma_theta_deg'"),
    "bandwidth_hz = 1e308": (_over("bandwidth_hz = 1e308\n"), {}, "'bandwidth_hz'"),
    "sigma_theta_deg = 5e-324": (_over("sigma_theta_deg = 5e-324\n"), {}, "'sigma_theta_deg'"),
    "snr = 5e-324": (_over("snr = 5e-324\n"), {}, "'snr'"),
    "K = 2**63 - 1": (_over("K = 9223372036854775807\n"), {}, r"'K'.*<= 2\*\*16"),
    "K = 1e9": (_over("K = 1e9\n"), {}, r"'K'.*<= 2\*\*16"),
    "W0 entries 1e200": (_over("W0 = [1e200, 1e200, 1e200, 1e200]\n"), {}, "'W0'"),
    "Q = [1e-300] * 4": (_over("Q = [1e-300, 1e-300, 1e-300, 1e-300]\n"), {}, "'Q'.*underflow"),
    "max_iter = 2**63 - 1": (
        'planners = ["p.toml"]\n',
        {"p.toml": 'type = "efe"\nhorizon = 3\nmax_iter = 9223372036854775807\n'},
        "'max_iter'",
    ),
    "seeds = 10**9": ('planners = ["greedy"]\nseeds = 1000000000\n', {}, r"'seeds'.*10\*\*4"),
    "steps = 10**12": ('planners = ["greedy"]\nsteps = 1000000000000\n', {}, r"'steps'.*10\*\*6"),
    "sweep alpha = [1e308] (figures on)": (
        'planners = ["greedy"]\nseeds = 1\nsteps = 3\n[sweep]\nalpha = [1e-3, 1e308]\n',
        {},
        r"'sweep\.alpha'",
    ),
    # -- exit 2 but the promise was broken ----------------------------------------------
    "Q = [1e308, 1, 1, 1]": (_over("Q = [1e308, 1, 1, 1]\n"), {}, "field 'Q'"),
    # -- invalid input accepted before --------------------------------------------------
    "Q = [true] * 4": (_over("Q = [true, true, true, true]\n"), {}, "'Q'.*true/false"),
    "Q_goal nested true": (
        _over("Q_goal = [[1, 0, 0, 0], [0, true, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"),
        {},
        "'Q_goal'.*true/false",
    ),
    "alpha = 1e308": (_over("alpha = 1e308\n"), {}, "'alpha'"),
    "snr = 1e308": (_over("snr = 1e308\n"), {}, "'snr'"),
}


def _check_error_exit(capsys, tmp_path, argv, pattern, before):
    capsys.readouterr()
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2, captured
    assert len(err.splitlines()) == 1 and err.startswith("scc-opt: error: "), err
    assert "Traceback" not in err and "Warning" not in err
    assert re.search(pattern, err), err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing new
    return err


@pytest.mark.parametrize("case", sorted(CASES))
def test_issue_case(tmp_path, capsys, case):
    text, files, pattern = CASES[case]
    exp = tmp_path / "exp.toml"
    exp.write_bytes(text if isinstance(text, bytes) else text.encode())
    for name, body in files.items():
        (tmp_path / name).write_text(body)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    out = tmp_path / "new-parent" / "out"
    err = _check_error_exit(capsys, tmp_path, ["run", exp, "--out", out], pattern, before)
    assert str(exp) in err or any(name in err for name in files)


@pytest.mark.parametrize(
    "argv, pattern",
    [
        (["run", "a\0b"], "NUL byte"),
        (["run", LONG], "file name too long"),
        (["run", "smoke", "--out", "o\0ut"], "'--out'.*NUL"),
        (["run", "smoke", "--out", LONG], "'--out'.*too long"),
        (["run", "smoke", "--seeds", "1000000000"], r"'--seeds'.*10\*\*4"),
        (["run", "smoke", "--steps", "1000000000000"], r"'--steps'.*10\*\*6"),
        (["run", "smoke", "--workers", "100000"], "'--workers'"),
    ],
)
def test_bad_arguments(tmp_path, capsys, monkeypatch, argv, pattern):
    monkeypatch.chdir(tmp_path)
    _check_error_exit(capsys, tmp_path, argv, pattern, [])


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["runn"],
        ["run"],
        ["run", "smoke", "--seeds", "x"],
        ["run", "smoke", "--bogus"],
        ["bench", "--steps"],
        ["list", "extra"],
    ],
)
def test_argparse_errors_are_one_line(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    err = _check_error_exit(capsys, tmp_path, argv, "scc-opt", [])
    assert "usage:" not in err and "--help" in err


@pytest.mark.parametrize(
    "file_text, flag, value",
    [
        ('planners = ["greedy"]\nseeds = "many"\n', "--seeds", "1"),
        ('planners = ["greedy"]\nseeds = 1000000000\n', "--seeds", "1"),
        ('planners = ["greedy"]\nsteps = 0\n', "--steps", "3"),
        ('planners = ["greedy"]\nsteps = 1000000000000\n', "--steps", "3"),
        ('planners = ["greedy"]\nsteps = true\n', "--steps", "3"),
    ],
)
def test_file_sizes_are_validated_even_when_overridden(tmp_path, capsys, file_text, flag, value):
    exp = tmp_path / "e.toml"
    exp.write_text(file_text)
    field = flag.lstrip("-")
    argv = ["run", exp, flag, value, "--out", tmp_path / "o"]
    _check_error_exit(capsys, tmp_path, argv, f"e.toml: field '{field}'", [Path("e.toml")])


def test_unreadable_experiment(tmp_path, capsys, monkeypatch):
    exp = tmp_path / "e.toml"
    exp.write_text(GREEDY)
    real_open = os.open

    def deny(path, *a, **k):  # as a non-root user with mode 000
        if os.fspath(path) == str(exp):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", deny)
    argv = ["run", exp, "--out", tmp_path / "p" / "o"]
    _check_error_exit(capsys, tmp_path, argv, "permission denied", [Path("e.toml")])


@pytest.mark.parametrize(
    "body",
    ["[scenario_overrides]\nQ = [1e308, 1, 1, 1]\n", "[sweep]\nalpha = [1e308]\n"],
)
def test_no_numpy_warning_reaches_the_terminal(tmp_path, body):
    exp = tmp_path / "e.toml"
    exp.write_text(GREEDY + body)
    p = subprocess.run(
        [sys.executable, "-m", "scc_opt", "run", str(exp), "--out", str(tmp_path / "a" / "o")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "Warning" not in p.stderr and "Traceback" not in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["e.toml"]
