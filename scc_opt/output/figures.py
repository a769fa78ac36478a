"""The PNG figures of an experiment (matplotlib, Agg backend, imported when drawn).

:func:`figures_of` draws, from the first seed's traces: the trajectories, the cumulative
costs and the subcarriers of every row; on a varying channel the SNR met along the flight
with its zones (design.md, "Channel models"); for a fleet, the figures of
:mod:`.fleet_report`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..runner.experiment import Experiment
from ..runner.runs import SNR_ZONES
from .fleet_report import fleet_figures

__all__ = ["figures_of"]


def figures_of(out: Path, exp: Experiment, summary: dict, results: list[dict]) -> list[str]:
    """Draw the experiment's PNG figures into ``out``; returns their file names."""
    if exp.is_fleet:
        return fleet_figures(out, exp, summary, results)
    import matplotlib  # lazy: loaded only when figures are drawn (--no-figures skips it)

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
