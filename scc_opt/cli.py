"""The ``scc-opt`` command line.

Commands
--------
``scc-opt run EXPERIMENT [--out DIR] [--force] [--seeds N] [--steps S] [--workers W] ...``
    Run an experiment TOML (a path or a name in ``experiments/``) and write
    ``summary.json``, ``runs.csv``, ``report.md``, figures and the saved runs into
    ``DIR`` (default ``results/<experiment>``), with the marker file
    ``.scc-opt-results.json`` listing them. An existing ``DIR`` is written
    into only if it is empty or carries that marker, and then only the files
    the marker lists are replaced; ``--force`` also writes into a non-empty
    folder without it (overwriting only files with the tool's output names). A
    symlink as ``DIR`` is refused.
    ``--executor dask [--scheduler ADDRESS]`` runs on Dask; ``--resume`` computes only
    the runs an interrupted run did not save; ``--quiet`` shows no progress.
``scc-opt report RESULTS_DIR``
    Rebuild ``report.md`` and the figures from the runs saved in ``RESULTS_DIR``.
``scc-opt list``
    The planners and experiments names resolve to, and where each comes from.
``scc-opt map sionna --scene S --bs X Y Z --altitude H --out MAP.toml [...]``
    Ray-trace a channel map with Sionna RT (the ``rt`` extra) and write it as a CKM.
``scc-opt map show MAP.toml [--results DIR] [--out PNG]``
    Draw a map with the paper's circle and, optionally, a results folder's trajectories.
``scc-opt bench [--planners P ...] [--steps S] [--repeat R] [--scenario S] [--load N] ...``
    Per-step plan latency of planners on the paper scenario (or ``--scenario``), beside
    ``--load`` busy processes; also ``[--out F] [--compare]``.

Bad input, including a bad command line, prints one line
``scc-opt: error: <file>: field '<f>': <what>`` and exits with code 2, and
nothing is written; Ctrl-C at any moment exits with 130 and leaves no partial
output.
"""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import time
import warnings
from pathlib import Path

from .core.errors import ConfigError

__all__ = ["main", "build_parser"]


class UsageError(Exception):
    """A bad command line (raised by the parser instead of printing usage)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (exit 2) instead of a usage block."""

    def error(self, message: str):
        raise UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


# Every command below (_cmd_run, _cmd_report, _print_list, _cmd_bench) imports the layers it
# needs inside its own body, deliberately: the CLI starts (--help, a usage error, Ctrl-C
# handling) without importing numpy, scipy or cvxpy; so does _dispatch, which imports numpy
# once the arguments are parsed.
def _cmd_run(args) -> int:
    from .core.files import RESULTS_DIR, check_output_dir
    from .core.validation import MAX_SEEDS, MAX_STEPS, MAX_WORKERS, as_int, as_path
    from .output.report import write_outputs
    from .runner.experiment import load_experiment
    from .runner.session import RunSession  # executors, saved runs, --resume, progress
    from .runner.summary import summarize

    for opt, value, limit in (
        ("--seeds", args.seeds, MAX_SEEDS),
        ("--steps", args.steps, MAX_STEPS),
    ):
        if value is not None:
            as_int(opt, value, minimum=1, maximum=limit)
    workers = as_int("--workers", args.workers, minimum=1, maximum=MAX_WORKERS)
    out = None
    if args.out is not None:  # checked before the (slow) loading
        out = check_output_dir(as_path("--out", args.out), force=args.force)
    exp = load_experiment(args.experiment, seeds=args.seeds, steps=args.steps)
    if out is None:
        out = check_output_dir(RESULTS_DIR / exp.name, force=args.force)
    session = RunSession.open(
        exp,
        out,
        executor=args.executor,
        workers=workers,
        scheduler=args.scheduler,
        resume=args.resume,
        quiet=args.quiet,
        experiment_arg=args.experiment,
        seeds=args.seeds,
        steps=args.steps,
        resume_command=_resume_command(args, out),
    )
    n_runs = len(exp.rows) * len(exp.seeds)
    if not args.quiet:
        print(
            f"scc-opt: {exp.name}: {len(exp.rows)} rows x {len(exp.seeds)} seeds = {n_runs} runs"
            f" of {exp.steps} steps, {session.describe()}",
            file=sys.stderr,
        )
    t0 = time.perf_counter()
    results = session.run()
    summary = summarize(exp, results)
    try:
        write_outputs(
            out,
            exp,
            summary,
            results,
            figures=not args.no_figures,
            force=args.force,
            extra=session.save_into,
        )
    except OSError as exc:
        session.abandon()
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}", field="--out") from None
    except ConfigError:
        session.abandon()
        raise
    except KeyboardInterrupt:
        session.tell_kept()  # every run is saved: --resume only writes the results
        raise
    session.finish()
    if not args.quiet:
        print(f"scc-opt: wrote {out}/ in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    _print_table(summary)
    return 0


def _resume_command(args, out: Path) -> str:
    """The ``scc-opt run`` command of ``args`` into ``out``, with ``--resume``."""
    words = ["scc-opt", "run", args.experiment, "--out", str(out)]
    for opt, value in (
        ("--seeds", args.seeds),
        ("--steps", args.steps),
        ("--workers", args.workers if args.workers != 1 else None),
        ("--executor", args.executor),
        ("--scheduler", args.scheduler),
    ):
        if value is not None:
            words += [opt, str(value)]
    for flag, given in (
        ("--force", args.force),
        ("--no-figures", args.no_figures),
        ("--quiet", args.quiet),
    ):
        if given:
            words.append(flag)
    return shlex.join([*words, "--resume"])


def _cmd_report(args) -> int:
    from .output.report import rebuild_report

    out = rebuild_report(args.results_dir, figures=not args.no_figures)
    print(f"scc-opt: rebuilt {out}/report.md from the saved runs", file=sys.stderr)
    return 0


def _check_range(opt: str, value: float, lo: float, hi: float) -> float:
    """``value`` if finite and within ``[lo, hi]``, else a one-line error naming ``opt``."""
    import math

    if not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"expected a number in [{lo:g}, {hi:g}], got {value!r}", field=opt)
    return float(value)


def _cmd_map_sionna(args) -> int:
    from .core.files import check_output_file, owned_by_marker, write_owned_file
    from .model import raytrace
    from .model.channel import map_toml

    bs = [_check_range("--bs", v, -1e6, 1e6) for v in args.bs]
    alt = _check_range("--altitude", args.altitude, -1e4, 1e5)
    freq = _check_range("--frequency", args.frequency, 1e6, 1e12)
    size = _check_range("--size", args.size, 1.0, 1e5)
    cell = _check_range("--cell", args.cell, 1e-2, size)
    cells = round(size / cell)
    if not 2 <= cells <= 1000 or abs(cells * cell - size) > 1e-6 * size:
        raise ConfigError(
            f"expected --size a multiple of --cell with 2 to 1000 cells per axis, got"
            f" {size:g} / {cell:g}",
            field="--cell",
        )
    samples = int(_check_range("--samples", args.samples, 1e3, 1e10))
    depth = int(_check_range("--max-depth", args.max_depth, 0, 20))
    seed = int(_check_range("--seed", args.seed, 0, 2**31 - 1))
    lo, hi = (_check_range("--clip", v, -100.0, 100.0) for v in args.clip)
    if lo >= hi:
        raise ConfigError(f"expected LO < HI, got {lo:g} {hi:g}", field="--clip")
    owned = owned_by_marker(f"# {raytrace.MAP_FILE_MARK}".encode(), at_start=True)
    out = check_output_file(args.out, "--out", owned, "scc-opt map sionna")  # before the work
    t0 = time.perf_counter()
    rm = raytrace.compute_radio_map(
        args.scene,
        bs=bs,
        altitude=alt,
        frequency=freq,
        size=size,
        cell=cell,
        samples=samples,
        max_depth=depth,
        antenna=args.antenna,
        diffraction=not args.no_diffraction,
        seed=seed,
    )
    elapsed = time.perf_counter() - t0
    command = shlex.join(["scc-opt", *args.argv])
    prov = {
        "generator": "scc-opt map sionna",
        "command": command,
        "scene": args.scene,
        "sionna_rt_version": raytrace.sionna_version(),
        "samples_per_tx": samples,
        "max_depth": depth,
        "diffraction": not args.no_diffraction,
        "antenna": args.antenna,
        "seed": seed,
        "size_m": size,
    }
    res = raytrace.from_sionna(
        rm, bs=bs, altitude=alt, frequency=freq, echo=args.echo, clip_db=(lo, hi), provenance=prov
    )
    desc = args.description or (
        f"{args.scene}: Sionna RT map, BS at ({bs[0]:g}, {bs[1]:g}, {bs[2]:g}) m, UAV plane at"
        f" {alt:g} m, {freq / 1e9:g} GHz, {args.echo} echo"
    )
    comments = (
        f"{raytrace.MAP_FILE_MARK}: {command}",
        "SNR offset in dB relative to free space at the same 3-D distance (echo factor"
        f" {2 if args.echo == 'two-way' else 1}), base station at the origin; clipped to"
        f" [{lo:g}, {hi:g}] dB.",
    )
    text = map_toml(res.map, desc, comments=comments, provenance=res.provenance)
    write_owned_file(
        out, text.encode("utf-8"), field="--out", owned=owned, writer="scc-opt map sionna"
    )
    print(f"scc-opt: wrote {out} ({res.summary()}; ray tracing {elapsed:.1f} s)", file=sys.stderr)
    return 0


def _cmd_map_show(args) -> int:
    from .core.files import check_output_file, owned_by_marker, write_owned_file
    from .model.channel import load_channel_map
    from .output.figures import MAP_PICTURE_MARK, map_picture

    radius = _check_range("--radius", args.radius, 0.0, 1e6)
    out = Path(args.out) if args.out else Path(args.file).with_suffix(".png")
    owned = owned_by_marker(b"Software\x00" + MAP_PICTURE_MARK.encode())  # the PNG text
    out = check_output_file(out, "--out", owned, "scc-opt map show")
    m = load_channel_map(args.file)
    trajectories = []
    if args.results is not None:
        from .output.report import load_saved

        exp, results = load_saved(args.results)
        seen = set()
        for r in results:  # the first seed's trajectory of each row, up to 8 rows
            if "trace" in r and r["row"] not in seen and len(seen) < 8:
                seen.add(r["row"])
                trajectories.append((exp.rows[r["row"]].label, r["trace"]["x"]))
    png = map_picture(m, radius=radius, trajectories=trajectories, title=Path(args.file).name)
    write_owned_file(out, png, field="--out", owned=owned, writer="scc-opt map show")
    print(f"scc-opt: wrote {out}", file=sys.stderr)
    return 0


def _print_table(summary: dict) -> None:
    print(
        f"{'planner':<22} {'params':<24} {'control':>11} {'sensing':>11} {'total':>11}"
        f" {'mean k':>7} {'plan ms':>8}"
    )
    for r in summary["rows"]:
        p = ",".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in r["params"].items()
        )
        print(
            f"{r['planner']:<22} {p:<24} {r['control_cost']['mean']:>11.4g}"
            f" {r['sensing_cost']['mean']:>11.4g} {r['total_cost']['mean']:>11.4g}"
            f" {r['mean_subcarriers']:>7.2f} {r['plan_time_ms']['median']:>8.3f}"
        )


def _print_list(stream=None) -> None:
    """Print the planners and experiments that names resolve to, and where from."""
    from .core.resources import KINDS, list_configs, search_dirs
    from .core.tomlio import read_toml
    from .model import SCENARIO_NAMES, shipped_scenario_names
    from .planning import planner_types
    from .planning.registry import entry_point_types

    out = stream if stream is not None else sys.stdout
    for kind in KINDS:
        dirs = ", ".join(
            f"{origin} = {folder}" for folder, origin in search_dirs(kind) if folder.is_dir()
        )
        print(f"{kind}: ({dirs or 'none found'})", file=out)
        for e in list_configs(kind):
            try:
                data = read_toml(e.path)
                desc = data.get("description", "")
                tag = f"[{data['type']}] " if kind == "planners" and "type" in data else ""
            except ConfigError as exc:
                tag, desc = "", f"(invalid: {exc})"
            where = e.origin + (" (shadows installed)" if e.shadows else "")
            print(f"  {e.name:<28} {where:<14} {tag}{desc}", file=out)
    names = [*SCENARIO_NAMES, *shipped_scenario_names()]
    print(f"scenarios (built in, then experiments/scenarios): {', '.join(names)}", file=out)
    print(f"planner types: {', '.join(planner_types())}", file=out)
    plugins = entry_point_types()
    if plugins:
        listed = ", ".join(f"{name} ({value})" for name, value in plugins)
        print(f"plugin planner types (entry points 'scc_opt.planners'): {listed}", file=out)


def _cmd_list(args) -> int:

    _print_list()
    return 0


def _cmd_bench(args) -> int:
    from .bench.planners import run_bench, run_compare

    if args.load is not None and (args.fleet is not None or args.compare):
        raise ConfigError("not with --fleet or --compare", field="--load")
    if args.fleet is not None:
        from .bench.fleet import run_fleet_bench

        return run_fleet_bench(
            args.fleet,
            planners=args.planners,
            sizes=args.uavs,
            steps=50 if args.steps is None else args.steps,
            repeat=args.repeat,
            out=args.out,
            alpha=args.alpha,
        )
    if args.uavs is not None:
        raise ConfigError("only with --fleet", field="--uavs")
    if args.alpha is not None:
        raise ConfigError("only with --fleet", field="--alpha")
    steps = 200 if args.steps is None else args.steps
    if args.compare:
        return run_compare(planners=args.planners, steps=steps, out=args.out)
    return run_bench(
        planners=args.planners,
        steps=steps,
        repeat=args.repeat,
        out=args.out,
        scenario=args.scenario,
        load=0 if args.load is None else args.load,
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``scc-opt`` (its errors raise :class:`UsageError`)."""
    p = _Parser(prog="scc-opt", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run an experiment")
    r.add_argument("experiment", help="experiment TOML path or shipped name")
    r.add_argument(
        "--out",
        help="output folder (default results/<experiment>); an existing folder is written"
        " into only if it is empty or a results folder of this tool (it carries"
        " .scc-opt-results.json), and then only the files listed there are replaced;"
        " a symlink is refused",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="also write into a non-empty --out folder that is not a results folder of this"
        " tool, overwriting only files with the tool's output names (summary.json, runs.csv,"
        " report.md, the figures, the marker); nothing else is touched",
    )
    r.add_argument("--seeds", type=int, help="number of seeds (overrides the file)")
    r.add_argument("--steps", type=int, help="steps per run (overrides the file)")
    r.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument(
        "--executor", choices=("local", "dask"), help="local process pool (default) or dask"
    )
    r.add_argument("--scheduler", help="address of a running Dask scheduler (implies dask)")
    r.add_argument("--resume", action="store_true", help="compute only the runs not saved yet")
    r.add_argument("--quiet", action="store_true", help="no progress or status on stderr")
    r.set_defaults(func=_cmd_run)
    rep = sub.add_parser("report", help="rebuild report.md and figures from saved runs")
    rep.add_argument("results_dir", help="a results folder written by 'scc-opt run'")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    rep.set_defaults(func=_cmd_report)
    ls = sub.add_parser("list", help="list shipped planners and experiments")
    ls.set_defaults(func=_cmd_list)
    mp = sub.add_parser("map", help="channel maps: ray-trace one (Sionna RT), draw one")
    msub = mp.add_subparsers(dest="map_command", required=True)
    ms = msub.add_parser(
        "sionna",
        help="ray-trace a channel map with Sionna RT (the 'rt' extra) and write it as a CKM",
    )
    ms.add_argument(
        "--scene",
        required=True,
        help="a Sionna RT scene (munich, etoile, florence, san_francisco,"
        " simple_street_canyon, ...) or a Mitsuba XML scene file",
    )
    ms.add_argument(
        "--bs",
        type=float,
        nargs=3,
        required=True,
        metavar=("X", "Y", "Z"),
        help="base station position in the scene (m); it becomes the map's origin",
    )
    ms.add_argument("--altitude", type=float, required=True, help="the UAV plane's height (m)")
    ms.add_argument("--frequency", type=float, default=3.5e9, help="carrier in Hz (3.5e9)")
    ms.add_argument("--size", type=float, default=500.0, help="map side in m (500)")
    ms.add_argument("--cell", type=float, default=10.0, help="cell side in m (10)")
    ms.add_argument("--samples", type=float, default=4e6, help="rays per transmitter (4e6)")
    ms.add_argument("--max-depth", type=int, default=4, help="interactions per path (4)")
    ms.add_argument("--no-diffraction", action="store_true", help="no edge diffraction")
    ms.add_argument(
        "--antenna",
        default="iso",
        choices=("iso", "dipole", "hw_dipole", "tr38901"),
        help="base-station pattern (default iso; the UAV side is isotropic)",
    )
    ms.add_argument(
        "--echo",
        default="two-way",
        choices=("two-way", "one-way"),
        help="echo factor: the echo's dB offset is twice the one-way offset (two-way,"
        " monostatic sensing; default) or equal to it",
    )
    ms.add_argument(
        "--clip",
        type=float,
        nargs=2,
        default=(-60.0, 20.0),
        metavar=("LO", "HI"),
        help="limits of the written offset in dB (default -60 20); unreached cells get LO",
    )
    ms.add_argument("--seed", type=int, default=42, help="the ray tracer's seed (42)")
    ms.add_argument("--description", help="the map's description (default: from the options)")
    ms.add_argument(
        "--out",
        required=True,
        help="the map TOML to write; an existing file is replaced only if this command wrote it",
    )
    ms.set_defaults(func=_cmd_map_sionna)
    mshow = msub.add_parser("show", help="draw a map (PNG) with the circle and trajectories")
    mshow.add_argument("file", help="a channel map TOML")
    mshow.add_argument("--results", help="a results folder: draw its flown trajectories")
    mshow.add_argument("--radius", type=float, default=100.0, help="the circle's radius (100 m)")
    mshow.add_argument(
        "--out",
        help="the PNG (default FILE with .png); an existing file is replaced only if this"
        " command wrote it",
    )
    mshow.set_defaults(func=_cmd_map_show)
    b = sub.add_parser("bench", help="per-step plan latency of planners")
    b.add_argument("--planners", nargs="*", help="planner names or paths (default: all shipped)")
    b.add_argument(
        "--steps", type=int, help="closed-loop steps per planner (default 200; 50 with --fleet)"
    )
    b.add_argument("--repeat", type=int, default=1, help="runs per planner (1..1000)")
    b.add_argument(
        "--scenario",
        default="paper",
        help="scenario name or TOML file (default: paper; e.g. ckm-zones, path-loss)",
    )
    b.add_argument(
        "--out",
        help="write the JSON here (default results/bench.json); an existing file is replaced"
        " only if scc-opt bench wrote it; a symlink or any other file is refused",
    )
    b.add_argument(
        "--load",
        type=int,
        help="busy processes (pure-Python spin loops, 0..4 per core) running beside the timed"
        " planner, started before and stopped after the timing: latency under contention"
        " (default 0)",
    )
    b.add_argument(
        "--compare",
        action="store_true",
        help="the control-QP backends side by side with peer solvers (qpsolvers + DAQP and PIQP"
        " when installed: the 'bench' extra), interleaved on the same closed-loop"
        " beliefs, with u0 against an exact reference (default planners: efe-n10, ce-n10,"
        " efe-n10-limited, ce-n10-limited)",
    )
    b.add_argument(
        "--fleet",
        help="fleet planners on this fleet file or name (default planners: fleet-equal,"
        " fleet-coupled, fleet-coupled-exact; default steps 50): median ms per slot and"
        " certified gap against the fleet size",
    )
    b.add_argument(
        "--uavs",
        type=int,
        nargs="*",
        help="fleet sizes (with --fleet; default 1 2 4 8 16 up to the fleet's size)",
    )
    b.add_argument(
        "--alpha",
        type=float,
        help="with --fleet: the fleet's shared alpha (sensing cost per k^2) overridden",
    )
    b.set_defaults(func=_cmd_bench)
    return p


def _one_line(text: str) -> str:
    """``text`` with control characters (newlines...) escaped: it prints as one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _error(message: str) -> int:
    print(f"scc-opt: error: {_one_line(message)}", file=sys.stderr)
    return 2


def _dispatch(argv: list[str] | None) -> int:
    """Parse and run one command; numpy's floating-point warnings are silenced."""
    with warnings.catch_warnings(record=True) as caught:
        try:
            args = build_parser().parse_args(argv)
            args.argv = list(sys.argv[1:] if argv is None else argv)  # for provenance
        except UsageError as exc:
            return _error(str(exc))
        import numpy as np  # lazy (see above): after a usage error, never imported

        try:
            with np.errstate(all="ignore"):
                code = int(args.func(args) or 0)
        except ConfigError as exc:
            return _error(str(exc))  # warnings caught so far are dropped: one line only
    for w in caught:  # a successful command shows its warnings, one line each
        print(f"scc-opt: warning: {_one_line(str(w.message))}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    """Run ``scc-opt`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    Exit codes: 0 success, 2 bad input (one line on stderr, nothing written),
    130 interrupted (Ctrl-C). Called without ``argv`` (as the ``scc-opt``
    command), it also ignores a second Ctrl-C while it exits.
    """
    own_process = argv is None
    try:
        try:
            return _dispatch(argv)
        finally:
            if own_process:  # the process is about to exit: no traceback from a late Ctrl-C
                signal.signal(signal.SIGINT, signal.SIG_IGN)
    except KeyboardInterrupt:
        if own_process:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("\nscc-opt: interrupted; no results written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
