#!/usr/bin/env python3
"""Ctrl-C, as a terminal sends it, at random moments of ``scc-opt run --workers 2``.

Each trial starts ``scc-opt run EXPERIMENT --out DIR --workers 2 --no-figures`` in a process
group of its own, waits a random time, sends SIGINT to the whole group (the CLI and its
worker processes, as a terminal's Ctrl-C does), and checks:

- the exit code is 130 (or 0, if the run had already finished);
- stderr, less the progress and status lines, has one or two lines and no traceback;
- nothing is left beside the results folder but the documented work folder ``.DIR.work``
  (and, after exit 0, the results folder itself);
- ``--resume`` then completes to a ``summary.json`` identical to an uninterrupted run's
  (timings aside).

Usage::

    python scripts/ctrl_c_soak.py [--trials 20] [--experiment smoke] [--seed 0]

It exits 1 on the first trial that fails (printing why), 0 when all pass. It uses the
``scc-opt`` found beside the running Python (the environment's own installation).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TIMING = ("plan_time_ms", "solve_time_ms")  # differ from run to run; everything else must not


def scc_opt() -> str:
    exe = Path(sys.executable).with_name("scc-opt")
    return str(exe) if exe.exists() else "scc-opt"


def numbers(summary_path: Path) -> dict:
    doc = json.loads(summary_path.read_text())
    for row in doc["rows"]:
        for key in TIMING:
            row.pop(key, None)
    return doc


def run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def trial(
    i: int, exe: str, experiment: str, base: Path, reference: dict, delay: float
) -> tuple[int | None, str]:
    """One interrupted run and its resume: ``(exit code, "")`` when it passes, else
    ``(exit code, why it failed)``."""
    work = Path(tempfile.mkdtemp(prefix=f"trial{i}-", dir=base))
    cmd = [exe, "run", experiment, "--out", "out", "--workers", "2", "--no-figures"]
    p = subprocess.Popen(
        cmd, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    time.sleep(delay)
    try:
        os.killpg(p.pid, signal.SIGINT)
    except ProcessLookupError:
        pass  # already finished
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        return p.returncode, f"no exit within 120 s of SIGINT (delay {delay:.2f} s)"
    lines = [ln for ln in err.splitlines() if ln.strip() and not _status(ln)]
    if p.returncode not in (0, 130):
        return p.returncode, f"exit {p.returncode} (delay {delay:.2f} s): {err[-400:]}"
    if "Traceback" in err or "exitcode = _main" in err:
        return p.returncode, f"a traceback on stderr (delay {delay:.2f} s): {err[-400:]}"
    left = sorted(x.name for x in work.iterdir())
    if p.returncode == 130:
        if not 1 <= len(lines) <= 2:
            return p.returncode, f"{len(lines)} stderr lines after Ctrl-C, expected 1 or 2: {lines}"
        if left not in ([], [".out.work"]):
            return p.returncode, f"left behind after Ctrl-C: {left}"
    elif left != ["out"]:
        return p.returncode, f"left behind after a finished run: {left}"
    res = run([*cmd, "--resume", "--quiet"], work)
    if res.returncode != 0:
        return p.returncode, f"--resume exited {res.returncode}: {res.stderr[-400:]}"
    if numbers(work / "out" / "summary.json") != reference:
        return p.returncode, "the resumed summary differs from the uninterrupted run's"
    if sorted(x.name for x in work.iterdir()) != ["out"]:
        return p.returncode, f"left behind after --resume: {sorted(x.name for x in work.iterdir())}"
    shutil.rmtree(work)
    return p.returncode, ""


def _status(line: str) -> bool:
    """A progress or status line (``scc-opt: <name>: ...`` at the start, the progress bar)."""
    return " runs x " in line or " rows x " in line or "done" in line and "ETA" in line


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--experiment", default="smoke")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random delays")
    args = ap.parse_args(argv)
    exe = scc_opt()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="ctrl-c-soak-") as tmp:
        base = Path(tmp)
        ref_dir = base / "reference"
        ref_dir.mkdir()
        t0 = time.perf_counter()
        res = run([exe, "run", args.experiment, "--out", "out", "--no-figures", "--quiet"], ref_dir)
        if res.returncode != 0:
            print(f"the reference run failed: {res.stderr[-400:]}", file=sys.stderr)
            return 1
        full = time.perf_counter() - t0  # delays span start-up to the end of a whole run
        reference = numbers(ref_dir / "out" / "summary.json")
        codes: list[int | None] = []
        for i in range(args.trials):
            delay = rng.uniform(0.05, full)
            code, why = trial(i, exe, args.experiment, base, reference, delay)
            verdict = "ok" if not why else "FAILED"
            print(f"trial {i + 1:2d}: delay {delay:5.2f} s  exit {code}  {verdict}")
            codes.append(code)
            if why:
                print(f"  {why}", file=sys.stderr)
                return 1
    stopped = sum(c == 130 for c in codes)
    print(
        f"all {args.trials} trials passed, {stopped} of them stopped by Ctrl-C"
        f" (a whole run took {full:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
