"""The fleet parts of ``report.md`` and the fleet figures (design.md, "Fleet").

* :func:`fleet_report_lines` -- per-UAV control cost, sensing cost and mean ``k`` of every
  row (means over seeds), and the slot budget;
* :func:`fleet_figures` -- ``subcarriers.png``: the stacked areas of ``k_i(t)`` of each
  row (first seed, first sweep point), with the slot budget; ``uav_costs.png``: per-UAV
  total cost of each row; ``trajectory.png``: every UAV's tracked trajectory (first row).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["fleet_report_lines", "fleet_figures"]


def _p(params: dict) -> str:
    return ", ".join(
        f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items()
    )


def fleet_report_lines(exp, summary: dict) -> list[str]:
    """Markdown lines: the fleet and the per-UAV table."""
    fl = exp.scenario
    lines = [
        "## Fleet",
        "",
        f"{fl.M} UAVs ({', '.join(fl.uav_names)}) share K = {fl.K} subcarriers per slot, slot"
        f" budget {fl.slot_budget}, allow_skip = {str(fl.allow_skip).lower()}. Costs are sums"
        " over the UAVs; per UAV below (means over seeds).",
        "",
        "| planner | params | UAV | control | sensing | total | mean k |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary["rows"]:
        pu = r.get("per_uav")
        if not pu:
            continue
        for i, name in enumerate(pu["names"]):
            c, s = pu["control"][i], pu["sensing"][i]
            lines.append(
                f"| {r['planner']} | {_p(r['params'])} | {name} | {c:.4g} | {s:.4g} |"
                f" {c + s:.4g} | {pu['mean_k'][i]:.2f} |"
            )
    return lines


def fleet_figures(out: Path, exp, summary: dict, results: list[dict]) -> list[str]:
    """Write the fleet figures (module docstring) into ``out``; returns their names."""
    import matplotlib  # lazy: loaded only when figures are drawn (--no-figures skips it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fl = exp.scenario
    first_point = exp.rows[0].scenario_point
    traces = [
        (exp.rows[r["row"]], r["trace"])
        for r in results
        if "trace" in r and exp.rows[r["row"]].scenario_point == first_point
    ][:6]
    names = []
    if traces:
        n = len(traces)
        fig, axs = plt.subplots(n, 1, figsize=(7, 2.2 * n + 0.6), squeeze=False, sharex=True)
        for ax, (row, tr) in zip(axs[:, 0], traces, strict=True):
            k = np.asarray(tr["k"], dtype=float)
            t = np.arange(1, k.shape[0] + 1) * row.scenario.dynamics.dt
            ax.stackplot(t, k.T, labels=list(row.scenario.uav_names), step="post")
            ax.axhline(row.scenario.slot_budget, color="k", lw=0.8, ls="--")
            ax.set_ylabel("k (stacked)")
            ax.set_title(row.label, fontsize=8)
        axs[0, 0].legend(fontsize=7, loc="lower right", ncol=min(4, fl.M))
        axs[-1, 0].set_xlabel(f"time [s] (seed {exp.seeds[0]}); dashed: slot budget")
        fig.tight_layout()
        fig.savefig(out / "subcarriers.png", dpi=110)
        plt.close(fig)
        names.append("subcarriers.png")

        row, tr = traces[0]
        fig, ax = plt.subplots(figsize=(6, 6))
        for i, nm in enumerate(row.scenario.uav_names):
            x, xd = np.asarray(tr["x"])[:, i], np.asarray(tr["x_des"])[:, i]
            (ln,) = ax.plot(x[:, 0] * np.cos(x[:, 1]), x[:, 0] * np.sin(x[:, 1]), lw=1, label=nm)
            ax.plot(
                xd[:, 0] * np.cos(xd[:, 1]),
                xd[:, 0] * np.sin(xd[:, 1]),
                "--",
                lw=0.8,
                color=ln.get_color(),
            )
        ax.plot([0], [0], "k^", ms=9, label="base station")
        ax.set_aspect("equal")
        ax.set_title(f"{row.label}: tracked (solid) and desired (dashed)", fontsize=8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "trajectory.png", dpi=110)
        plt.close(fig)
        names.append("trajectory.png")

    rows = [r for r in summary["rows"] if r.get("per_uav")]
    if rows:
        uavs = rows[0]["per_uav"]["names"]
        fig, ax = plt.subplots(figsize=(8, 3.8))
        width = 0.8 / len(rows)
        for j, r in enumerate(rows):
            pu = r["per_uav"]
            tot = np.add(pu["control"], pu["sensing"])
            xs = np.arange(len(pu["names"])) + j * width
            ax.bar(xs, tot, width, label=f"{r['planner']} ({_p(r['params'])})")
        ax.set_xticks(np.arange(len(uavs)) + 0.4 - width / 2, uavs)
        ax.set_ylabel("total cost per UAV (mean over seeds)")
        ax.set_yscale("symlog", linthresh=1e3)  # UAVs' costs can differ by orders
        ax.axhline(0, color="k", lw=0.5)
        ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(out / "uav_costs.png", dpi=110)
        plt.close(fig)
        names.append("uav_costs.png")
    return names
