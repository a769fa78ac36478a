"""Outputs of an experiment: ``summary.json``, ``runs.csv``, ``report.md`` and PNG figures.

:func:`write_outputs` writes everything into a temporary sibling folder and
moves it into place at the end, so an interrupted or failed run never leaves
a half-written results folder, and it never removes or overwrites a file the
tool did not write (see :mod:`scc_opt.outdir` for the rules of ``--out``).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .experiments import Experiment
from .outdir import MARKER, OUTPUT_NAMES, SAVED_RUNS, inspect_output_dir, install_outputs
from .validation import as_path

__all__ = [
    "write_outputs",
    "render_report",
    "known_discrepancies",
    "check_output_dir",
    "MARKER",
    "OUTPUT_NAMES",
]


def check_output_dir(out_dir: str | Path, force: bool = False) -> Path:
    """Validate ``--out`` before any run; creates nothing.

    Refused (:class:`ConfigError`, field ``--out``): the current folder or one
    of its parents, a symbolic link, an existing file, a folder the tool may not
    write into (see :func:`scc_opt.outdir.inspect_output_dir`; ``force`` allows
    a non-empty folder it does not own), and a location whose nearest existing
    parent is not a writable folder.
    """
    out = as_path("--out", out_dir)
    try:
        res = out.resolve()
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"cannot resolve {out}: {exc}", field="--out") from None
    cwd = Path.cwd().resolve()
    if res == cwd or res in cwd.parents or res == Path(res.anchor):
        raise ConfigError(
            f"refusing to replace {res} (the current folder or one of its parents)",
            field="--out",
        )
    inspect_output_dir(out, force)
    parent = Path(os.path.abspath(out)).parent
    while not os.path.lexists(parent):  # the nearest existing parent: created only at the end
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"cannot create {out}: {parent} is not a folder", field="--out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write in {parent}: permission denied", field="--out")
    return out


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
    from .fleet_report import fleet_report_lines, is_fleet_experiment

    if is_fleet_experiment(exp):  # per-UAV table instead of the paper's discrepancies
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


def _figures(out: Path, exp: Experiment, summary: dict, results: list[dict]) -> list[str]:
    from .fleet_report import fleet_figures, is_fleet_experiment

    if is_fleet_experiment(exp):
        return fleet_figures(out, exp, summary, results)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_traces = [(exp.rows[r["row"]], r["trace"]) for r in results if "trace" in r]
    names = []
    # only the first scenario point's rows in the trajectory and cost figures (readability);
    # the subcarrier figure has one panel per scenario point (up to 4)
    first_point = exp.rows[0].scenario_point
    traces = [(row, tr) for row, tr in all_traces if row.scenario_point == first_point][:8]

    fig, ax = plt.subplots(figsize=(6, 7))
    xd = traces[0][1]["x_des"]
    ax.plot(
        xd[:, 0] * np.cos(xd[:, 1]), xd[:, 0] * np.sin(xd[:, 1]), "k--", lw=1.5, label="desired"
    )
    for row, tr in traces:
        x = tr["x"]
        ax.plot(x[:, 0] * np.cos(x[:, 1]), x[:, 0] * np.sin(x[:, 1]), lw=1, label=row.label)
    ax.plot([0], [0], "k^", ms=9, label="base station")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Tracked trajectories (seed {exp.seeds[0]})")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=110)
    plt.close(fig)
    names.append("trajectory.png")

    t = np.arange(1, exp.steps + 1) * exp.scenario.dynamics.dt
    points = list(dict.fromkeys(row.scenario_point for row, _ in all_traces))[:4]
    fig, axs = plt.subplots(len(points), 1, figsize=(7, 2.6 * len(points) + 0.6), squeeze=False)
    for ax, point in zip(axs[:, 0], points, strict=True):
        for row, tr in all_traces:
            if row.scenario_point == point:
                ax.step(t, tr["k"], where="post", lw=1, label=row.label)
        ax.set_ylabel("subcarriers k")
        ax.legend(fontsize=7, loc="upper right")
    axs[-1, 0].set_xlabel(f"time [s] (seed {exp.seeds[0]})")
    fig.tight_layout()
    fig.savefig(out / "subcarriers.png", dpi=110)
    plt.close(fig)
    names.append("subcarriers.png")

    fig, axs = plt.subplots(1, 2, figsize=(10, 3.5))
    for row, tr in traces:
        axs[0].plot(t, tr["cum_control"], lw=1, label=row.label)
        axs[1].plot(t, tr["cum_control"] + tr["cum_sensing"], lw=1, label=row.label)
    axs[0].set_yscale("symlog")
    axs[0].set_title("cumulative control cost")
    axs[1].set_title("cumulative total cost J")
    for a in axs:
        a.set_xlabel("time [s]")
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "cumulative_costs.png", dpi=110)
    plt.close(fig)
    names.append("cumulative_costs.png")

    if exp.scenario.sensing.varying and all("snr" in tr for _, tr in all_traces):
        names += _channel_figures(out, exp, all_traces, plt)

    rows = summary["rows"]
    if "alpha" in exp.sweep and len(exp.sweep["alpha"]) > 1:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax2 = ax.twinx()
        for pname in dict.fromkeys(r["planner"] for r in rows):
            rs = sorted(
                [r for r in rows if r["planner"] == pname], key=lambda r: r["params"]["alpha"]
            )
            a = [r["params"]["alpha"] for r in rs]
            (ln,) = ax.plot(a, [r["control_cost"]["mean"] for r in rs], "x-", label=pname)
            ax2.plot(
                a, [r["mean_subcarriers"] for r in rs], "o--", color=ln.get_color(), mfc="none"
            )
        refs = [
            (ref["params"]["alpha"], ref)
            for ref in summary.get("references", [])
            if "alpha" in ref.get("params", {})
        ]
        if refs:
            refs.sort(key=lambda x: x[0])
            if all("control_cost" in r for _, r in refs):
                ax.plot(
                    [a for a, _ in refs],
                    [r["control_cost"] for _, r in refs],
                    "ks:",
                    mfc="none",
                    label="paper Fig. 3 (control cost)",
                )
            if all("mean_subcarriers" in r for _, r in refs):
                ax2.plot(
                    [a for a, _ in refs],
                    [r["mean_subcarriers"] for _, r in refs],
                    "k+",
                    ms=10,
                    label="paper Fig. 3 (subcarriers)",
                )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("alpha")
        ax.set_ylabel("control cost (x, solid)")
        ax2.set_ylabel("average subcarriers (o, dashed)")
        ax2.set_ylim(0, 70)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        ax.set_title("Control cost and subcarriers against alpha")
        fig.tight_layout()
        fig.savefig(out / "alpha_tradeoff.png", dpi=110)
        plt.close(fig)
        names.append("alpha_tradeoff.png")

    if "horizon" in exp.sweep and len(exp.sweep["horizon"]) > 1:
        fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
        for pname in dict.fromkeys(r["planner"] for r in rows):
            rs = sorted(
                [r for r in rows if r["planner"] == pname], key=lambda r: r["params"]["horizon"]
            )
            n = [r["params"]["horizon"] for r in rs]
            style = "o-" if len(rs) > 1 else "s"
            axs[0].plot(n, [r["control_cost"]["mean"] for r in rs], style, label=pname)
            axs[1].plot(n, [r["plan_time_ms"]["median"] for r in rs], style, label=pname)
        axs[0].set_yscale("log")
        axs[0].set_ylabel("control cost")
        axs[1].set_yscale("log")
        axs[1].set_ylabel("plan time per step, median [ms]")
        for a in axs:
            a.set_xlabel("horizon N")
            a.grid(True, which="both", alpha=0.3)
        axs[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "horizon.png", dpi=110)
        plt.close(fig)
        names.append("horizon.png")
    return names


def _zone_spans(t: np.ndarray, snr: np.ndarray, nominal: float):
    """``(start, end, zone)`` time spans of the low and high SNR zones (see executors)."""
    from .executors import SNR_ZONES

    rel = 10.0 * np.log10(snr / nominal)
    zone = np.full(snr.shape, "nominal", dtype=object)
    for name, lo, hi in SNR_ZONES:
        zone[(rel >= lo) & (rel < hi)] = name
    spans, start = [], 0
    for i in range(1, len(zone) + 1):
        if i == len(zone) or zone[i] != zone[start]:
            if zone[start] != "nominal":
                spans.append((t[start], t[i - 1], zone[start]))
            start = i
    return spans


def _channel_figures(out: Path, exp: Experiment, all_traces, plt) -> list[str]:
    """Top view over the channel, k(t) with the SNR zones shaded, and the SNR met."""
    names = []
    sens = exp.scenario.sensing
    first_point = exp.rows[0].scenario_point
    traces = [(row, tr) for row, tr in all_traces if row.scenario_point == first_point][:6]
    # top view: the SNR in dB the channel gives at each position, with each planner's
    # flown trajectory coloured by the k it used
    reach = max(float(np.abs(tr["x"][:, 0]).max()) for _, tr in traces) * 1.15
    g = np.linspace(-reach, reach, 161)
    X, Y = np.meshgrid(g, g)
    pos = np.stack([np.hypot(X, Y).ravel(), np.arctan2(Y, X).ravel()], axis=1)
    states = np.hstack([pos, np.zeros((pos.shape[0], 2))])
    snr_db = 10 * np.log10(sens.snr_at(states)).reshape(X.shape)
    n = len(traces)
    fig, axs = plt.subplots(1, n, figsize=(4.2 * n + 1, 4.4), squeeze=False)
    kmax = max(int(tr["k"].max()) for _, tr in traces)
    for ax, (row, tr) in zip(axs[0], traces, strict=True):
        im = ax.pcolormesh(X, Y, snr_db, cmap="Greys_r", shading="auto")
        x = tr["x"][1:]
        sc = ax.scatter(
            x[:, 0] * np.cos(x[:, 1]),
            x[:, 0] * np.sin(x[:, 1]),
            c=tr["k"],
            s=4,
            cmap="plasma",
            vmin=1,
            vmax=kmax,
        )
        ax.plot([0], [0], "k^", ms=8)
        ax.set_aspect("equal")
        ax.set_title(row.label, fontsize=8)
        ax.set_xlabel("x [m]")
    axs[0, 0].set_ylabel("y [m]")
    fig.colorbar(im, ax=axs[0, -1], label="SNR [dB]", fraction=0.046)
    fig.colorbar(
        sc, ax=axs[0, :].tolist(), label="subcarriers k", location="bottom", fraction=0.05, pad=0.15
    )
    fig.suptitle(f"Channel and flown trajectory coloured by k (seed {exp.seeds[0]})")
    fig.savefig(out / "channel_map.png", dpi=110)
    plt.close(fig)
    names.append("channel_map.png")

    t = np.arange(1, exp.steps + 1) * exp.scenario.dynamics.dt
    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for row, tr in traces:
        axs[0].step(t, tr["k"], where="post", lw=1, label=row.label)
        axs[1].plot(t, 10 * np.log10(tr["snr"]), lw=1, label=row.label)
    for a0, a1, zone in _zone_spans(t, traces[0][1]["snr"], sens.snr):
        color = "tab:red" if zone == "low" else "tab:green"
        for ax in axs:
            ax.axvspan(a0, a1, color=color, alpha=0.12, lw=0)
    axs[0].set_ylabel("subcarriers k")
    axs[0].set_title("k(t); shaded: low (red) and high (green) SNR zones of the first planner")
    axs[0].legend(fontsize=7, loc="upper right")
    axs[1].set_ylabel("SNR met [dB]")
    axs[1].set_xlabel(f"time [s] (seed {exp.seeds[0]})")
    fig.tight_layout()
    fig.savefig(out / "k_zones.png", dpi=110)
    plt.close(fig)
    names.append("k_zones.png")
    return names


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating | float):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    return o


def write_outputs(
    out_dir: Path,
    exp: Experiment,
    summary: dict,
    results: list[dict],
    figures: bool = True,
    force: bool = False,
    extra: Callable[[Path], None] | None = None,
) -> Path:
    """Write all outputs into ``out_dir`` (see :mod:`scc_opt.outdir` for what is replaced).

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
        ``folder / SAVED_RUNS``, see :mod:`scc_opt.session`) before they are moved
        into place.

    Returns
    -------
    Path
        ``out_dir``.
    """

    def write(tmp: Path) -> list[str]:
        figs = _figures(tmp, exp, summary, results) if figures else []
        (tmp / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
        _write_csv(tmp / "runs.csv", exp, results)
        (tmp / "report.md").write_text(render_report(exp, summary, figs))
        names = ["summary.json", "runs.csv", "report.md", *figs]
        if extra is not None:
            extra(tmp)
            if (tmp / SAVED_RUNS).is_dir():
                names.append(SAVED_RUNS)
        return names

    from . import __version__

    info = {"version": __version__, "experiment": exp.name}
    return install_outputs(out_dir, write, force=force, info=info)
