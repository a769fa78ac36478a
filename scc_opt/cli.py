"""The ``scc-opt`` command line.

Commands
--------
``scc-opt run EXPERIMENT [--out DIR] [--seeds N] [--steps S] [--workers W] ...``
    Run an experiment TOML (a path or a name in ``experiments/``) and write
    ``summary.json``, ``runs.csv``, ``report.md`` and figures into ``DIR``
    (default ``results/<experiment>``).
    ``--executor dask [--scheduler ADDRESS]`` runs on Dask; ``--resume`` computes only
    the runs an interrupted run did not save; ``--quiet`` shows no progress.
``scc-opt report RESULTS_DIR``
    Rebuild ``report.md`` and the figures from the runs saved in ``RESULTS_DIR``.
``scc-opt list``
    The planners and experiments names resolve to, and where each comes from.
``scc-opt bench [--planners P ...] [--steps S] [--repeat R] [--out FILE]``
    Per-step plan latency of planners on the paper scenario.

Bad input prints one line ``scc-opt: error: <file>: field '<f>': <what>`` and
exits with code 2; Ctrl-C exits with 130 and leaves no partial output.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .errors import ConfigError

__all__ = ["main"]


def _cmd_run(args) -> int:
    from .experiments import load_experiment, summarize
    from .report import check_output_dir, write_outputs
    from .session import RunSession  # executors, saved runs, --resume, progress

    exp = load_experiment(args.experiment, seeds=args.seeds, steps=args.steps)
    if args.workers < 1:
        raise ConfigError(f"expected an integer >= 1, got {args.workers}", field="--workers")
    out = check_output_dir(args.out if args.out else Path("results") / exp.name)
    session = RunSession.open(
        exp,
        out,
        executor=args.executor,
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        quiet=args.quiet,
        experiment_arg=args.experiment,
        seeds=args.seeds,
        steps=args.steps,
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
            out, exp, summary, results, figures=not args.no_figures, extra=session.save_into
        )
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}", field="--out") from None
    session.finish()
    if not args.quiet:
        print(f"scc-opt: wrote {out}/ in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    _print_table(summary)
    return 0


def _cmd_report(args) -> int:
    from .session import rebuild_report

    out = rebuild_report(args.results_dir, figures=not args.no_figures)
    print(f"scc-opt: rebuilt {out}/report.md from the saved runs", file=sys.stderr)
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


def _cmd_list(args) -> int:
    from .resources import print_list

    print_list()
    return 0


def _cmd_bench(args) -> int:
    from .bench import run_bench

    return run_bench(planners=args.planners, steps=args.steps, repeat=args.repeat, out=args.out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scc-opt", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run an experiment")
    r.add_argument("experiment", help="experiment TOML path or shipped name")
    r.add_argument("--out", help="output folder (default results/<experiment>)")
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
    b = sub.add_parser("bench", help="per-step plan latency of planners")
    b.add_argument("--planners", nargs="*", help="planner names or paths (default: all shipped)")
    b.add_argument("--steps", type=int, default=200, help="closed-loop steps per planner")
    b.add_argument("--repeat", type=int, default=1, help="runs per planner")
    b.add_argument("--out", help="write the JSON here (default results/bench.json)")
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"scc-opt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nscc-opt: interrupted; no results written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
