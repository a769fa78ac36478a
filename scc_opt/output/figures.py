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

__all__ = ["figures_of", "map_picture", "MAP_PICTURE_MARK"]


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
    if any("map_mean" in tr for _, tr in all_traces):
        names += _learning_figures(out, exp, summary, all_traces, plt)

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


def _learning_figures(out: Path, exp: Experiment, summary: dict, all_traces, plt) -> list[str]:
    """design.md, "Channel-map learning": per true map, the posterior mean and std after
    flights 1, 2 and F beside the true map with the flown trajectories (the first learning
    row of a ``[[closure]]``, else the first row with a map belief); total J per flight."""
    names = []
    learners = [c["learned"] for c in exp.closure]
    points = list(dict.fromkeys(row.scenario_point for row, _ in all_traces))[:3]
    picks = []
    for point in points:
        cands = [(r, tr) for r, tr in all_traces if r.scenario_point == point and "map_mean" in tr]
        pref = [(r, tr) for r, tr in cands if r.planner.name in learners]
        if pref or cands:
            picks.append((pref or cands)[0])
    if picks:
        F = picks[0][1]["map_mean"].shape[0]
        shown = sorted({0, min(1, F - 1), F - 1})
        ncol = 1 + len(shown)
        fig, axs = plt.subplots(
            2 * len(picks), ncol, figsize=(3.1 * ncol, 5.6 * len(picks)), squeeze=False
        )
        for i, (row, tr) in enumerate(picks):
            bx, by = tr["map_x"], tr["map_y"]
            BX, BY = np.meshgrid(bx, by)
            FX, FY = np.meshgrid(np.linspace(bx[0], bx[-1], 161), np.linspace(by[0], by[-1], 161))
            truth = row.scenario.sensing.true_map.offset(FX, FY)  # finely: the map as drawn
            lim = max(float(np.abs(truth).max()), float(np.abs(tr["map_mean"]).max()), 1.0)
            smax = row.scenario.sensing.map_prior_std_db
            top, bot = axs[2 * i], axs[2 * i + 1]
            im = top[0].pcolormesh(FX, FY, truth, cmap="RdBu", vmin=-lim, vmax=lim)
            where = Path(str(row.params.get("true_map", ""))).stem
            top[0].set_title(f"true map {where} ({row.planner.name})", fontsize=7)
            for f in range(F):
                x = tr["flight_x"][f]
                bot[0].plot(x[:, 0] * np.cos(x[:, 1]), x[:, 0] * np.sin(x[:, 1]), lw=0.8)
            bot[0].set_title("flown trajectories, flights 1..F", fontsize=7)
            bot[0].set_xlim(bx[0], bx[-1])
            bot[0].set_ylim(by[0], by[-1])
            for j, f in enumerate(shown, start=1):
                mean = tr["map_mean"][f].reshape(BX.shape)
                std = tr["map_std"][f].reshape(BX.shape)
                top[j].pcolormesh(BX, BY, mean, cmap="RdBu", vmin=-lim, vmax=lim)
                top[j].set_title(f"posterior mean after flight {f + 1}", fontsize=7)
                ims = bot[j].pcolormesh(BX, BY, std, cmap="viridis", vmin=0, vmax=smax)
                bot[j].set_title(f"posterior std after flight {f + 1}", fontsize=7)
                for g in range(f + 1):
                    x = tr["flight_x"][g]
                    for ax in (top[j], bot[j]):
                        ax.plot(x[:, 0] * np.cos(x[:, 1]), x[:, 0] * np.sin(x[:, 1]), "k", lw=0.4)
            for ax in (*top, *bot):
                ax.set_aspect("equal")
                ax.tick_params(labelsize=6)
            fig.colorbar(im, ax=top.tolist(), label="offset [dB]", fraction=0.02)
            fig.colorbar(ims, ax=bot.tolist(), label="std [dB]", fraction=0.02)
        fig.suptitle(f"Map belief over flights (seed {exp.seeds[0]})", fontsize=9)
        fig.savefig(out / "map_learning.png", dpi=110)
        plt.close(fig)
        names.append("map_learning.png")

    rows = [r for r in summary["rows"] if "per_flight" in r]
    pts = list(dict.fromkeys(row.scenario_point for row in exp.rows))[:3]
    if rows:
        fig, axs = plt.subplots(1, len(pts), figsize=(5.5 * len(pts), 4), squeeze=False)
        for ax, point in zip(axs[0], pts, strict=True):
            for row, rs in zip(exp.rows, summary["rows"], strict=True):
                if row.scenario_point != point or "per_flight" not in rs:
                    continue
                pf = rs["per_flight"]
                f = [e["flight"] for e in pf]
                m = np.array([e["total_cost"]["mean"] for e in pf])
                lo = np.array([e["total_cost"]["ci95"][0] for e in pf])
                hi = np.array([e["total_cost"]["ci95"][1] for e in pf])
                ax.errorbar(
                    f,
                    m,
                    yerr=[m - lo, hi - m],
                    capsize=3,
                    marker="o",
                    ms=3,
                    lw=1,
                    label=row.planner.name,
                )
            ax.set_xlabel("flight")
            ax.set_ylabel("total J per flight (mean, 95% CI)")
            ax.set_title(", ".join(f"{k}={_short(v)}" for k, v in point) or exp.name, fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(out / "flight_costs.png", dpi=110)
        plt.close(fig)
        names.append("flight_costs.png")
    return names


def _short(v) -> str:
    return Path(v).stem if isinstance(v, str) else f"{v:g}" if isinstance(v, float) else str(v)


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


#: The PNG text chunk ``Software`` of a picture drawn by ``scc-opt map show`` (how the
#: tool knows it may replace the file).
MAP_PICTURE_MARK = "scc-opt map show"


def map_picture(channel_map, *, radius: float = 100.0, trajectories=(), title: str = "") -> bytes:
    """A PNG of a CKM (design.md, "Ray-traced channel maps"): the offset in dB over the grid,
    the base station at the origin, the circle of ``radius`` m (the paper's path) and the
    ``trajectories``, a sequence of ``(label, x)`` with states ``x`` of shape (T, >= 2)
    ``[rho, psi, ...]``. Returns the file's bytes (its ``Software`` text is
    :data:`MAP_PICTURE_MARK`)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = channel_map
    lim = max(float(np.abs(m.offset_db).max()), 1.0)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    im = ax.pcolormesh(m.x, m.y, m.offset_db, cmap="RdBu", vmin=-lim, vmax=lim, shading="nearest")
    fig.colorbar(im, ax=ax, label="SNR offset [dB]")
    phi = np.linspace(0.0, 2.0 * np.pi, 361)
    ax.plot(radius * np.cos(phi), radius * np.sin(phi), "k--", lw=1.2, label=f"{radius:g} m circle")
    for label, x in trajectories:
        x = np.asarray(x, dtype=float)
        ax.plot(x[:, 0] * np.cos(x[:, 1]), x[:, 0] * np.sin(x[:, 1]), lw=0.9, label=label)
    ax.plot([0], [0], "k^", ms=9, label="base station")
    ax.set_aspect("equal")
    ax.set_xlim(m.x[0], m.x[-1])
    ax.set_ylim(m.y[0], m.y[-1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "channel map", fontsize=8)
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": MAP_PICTURE_MARK})
    plt.close(fig)
    return buf.getvalue()
