"""``scc-opt bench``: per-step plan latency of planners in the closed loop.

Each planner runs ``repeat`` closed-loop runs of ``steps`` steps on the paper
scenario or the one named by ``--scenario`` (seeds 0..repeat-1). Per step we record the wall time of
``planner.plan()`` and the time spent inside the solver calls proper
(``Plan.solve_time_s``, timed around ``solver.solve()`` by the planner
itself, never Clarabel's self-reported ``solve_time``), and for the Clarabel
fast path the time of the data ``update()`` call. Reported: medians and p95
in milliseconds, ``overhead = plan - solve``, and the ratio
``plan / solve`` of the medians. ``efe`` planners are measured with both
backends. Planners whose plan depends on the channel (type ``joint``, objective
``risk-ambiguity``) are also measured on the path-loss channel
(:data:`CHANNEL_SCENARIO`, rows named ``<planner>@path-loss``), and the SCP
iterations of ``joint`` planners are reported (median, p95, max). With ``load = N``
(``--load``) N busy processes spin beside the timed planner for the whole timing
(:mod:`.load`), so the latencies are those under contention; the JSON records ``load`` and
the busy processes' ids. Timings are measurements, not assertions: nothing here fails on a
slow machine.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from ..core.files import RESULTS_DIR, check_output_file, write_output_file
from ..core.resources import config_dirs
from ..model import Scenario, load_scenario
from ..planning.base import Planner
from ..planning.specs import PlannerSpec, load_planner_spec
from ..simulation.single import simulate
from .compare import compare_backends
from .load import busy_processes, check_load

__all__ = ["bench_planner", "run_bench", "run_compare", "shipped_planner_names"]

#: The most runs per planner `scc-opt bench --repeat` takes.
MAX_REPEAT = 1000
COMPARE_PLANNERS = ["efe-n10", "ce-n10", "efe-n10-limited", "ce-n10-limited"]
#: The varying channel the channel-dependent planners are also measured on.
CHANNEL_SCENARIO = {"channel": "path-loss", "path_loss_exponent": 2}


def _channel_dependent(spec: PlannerSpec) -> bool:
    """True for planners whose plan depends on ``a(mu)`` (type ``joint``, objective
    ``risk-ambiguity``, the channel-aware coupled rule)."""
    o = spec.options
    if spec.type == "joint" or o.get("objective") == "risk-ambiguity":
        return True
    return o.get("sensing") == "coupled" and o.get("channel_aware") is not False


def shipped_planner_names() -> list[str]:
    """The shipped single-UAV planners (fleet planners, which plan for a fleet, are left
    out: ``scc-opt bench --fleet`` measures them)."""
    names: list[str] = []
    for d in config_dirs("planners"):
        if d.is_dir():
            names += [
                f.stem
                for f in sorted(d.glob("*.toml"))
                if f.stem not in names and not _is_fleet_file(f)
            ]
    return names


def _is_fleet_file(path: Path) -> bool:
    try:
        return load_planner_spec(path).planner_class.plans_for == "fleet"
    except ConfigError:
        return False


class _Recorder(Planner):
    """Wraps a planner and keeps the typed timing fields of every :class:`Plan` it returns."""

    def __init__(self, inner: Planner):
        super().__init__(inner.scenario, inner.options, inner.name)
        self.inner = inner
        self.map_knowledge = inner.map_knowledge  # a learned map: the inner planner's
        self.update_s: list[float] = []
        self.reported_s: list[float] = []
        self.scp_iters: list[float] = []

    def reset(self, rng=None):
        self.inner.reset(rng)
        self.update_s.clear()
        self.reported_s.clear()
        self.scp_iters.clear()

    def use_map(self, scenario, belief=None):
        self.inner.use_map(scenario, belief)

    def plan(self, belief, step):
        p = self.inner.plan(belief, step)
        self.update_s.append(p.update_time_s)
        self.reported_s.append(p.reported_solve_time_s)
        self.scp_iters.append(float(p.info.get("scp_iterations", np.nan)))
        return p


def bench_planner(spec: PlannerSpec, scenario: Scenario, steps: int, repeat: int) -> dict:
    """Latency statistics of one planner spec (see module doc)."""
    planner = _Recorder(spec.build(scenario))
    plan_t, solve_t, upd_t, nodes, gaps = [], [], [], [], []
    rep_t, scp_it = [], []
    loop_us = []
    for seed in range(repeat):
        t0 = time.perf_counter()
        run = simulate(scenario, planner, seed=seed, steps=steps)
        wall = time.perf_counter() - t0
        # closed-loop cost outside plan(): Kalman, costs, checks, bookkeeping
        loop_us.append(1e6 * (wall - run.plan_times.sum()) / steps)
        # the first step of a run includes the solver's setup: leave it out
        plan_t.append(run.plan_times[1:])
        solve_t.append(run.solve_times[1:])
        upd_t.append(np.array(planner.update_s[1:]))
        rep_t.append(np.array(planner.reported_s[1:]))
        scp_it.append(np.array(planner.scp_iters[1:]))
        nodes.append(run.nodes[1:])
        gaps.append(run.gaps[1:])
    plan_ms = np.concatenate(plan_t) * 1e3
    solve_ms = np.concatenate(solve_t) * 1e3
    upd_ms = np.concatenate(upd_t) * 1e3
    over_ms = plan_ms - solve_ms
    rep_ms = np.concatenate(rep_t) * 1e3
    med = lambda a: float(np.median(a))  # noqa: E731
    out = {
        "planner": spec.name,
        "type": spec.type,
        "backend": spec.options.get("backend", "clarabel") if spec.type == "efe" else "n/a",
        "horizon": int(spec.options.get("horizon", 1)),
        "steps_measured": int(plan_ms.size),
        "plan_ms": {
            "median": med(plan_ms),
            "p95": float(np.percentile(plan_ms, 95)),
            "p99": float(np.percentile(plan_ms, 99)),
        },
        "solve_ms": {"median": med(solve_ms), "p95": float(np.percentile(solve_ms, 95))},
        "update_ms": {"median": med(upd_ms)},
        # cvxpy backend: Clarabel's own report (setup + solve) inside problem.solve()
        "clarabel_reported_ms": (
            {"median": float(np.nanmedian(rep_ms))} if np.isfinite(rep_ms).any() else None
        ),
        "overhead_ms": {"median": med(over_ms), "p95": float(np.percentile(over_ms, 95))},
        "plan_over_solve": med(plan_ms) / med(solve_ms) if med(solve_ms) > 0 else None,
        "loop_overhead_us": med(np.array(loop_us)),
    }
    it = np.concatenate(scp_it)
    if np.isfinite(it).any():
        it = it[np.isfinite(it)]
        out["scp_iterations"] = {
            "median": med(it),
            "p95": float(np.percentile(it, 95)),
            "max": int(it.max()),
        }
    nd = np.concatenate(nodes)
    if nd.any():
        g = np.concatenate(gaps)
        out["nodes"] = {"median": med(nd), "max": int(nd.max())}
        out["gap"] = {"median": float(np.nanmedian(g)), "max": float(np.nanmax(g))}
    return out


def _specs(names: list[str] | None) -> list[PlannerSpec]:
    specs = []
    for n in names or shipped_planner_names():
        spec = load_planner_spec(n)
        if spec.type == "efe" and "backend" not in spec.options:
            specs.append(spec)
            other = PlannerSpec(
                f"{spec.name}[cvxpy]",
                spec.type,
                {**spec.options, "backend": "cvxpy"},
                spec.description,
                spec.source,
            )
            specs.append(other)
        else:
            specs.append(spec)
    return specs


def run_bench(
    planners: list[str] | None = None,
    steps: int = 200,
    repeat: int = 1,
    out: str | None = None,
    stream=None,
    scenario: str = "paper",
    load: int = 0,
) -> int:
    """Benchmark planners on a scenario (default the paper's; a name or a TOML file, e.g.
    ``"ckm-zones"``) beside ``load`` busy processes; print a table (on ``stream``, default
    the current ``sys.stdout``) and write JSON."""
    stream = sys.stdout if stream is None else stream
    load = check_load(load)
    if steps < 2:
        raise ConfigError(f"expected an integer >= 2, got {steps}", field="--steps")
    if not 1 <= repeat <= MAX_REPEAT:
        raise ConfigError(f"expected an integer in 1..{MAX_REPEAT}, got {repeat}", field="--repeat")
    path = check_output_file(out if out else RESULTS_DIR / "bench.json")
    specs = _specs(planners)
    scenario = load_scenario(scenario)
    # planners that read the channel also run on a path-loss variant of a constant scenario
    varying = None if scenario.sensing.varying else scenario.replace(**CHANNEL_SCENARIO)
    runs = []
    for spec in specs:
        runs.append((spec, scenario, spec.name))
        if varying is not None and _channel_dependent(spec):
            runs.append((spec, varying, f"{spec.name}@{CHANNEL_SCENARIO['channel']}"))
    rows = []
    print(
        f"{'planner':<28} {'plan med':>9} {'p95':>8} {'solve med':>9} {'update':>8}"
        f" {'overhead':>8} {'plan/solve':>10} {'clarabel*':>9} {'loop us':>8}  [ms]",
        file=stream,
    )
    with busy_processes(load) as pids:
        measured = [(label, bench_planner(spec, scen, steps, repeat)) for spec, scen, label in runs]
    for label, r in measured:
        r["planner"] = label
        rows.append(r)
        ratio = f"{r['plan_over_solve']:.2f}" if r["plan_over_solve"] else "n/a"
        rep = r["clarabel_reported_ms"]
        rep = f"{rep['median']:.4f}" if rep else "-"
        extra = ""
        if "nodes" in r:
            extra = f"  nodes med {r['nodes']['median']:.0f} gap max {r['gap']['max']:.2e}"
        if "scp_iterations" in r:
            si = r["scp_iterations"]
            extra += f"  scp iters med {si['median']:g} p95 {si['p95']:g} max {si['max']}"
        print(
            f"{r['planner']:<28} {r['plan_ms']['median']:>9.4f} {r['plan_ms']['p95']:>8.4f}"
            f" {r['solve_ms']['median']:>9.4f} {r['update_ms']['median']:>8.4f}"
            f" {r['overhead_ms']['median']:>8.4f} {ratio:>10} {rep:>9}"
            f" {r['loop_overhead_us']:>8.1f}{extra}",
            file=stream,
        )
    print(
        "clarabel* = Clarabel's self-reported setup + solve time inside cvxpy's problem.solve()",
        file=stream,
    )
    doc = {
        "scenario": scenario.name,
        "channel_scenario": CHANNEL_SCENARIO,
        "steps": steps,
        "repeat": repeat,
        "load": load,
        "load_pids": pids,
        "machine": {"python": platform.python_version(), "processor": platform.machine()},
        "rows": rows,
    }
    _write_json(path, doc, stream)
    return 0


def run_compare(
    planners: list[str] | None = None, steps: int = 200, out: str | None = None, stream=None
) -> int:
    """``bench --compare``: see :mod:`scc_opt.bench.compare`; prints a table, writes JSON."""
    stream = sys.stdout if stream is None else stream
    if steps < 2:
        raise ConfigError(f"expected an integer >= 2, got {steps}", field="--steps")
    path = check_output_file(out if out else RESULTS_DIR / "bench-compare.json")
    scenario = Scenario.paper()
    doc = {"scenario": scenario.name, "steps": steps, "planners": {}}
    for name in planners or COMPARE_PLANNERS:
        spec = load_planner_spec(name)
        if spec.type != "efe":
            raise ConfigError(f"expected a planner of type 'efe', got {spec.type!r}", name)
        rows, notes = compare_backends(name, scenario, steps=steps)
        doc["planners"][name] = {"rows": rows, "notes": notes}
        head = "median and p95 per plan [ms], ratio to clarabel (paired), max |u0 - ref|"
        print(f"{name}: {head}", file=stream)
        for r in rows:
            print(
                f"  {r['contender']:<18} {r['median_ms']:>8.4f} {r['p95_ms']:>8.4f}"
                f" {r['ratio_to_clarabel']:>7.3f} {r['max_u0_err']:>9.1e}  {r['statuses']}",
                file=stream,
            )
        for n in notes:
            print(f"  note: {n}", file=stream)
    _write_json(path, doc, stream)
    return 0


def _write_json(path: Path, doc: dict, stream) -> None:
    """Write ``doc`` to ``path`` (:func:`~scc_opt.core.files.write_output_file`: atomically,
    and never over a file the tool did not write)."""
    write_output_file(path, doc)
    print(f"wrote {path}", file=stream)
