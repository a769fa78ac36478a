"""Outputs of an experiment: ``summary.json``, ``runs.csv``, ``report.md`` and PNG figures.

:func:`write_outputs` writes everything into a temporary sibling folder and
moves it into place at the end, so an interrupted or failed run never leaves
a half-written results folder, and it never removes or overwrites a file the
tool did not write (see :mod:`scc_opt.core.files` for the rules of ``--out``).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import __version__
from ..core.errors import ConfigError
from ..core.files import (
    MARKER,
    OUTPUT_NAMES,
    SAVED_RUNS,
    check_rewritable,
    install_outputs,
    rewrite_outputs,
)
from ..core.jsonable import to_jsonable
from ..runner.experiment import Experiment, load_experiment
from ..runner.runstore import RunStore, experiment_hash
from ..runner.summary import TRACKING, summarize
from .figures import figures_of
from .fleet_report import fleet_report_lines

__all__ = [
    "write_outputs",
    "rebuild_report",
    "render_report",
    "known_discrepancies",
    "MARKER",
    "OUTPUT_NAMES",
]


def _sci(v: float) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.3g}" if abs(v) < 1e3 and abs(v) >= 1e-2 or v == 0 else f"{v:.3e}"


def _ci(stat: dict) -> str:
    lo, hi = stat["ci95"]
    return f"{_sci(stat['mean'])} [{_sci(lo)}, {_sci(hi)}]"


def _params(p: dict) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.items())


def known_discrepancies(exp: Experiment) -> list[str]:
    """Known differences between the paper and what we can reproduce (design.md, "Reproduction")."""
    sc = exp.scenario
    ks = np.arange(1, sc.sensing.K + 1)
    js = sc.sensing_cost(ks)
    k_star = sc.k_star()
    notes = [
        f"**SNR gamma** is not stated in the paper; gamma = {sc.sensing.snr:g} gives a per-step"
        f" sensing cost J_s(k* = {k_star}) = {float(sc.sensing_cost(k_star)):.3f}, i.e."
        f" {float(sc.sensing_cost(k_star)) * exp.steps:.4g} over {exp.steps} steps (paper:"
        " -5.23e3 over 628 steps at alpha = 1e-3).",
        "**v_rho = 5 cos(0.5 t)** is kept as the paper writes it, although the derivative of"
        " rho = 5 sin(0.5 t) is 2.5 cos(0.5 t); the paper's numbers include this mismatch.",
        "**Random sensing's sensing cost** is positive in the paper (5.11e2). Here the largest"
        f" per-step sensing cost over k in 1..{sc.sensing.K} is {js.max():.3f} (k ="
        f" {int(ks[np.argmax(js)])})"
        + (
            ", so no allocation can make the sum positive; we report our (negative) value."
            if js.max() < 0
            else "."
        ),
        "**Initial belief** is not stated; we use N(x0, W0) with W0 = Q and the true x0.",
    ]
    off = sc.trajectory.rho_offset
    if off == 100.0:
        notes.insert(
            0,
            "**Range offset**: the text says rho = 5 sin(0.5 t) + 50, but the initial state is at"
            " range 100. This scenario (`paper`) uses offset 100, which puts the paper's"
            " numbers in reach; `paper-as-written` (offset 50) starts with a 50 m error whose"
            " transient makes every control cost about 40x the paper's.",
        )
    elif off == 50.0:
        notes.insert(
            0,
            "**Range offset 50, as written**: the initial state is at range 100, so the run"
            " starts 50 m off the desired range and the transient dominates the control cost"
            " (about 40x the paper's). The `paper` scenario (offset 100) is the one that"
            " reproduces the paper's magnitudes.",
        )
    return notes


def _match_ref(ref: dict, row: dict) -> bool:
    if ref["planner"] != row["planner"]:
        return False
    for k, v in ref.get("params", {}).items():
        rv = row["params"].get(k)
        if rv is None or not math.isclose(float(rv), float(v), rel_tol=1e-9):
            return False
    return True


def _flight_lines(summary: dict) -> list[str]:
    """Per-flight total J, the map's calibration and the closures (design.md, "Channel-map
    learning"); nothing without flights."""
    flown = [r for r in summary["rows"] if "per_flight" in r]
    if not flown:
        return []
    F = len(flown[0]["per_flight"])
    lines = [
        "",
        "## Per flight (total J, mean [95% CI] over seeds; map: 95% coverage on visited nodes)",
        "",
        "| planner | params | " + " | ".join(f"flight {f + 1}" for f in range(F)) + " |",
        "|---|---|" + "---|" * F,
    ]
    for r in flown:
        cells = []
        for e in r["per_flight"]:
            cov = (e.get("map") or {}).get("coverage95")
            cells.append(_ci(e["total_cost"]) + ("" if cov is None else f"; map {cov:.2f}"))
        lines.append(f"| {r['planner']} | {_params(r['params'])} | " + " | ".join(cells) + " |")
    closures = summary.get("closure") or []
    if closures:
        lines += [
            "",
            "## Closure (J_blind - J_learned) / (J_blind - J_oracle) [95% bootstrap CI]",
            "",
            "| learned | blind | oracle | params | "
            + " | ".join(f"flight {f + 1}" for f in range(F))
            + " | all flights |",
            "|---|---|---|---|" + "---|" * (F + 1),
        ]
        for c in closures:
            cells = [
                f"{e['closure']:.3f} [{e['ci95'][0]:.3f}, {e['ci95'][1]:.3f}]"
                for e in c.get("per_flight", []) + [c["cumulative"]]
            ]
            lines.append(
                f"| {c['learned']} | {c['blind']} | {c['oracle']} | {_params(c['params'])} | "
                + " | ".join(cells)
                + " |"
            )
    return lines


def render_report(exp: Experiment, summary: dict, figures: list[str]) -> str:
    lines = [f"# Experiment `{summary['experiment']}`", ""]
    if summary.get("description"):
        lines += [summary["description"], ""]
    lines += [
        f"Scenario `{summary['scenario']}`, {len(summary['seeds'])} seeds"
        f" ({summary['seeds'][0]}..{summary['seeds'][-1]}), {summary['steps']} steps per run."
        " Means over seeds with 95% t-intervals.",
        "",
        "| planner | params | control cost | sensing cost | total J | mean k |"
        " plan ms (median / p95) | non-optimal steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["rows"]:
        lines.append(
            f"| {r['planner']} | {_params(r['params'])} | {_ci(r['control_cost'])} |"
            f" {_ci(r['sensing_cost'])} | {_ci(r['total_cost'])} | {r['mean_subcarriers']:.2f} |"
            f" {r['plan_time_ms']['median']:.3f} / {r['plan_time_ms']['p95']:.3f} |"
            f" {r['non_optimal_steps']} |"
        )
    refs = summary.get("references") or []
    if refs:
        lines += [
            "",
            "## Against the paper",
            "",
            "| planner | params | metric | ours (mean) | paper | ours / paper |",
            "|---|---|---|---|---|---|",
        ]
        for ref in refs:
            for r in summary["rows"]:
                if not _match_ref(ref, r):
                    continue
                for m in ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers"):
                    if m not in ref:
                        continue
                    ours = r[m]["mean"] if isinstance(r[m], dict) else r[m]
                    ratio = ours / ref[m] if ref[m] else math.nan
                    lines.append(
                        f"| {r['planner']} | {_params(r['params'])} | {m} | {_sci(ours)} |"
                        f" {_sci(ref[m])} | {ratio:.3f} |"
                    )
    if summary.get("paired_differences"):
        lines += [
            "",
            "## Paired differences (a - b, same seeds)",
            "",
            "| a | b | params | total J diff [95% CI] | control diff | sensing diff | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for d in summary["paired_differences"]:
            lines.append(
                f"| {d['a']} | {d['b']} | {_params(d['params_a'])} | {_ci(d['total_cost'])} |"
                f" {_ci(d['control_cost'])} | {_ci(d['sensing_cost'])} | {d['verdict']} |"
            )
    zoned = [r for r in summary["rows"] if "k_by_snr_zone" in r]
    if zoned:
        zones = list(zoned[0]["k_by_snr_zone"])
        lines += [
            "",
            "## Subcarriers by the SNR met (zones against the nominal SNR: low < -3 dB,"
            " high > +3 dB)",
            "",
            "| planner | params | " + " | ".join(f"mean k ({z})" for z in zones) + " |",
            "|---|---|" + "---|" * len(zones),
        ]
        for r in zoned:
            cells = []
            for z in zones:
                v = r["k_by_snr_zone"][z]
                mk = v["mean_k"]
                cells.append("-" if mk is None else f"{mk:.2f} ({v['steps']} steps)")
            lines.append(f"| {r['planner']} | {_params(r['params'])} | " + " | ".join(cells) + " |")
    lines += _flight_lines(summary)
    tracked = [r for r in summary["rows"] if "tracking" in r]
    if tracked:
        lines += [
            "",
            "## Estimation and tracking errors (RMS over steps, mean over seeds)",
            "",
            "| planner | params | estimation [m] | range [m] | azimuth [rad] | arc [m] |"
            " max azimuth [rad] |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in tracked:
            e = r["tracking"]
            cells = [f"{e[m]['mean']:.4g}" for m in TRACKING] + [f"{e['max_azimuth_rad']:.3g}"]
            lines.append(f"| {r['planner']} | {_params(r['params'])} | " + " | ".join(cells) + " |")
    if exp.is_fleet:  # per-UAV table instead of the paper's discrepancies
        lines += ["", *fleet_report_lines(exp, summary)]
    else:
        lines += ["", "## Known discrepancies with the paper", ""]
        lines += [f"- {n}" for n in known_discrepancies(exp)]
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, exp: Experiment, results: list[dict]) -> None:
    keys = sorted({k for row in exp.rows for k in row.params})
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "planner",
                *keys,
                "seed",
                "control_cost",
                "sensing_cost",
                "total_cost",
                "mean_subcarriers",
                "plan_time_median_ms",
                "non_optimal_steps",
            ]
        )
        for r in results:
            row = exp.rows[r["row"]]
            bad = sum(
                v for k, v in r["status_counts"].items() if k not in ("optimal", "closed_form")
            )
            w.writerow(
                [
                    row.planner.name,
                    *[row.params.get(k, "") for k in keys],
                    r["seed"],
                    repr(r["control_cost"]),
                    repr(r["sensing_cost"]),
                    repr(r["total_cost"]),
                    repr(r["mean_subcarriers"]),
                    f"{np.median(r['plan_times']) * 1e3:.6f}",
                    bad,
                ]
            )


def write_outputs(
    out_dir: Path,
    exp: Experiment,
    summary: dict,
    results: list[dict],
    figures: bool = True,
    force: bool = False,
    extra: Callable[[Path], None] | None = None,
) -> Path:
    """Write all outputs into ``out_dir`` (see :mod:`scc_opt.core.files` for what is replaced).

    Parameters
    ----------
    out_dir : Path
    exp, summary, results :
        The experiment, its summary and its per-run results.
    figures : bool
        Also write the PNG figures.
    force : bool
        Write into a non-empty folder the tool does not own (only files with
        the tool's output names are overwritten there).
    extra : callable, optional
        ``extra(folder)`` adds the saved runs to the new results (into
        ``folder / SAVED_RUNS``, see :mod:`scc_opt.runner.session`) before they are moved
        into place.

    Returns
    -------
    Path
        ``out_dir``.
    """

    def write(tmp: Path) -> list[str]:
        figs = figures_of(tmp, exp, summary, results) if figures else []
        (tmp / "summary.json").write_text(
            json.dumps(to_jsonable(summary, "strict"), indent=2) + "\n"
        )
        _write_csv(tmp / "runs.csv", exp, results)
        (tmp / "report.md").write_text(render_report(exp, summary, figs))
        names = ["summary.json", "runs.csv", "report.md", *figs]
        if extra is not None:
            extra(tmp)
            if (tmp / SAVED_RUNS).is_dir():
                names.append(SAVED_RUNS)
        return names

    info = {"version": __version__, "experiment": exp.name}
    return install_outputs(out_dir, write, force=force, info=info)


def load_saved(results_dir: str | Path, check: bool = False) -> tuple[Experiment, list[dict]]:
    """The experiment and the saved runs (in task order) of a results folder written by
    ``scc-opt run``; with ``check``, also refuse a folder whose files cannot be rewritten.

    Raises
    ------
    ConfigError
        Not a results folder with saved runs, the experiment file is gone or changed, or
        runs are missing.
    """
    out = Path(results_dir)
    store = RunStore(out / SAVED_RUNS)
    doc = store.manifest()
    if not out.is_dir() or doc is None:
        raise ConfigError(
            f"not a results folder with saved runs (no {store.manifest_path.name}; folders"
            " written by an older scc-opt have none: run the experiment again)",
            source=str(out),
        )
    if check:
        check_rewritable(out)  # before any work: a hand-edited report.md, changed saved runs
    cwd = Path(doc.get("cwd") or ".")
    with contextlib.chdir(cwd) if cwd.is_dir() else contextlib.nullcontext():
        exp = load_experiment(doc["experiment"], seeds=doc.get("seeds"), steps=doc.get("steps"))
    if experiment_hash(exp) != doc["experiment_hash"]:
        raise ConfigError(
            f"{doc['experiment']} changed since the runs were made (hash"
            f" {experiment_hash(exp)[:12]}, saved {doc['experiment_hash'][:12]}); run it again",
            source=str(out),
        )
    saved = store.load(doc["experiment_hash"])
    tasks = exp.tasks
    missing = [t for t in tasks if t not in saved]
    if missing:
        raise ConfigError(
            f"{len(missing)} of {len(tasks)} saved runs are missing or unreadable in"
            f" {store.runs} (first: row {missing[0][0]}, seed {missing[0][1]})",
            source=str(out),
        )
    results = [saved[t] for t in tasks]
    return exp, results


def rebuild_report(results_dir: str | Path, figures: bool = True) -> Path:
    """Rewrite ``report.md`` and the figures of a results folder from its saved runs.

    Nothing is computed again. The experiment is reloaded from the file it was run from
    (in the folder it was run in) and must still have the fingerprint of the saved runs.

    Parameters
    ----------
    results_dir : Path
        A folder written by ``scc-opt run``.
    figures : bool
        Also redraw the PNG figures.

    Returns
    -------
    Path
        ``results_dir``.

    Raises
    ------
    ConfigError
        As :func:`load_saved`, and a folder whose files cannot be rewritten (a hand-edited
        ``report.md``, saved runs changed since).
    """
    out = Path(results_dir)
    exp, results = load_saved(out, check=True)
    summary = summarize(exp, results)

    def write(tmp: Path) -> list[str]:
        names = figures_of(tmp, exp, summary, results) if figures else []
        (tmp / "report.md").write_text(render_report(exp, summary, names))
        return [*names, "report.md"]

    rewrite_outputs(out, write)
    return out
