#!/usr/bin/env python3
"""Check that a code change leaves every shipped experiment's numbers float-identical.

Run every experiment ``experiments/*.toml`` (top level only) through the ``scc-opt`` CLI at
a reduced size, once before and once after the change, then compare the two result sets:

    python scripts/check_numbers.py run OUTDIR [--scc-opt PATH] [--experiments-dir experiments]
    python scripts/check_numbers.py compare DIR_A DIR_B

``run`` writes ``OUTDIR/<experiment>/`` (``summary.json`` and the tool's other outputs) for
each experiment, with ``--workers 1 --no-figures --quiet`` and the seeds and steps of
``SIZES`` below (an experiment missing from ``SIZES`` runs at ``DEFAULT_SIZE``), and a record
of the sizes, times and exit codes in ``OUTDIR/check_numbers.json``. OUTDIR must be new or
empty. It exits 1 when an experiment fails.

``compare`` reads ``DIR_A/<experiment>/summary.json`` and ``DIR_B/<experiment>/summary.json``,
drops the fields that differ from one run to the next (``STRIPPED``: timings only), and
compares everything else exactly: every cost, k, status count, gap and node count float for
float (bit for bit; NaN equals NaN), and every key, length and type. It prints "identical" or
the first differing paths with both values for each experiment, and exits 1 on any difference
or an experiment present in one folder only, 0 when all are identical.

Run it from the repository root with the environment whose ``scc-opt`` is to be checked.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

# Seeds and steps per experiment (None: the file's own size). Chosen so that one `run` takes
# about 5 minutes on a busy 2-core machine (285 s and 320 s measured), under 20 s for each
# full-size one. ckm-zones reaches its blockage zone only after ~130 steps, so it keeps 180
# steps (all three SNR zones met) on 2 seeds; the other long ones keep 3 seeds (std and ci95).
SIZES: dict[str, tuple[int, int] | None] = {
    "smoke": None,  # 2 seeds x 30 steps
    "paper-table": None,  # 20 seeds x 628 steps
    "paper-as-written": None,  # 20 seeds x 628 steps
    "paper-alpha-sweep": None,  # 20 seeds x 628 steps
    "coupled-alpha-sweep": (3, 150),
    "horizon-comparison": (3, 100),
    "fleet-4": (3, 100),
    "fleet-scaling": (3, 40),
    "ckm-zones": (2, 180),
}
DEFAULT_SIZE = (3, 40)

# Fields of summary.json that legitimately differ between two runs of the same code: the
# wall-clock timings of each row. Everything else in summary.json is compared. (summary.json
# holds no dates, versions, code hashes or paths.)
STRIPPED = {"rows": ("plan_time_ms", "solve_time_ms")}

RECORD = "check_numbers.json"
MAX_SHOWN = 10  # differences printed per experiment


def experiments(folder: Path) -> list[Path]:
    """The shipped experiment files: ``folder/*.toml``, not its subfolders."""
    return sorted(p for p in folder.glob("*.toml") if p.is_file())


def run(args: argparse.Namespace) -> int:
    exe = shutil.which(args.scc_opt)
    if exe is None:
        sys.exit(f"check_numbers: no scc-opt executable at {args.scc_opt!r}")
    folder = Path(args.experiments_dir)
    files = experiments(folder)
    if not files:
        sys.exit(f"check_numbers: no experiments in {folder}/")
    out = Path(args.outdir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        sys.exit(f"check_numbers: {out} exists and is not an empty folder")
    out.mkdir(parents=True, exist_ok=True)
    missing = sorted(set(SIZES) - {p.stem for p in files})
    if missing:
        print(f"note: in SIZES but not in {folder}/: {', '.join(missing)}")
    print(f"scc-opt: {exe}")

    record = {"scc_opt": exe, "experiments": {}}
    failed = []
    t_all = time.monotonic()
    for path in files:
        name = path.stem
        size = SIZES.get(name, DEFAULT_SIZE)
        cmd = [exe, "run", str(path), "--out", str(out / name)]
        cmd += ["--workers", "1", "--no-figures", "--quiet"]
        if size is not None:
            cmd += ["--seeds", str(size[0]), "--steps", str(size[1])]
        label = "file's size" if size is None else f"{size[0]} seeds x {size[1]} steps"
        if name not in SIZES:
            label += " (default: not in SIZES)"
        t0 = time.monotonic()
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        seconds = time.monotonic() - t0
        ok = proc.returncode == 0 and (out / name / "summary.json").is_file()
        print(f"{name:24s} {label:32s} {seconds:7.1f} s  {'ok' if ok else 'FAILED'}", flush=True)
        if not ok:
            failed.append(name)
            print(proc.stderr.rstrip() or f"exit code {proc.returncode}, no summary.json")
        record["experiments"][name] = {
            "seeds_steps": None if size is None else list(size),
            "seconds": round(seconds, 1),
            "returncode": proc.returncode,
        }
    total = time.monotonic() - t_all
    record["seconds"] = round(total, 1)
    (out / RECORD).write_text(json.dumps(record, indent=2) + "\n")
    print(f"total {total:.1f} s; wrote {out}/")
    if failed:
        print(f"FAILED: {', '.join(failed)}")
        return 1
    return 0


def strip(summary: dict) -> dict:
    """``summary`` without the ``STRIPPED`` fields."""
    summary = dict(summary)
    for key, fields in STRIPPED.items():
        if isinstance(summary.get(key), list):
            summary[key] = [
                {k: v for k, v in item.items() if k not in fields}
                if isinstance(item, dict)
                else item
                for item in summary[key]
            ]
    return summary


_MISSING = object()


def same(a, b) -> bool:
    """Exact equality of two JSON scalars of the same type; floats bit for bit, NaN == NaN."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a.hex() == b.hex() or (math.isnan(a) and math.isnan(b))
    return a == b


def differences(a, b, path: str = "") -> list[tuple[str, object, object]]:
    """``(path, value in a, value in b)`` of every place where ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in [*a, *(k for k in b if k not in a)]:
            sub = f"{path}.{k}" if path else str(k)
            out += differences(a.get(k, _MISSING), b.get(k, _MISSING), sub)
        return out
    if isinstance(a, list) and isinstance(b, list):
        out = []
        if len(a) != len(b):
            out.append((f"{path} (length)", len(a), len(b)))
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            tag = f" <{x['planner']}>" if isinstance(x, dict) and "planner" in x else ""
            out += differences(x, y, f"{path}[{i}]{tag}")
        return out
    return [] if same(a, b) else [(path, a, b)]


def show(value) -> str:
    if value is _MISSING:
        return "(missing)"
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    if isinstance(value, dict | list) and len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def summaries(folder: Path) -> dict[str, Path]:
    return {p.parent.name: p for p in sorted(folder.glob("*/summary.json"))}


def load(path: Path):
    return json.loads(path.read_text())  # json reads NaN, Infinity as floats


def compare(args: argparse.Namespace) -> int:
    dir_a, dir_b = Path(args.dir_a), Path(args.dir_b)
    for d in (dir_a, dir_b):
        if not d.is_dir():
            sys.exit(f"check_numbers: {d} is not a folder")
    found_a, found_b = summaries(dir_a), summaries(dir_b)
    names = sorted(found_a.keys() | found_b.keys())
    if not names:
        sys.exit(f"check_numbers: no */summary.json in {dir_a} or {dir_b}")
    bad = []
    for name in names:
        if name not in found_a or name not in found_b:
            where = dir_a if name not in found_a else dir_b
            print(f"{name}: MISSING in {where}")
            bad.append(name)
            continue
        diffs = differences(strip(load(found_a[name])), strip(load(found_b[name])))
        if not diffs:
            print(f"{name}: identical")
            continue
        bad.append(name)
        print(f"{name}: {len(diffs)} difference(s)")
        for path, a, b in diffs[:MAX_SHOWN]:
            print(f"  {path}\n    A: {show(a)}\n    B: {show(b)}")
        if len(diffs) > MAX_SHOWN:
            print(f"  ... and {len(diffs) - MAX_SHOWN} more")
    if bad:
        print(f"DIFFERENT: {len(bad)} of {len(names)} experiments ({', '.join(bad)})")
        return 1
    print(f"all {len(names)} experiments identical")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Run the shipped experiments and compare their numbers across a change."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run every shipped experiment into OUTDIR/<name>/")
    p.add_argument("outdir", help="new or empty output folder")
    p.add_argument("--scc-opt", default="scc-opt", help="the scc-opt executable (default: PATH)")
    p.add_argument(
        "--experiments-dir",
        default="experiments",
        help="folder of the shipped experiment files (default: experiments)",
    )
    p.set_defaults(func=run)
    p = sub.add_parser("compare", help="compare two folders written by `run`")
    p.add_argument("dir_a")
    p.add_argument("dir_b")
    p.set_defaults(func=compare)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
