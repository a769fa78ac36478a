"""Experiments: a TOML file -> rows (planner x sweep point) x seeds -> summary.

Experiment file (flat TOML; unknown keys are errors)::

    name = "paper-table"                 # optional, default: the file's stem
    description = "..."
    scenario = "paper"                   # a named scenario or a scenario TOML
    seeds = 20                           # seeds seed_start .. seed_start + seeds - 1
    seed_start = 0
    steps = 628                          # optional, default: the scenario's
    planners = ["aif-one-step", "greedy"]  # names in planners/ or paths
    [scenario_overrides]                 # optional flat overrides (alpha, snr, ...)
    [sweep]                              # optional: key = [values]; the product is swept.
    alpha = [1e-4, 1e-3]                 #   scenario keys apply to the scenario, planner
                                         #   option keys (horizon) to planners having them
    [[reference]]                        # optional: published numbers for report.md
    planner = "aif-one-step"
    params = { alpha = 1e-3 }
    control_cost = 3.74e3
    [[paired]]                           # optional: paired differences (a - b, per seed)
    a = "coupled-n10"
    b = "aif-one-step"

Runs are independent given their seed, so the numbers do not depend on the
number of worker processes; results are aggregated in row/seed order.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .errors import ConfigError
from .model import SCENARIO_OVERRIDES, Scenario, load_scenario, read_toml
from .planning.base import OPTIMAL_STATUSES, planner_class
from .planning.config import PlannerSpec, find_config, load_planner_spec
from .validation import as_finite, as_int

__all__ = ["Experiment", "Row", "load_experiment", "run_experiment", "summarize"]

_KEYS = {
    "name",
    "description",
    "scenario",
    "seeds",
    "seed_start",
    "steps",
    "planners",
    "scenario_overrides",
    "sweep",
    "reference",
    "paired",
}
_METRICS = ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers")
_NOT_SWEEPABLE = ("steps", "name")


def as_number(field: str, value, source: str) -> float:
    try:
        return as_finite(field, value)
    except ConfigError as exc:
        raise exc.located(source) from None


@dataclass(frozen=True)
class Row:
    """One planner at one sweep point."""

    planner: PlannerSpec
    scenario: Scenario
    params: dict[str, Any]
    scenario_point: tuple = ()  # the scenario overrides of this sweep point
    swept_options: tuple = ()  # the planner options set by the sweep

    @property
    def label(self) -> str:
        p = ", ".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        return f"{self.planner.name} ({p})" if p else self.planner.name


@dataclass(frozen=True)
class Experiment:
    name: str
    scenario: Scenario
    rows: tuple[Row, ...]
    seeds: tuple[int, ...]
    steps: int
    description: str = ""
    sweep: dict[str, list] = field(default_factory=dict)
    references: tuple[dict, ...] = ()
    paired: tuple[tuple[str, str], ...] = ()
    source: str = "argument"


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def load_experiment(
    path_or_name: str | Path, seeds: int | None = None, steps: int | None = None
) -> Experiment:
    """Read and fully validate an experiment (and every planner/scenario it names)."""
    path = find_config("experiments", path_or_name)
    src = str(path)
    data = read_toml(path)
    for key in data:
        if key not in _KEYS:
            raise ConfigError(
                f"unknown experiment key; valid keys are: {', '.join(sorted(_KEYS))}",
                field=key,
                source=src,
            )

    def need(key, kind, default=None):
        val = data.get(key, default)
        if val is None:
            raise ConfigError("missing required key", field=key, source=src)
        if not isinstance(val, kind):
            raise ConfigError(
                f"expected {kind.__name__ if isinstance(kind, type) else kind}, got {val!r}",
                field=key,
                source=src,
            )
        return val

    name = need("name", str, path.stem)
    description = need("description", str, "")
    scen_ref = need("scenario", str, "paper")
    scen_path = path.parent / scen_ref
    scen_arg = scen_path if scen_ref.endswith(".toml") and scen_path.exists() else scen_ref
    overrides = need("scenario_overrides", dict, {})
    try:
        base = load_scenario(scen_arg)
        base = base.replace(**overrides) if overrides else base
    except ConfigError as exc:
        raise exc.located(src) from None
    try:
        n_seeds = as_int("seeds", seeds if seeds is not None else data.get("seeds", 20), minimum=1)
        seed_start = as_int("seed_start", data.get("seed_start", 0), minimum=0)
        n_steps = as_int(
            "steps", steps if steps is not None else data.get("steps", base.steps), minimum=1
        )
    except ConfigError as exc:
        raise exc.located(src) from None
    names = need("planners", list)
    if not names or not all(isinstance(n, str) for n in names):
        raise ConfigError("expected a non-empty list of planner names", "planners", src)
    specs = []
    for i, n in enumerate(names):
        try:
            ppath = find_config("planners", n, relative_to=path.parent)
        except ConfigError as exc:
            raise ConfigError(
                f"unknown planner {n!r}: {exc.reason}", f"planners[{i}]", src
            ) from None
        specs.append(load_planner_spec(ppath))
    if len({s.name for s in specs}) != len(specs):
        raise ConfigError("planner names must be unique", field="planners", source=src)

    sweep = need("sweep", dict, {})
    for key, vals in sweep.items():
        if not isinstance(vals, list) or not vals:
            raise ConfigError("expected a non-empty list of values", f"sweep.{key}", src)
        if key in _NOT_SWEEPABLE:
            raise ConfigError(
                "cannot be swept (steps and seeds are experiment-wide: use 'steps' / --steps)",
                field=f"sweep.{key}",
                source=src,
            )
        is_scen = key in SCENARIO_OVERRIDES
        is_opt = any(key in _option_names(s) for s in specs)
        if not (is_scen or is_opt):
            raise ConfigError(
                "sweep key is neither a scenario key nor an option of any listed planner",
                field=f"sweep.{key}",
                source=src,
            )

    rows: list[Row] = []
    seen = set()
    keys = list(sweep)
    for combo in itertools.product(*(sweep[k] for k in keys)):
        point = dict(zip(keys, combo, strict=True))
        scen_over = {k: v for k, v in point.items() if k in SCENARIO_OVERRIDES}
        try:
            scen = base.replace(**scen_over) if scen_over else base
        except ConfigError as exc:
            raise ConfigError(exc.reason, f"sweep.{exc.field}", src) from None
        for spec in specs:
            opt_over = {k: v for k, v in point.items() if k in _option_names(spec)}
            used = {**scen_over, **opt_over}
            ident = (spec.name, tuple(sorted((k, repr(v)) for k, v in used.items())))
            if ident in seen:
                continue  # this planner does not depend on the swept key
            seen.add(ident)
            row_spec = spec.with_options(**opt_over) if opt_over else spec
            horizon = row_spec.options.get("horizon", 1)
            params = {"alpha": scen.goal.alpha, "horizon": horizon, **opt_over}
            params.update({k: v for k, v in scen_over.items() if k != "alpha"})
            rows.append(
                Row(
                    row_spec,
                    scen,
                    params,
                    tuple(sorted(scen_over.items())),
                    tuple(sorted(opt_over.items())),
                )
            )

    for row in rows:  # build each planner once now: errors surface before any run starts
        row.planner.build(row.scenario)

    refs = need("reference", list, [])
    names_set = {s.name for s in specs}
    for i, ref in enumerate(refs):
        where = f"reference[{i}]"
        if not isinstance(ref, dict) or "planner" not in ref:
            raise ConfigError("expected a table with a 'planner' key", where, src)
        bad = set(ref) - {"planner", "params", *_METRICS}
        if bad:
            raise ConfigError(f"unknown keys {sorted(bad)}", where, src)
        if ref["planner"] not in names_set:
            raise ConfigError(
                f"not a planner of this experiment: {ref['planner']!r}", f"{where}.planner", src
            )
        params = ref.get("params", {})
        if not isinstance(params, dict):
            raise ConfigError("expected a table of parameter values", f"{where}.params", src)
        for k, v in params.items():
            as_number(f"{where}.params.{k}", v, src)
        for m in _METRICS:
            if m in ref:
                as_number(f"{where}.{m}", ref[m], src)
    paired = need("paired", list, [])
    pairs = []
    for i, pr in enumerate(paired):
        if not isinstance(pr, dict) or set(pr) != {"a", "b"}:
            raise ConfigError("expected a table with keys 'a' and 'b'", f"paired[{i}]", src)
        for side in ("a", "b"):
            if pr[side] not in {s.name for s in specs}:
                raise ConfigError(
                    f"not a planner of this experiment: {pr[side]!r}", f"paired[{i}].{side}", src
                )
        pairs.append((pr["a"], pr["b"]))

    return Experiment(
        name=name,
        scenario=base,
        rows=tuple(rows),
        seeds=tuple(range(seed_start, seed_start + n_seeds)),
        steps=n_steps,
        description=description,
        sweep=sweep,
        references=tuple(refs),
        paired=tuple(pairs),
        source=src,
    )


def _option_names(spec: PlannerSpec) -> set[str]:
    import dataclasses

    return {f.name for f in dataclasses.fields(planner_class(spec.type).Options)}


# -- running (see scc_opt.executors) -------------------------------------------------------
def run_experiment(
    exp: Experiment,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    executor=None,
    *,
    saved: dict[tuple[int, int], dict] | None = None,
    on_result: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run every (row, seed); returns per-run results in row-major, seed order.

    Parameters
    ----------
    exp : Experiment
        The experiment.
    workers : int
        Local worker processes (1: in this process), or the workers of the ``LocalCluster``
        that ``executor="dask"`` starts.
    progress : callable, optional
        ``progress(done, total)`` after each run.
    executor : str or Executor, optional
        ``"local"`` (default), ``"dask"`` (a ``LocalCluster``), or an
        :class:`~scc_opt.executors.Executor` such as ``DaskExecutor(scheduler=ADDRESS)``.
        The numbers do not depend on it.
    saved : dict, optional
        ``{(row, seed): result}`` of runs already done (a resumed run): not rerun.
    on_result : callable, optional
        Called with each new result as it arrives (in completion order).
    """
    from .executors import get_executor, make_specs, run_specs

    tasks = [(i, s) for i in range(len(exp.rows)) for s in exp.seeds]
    results = {t: saved[t] for t in tasks if saved and t in saved}
    todo = [t for t in tasks if t not in results]
    runner = get_executor(executor, workers=workers)
    done = len(results)

    def arrived(result: dict) -> None:
        nonlocal done
        done += 1
        if on_result is not None:
            on_result(result)
        if progress is not None:
            progress(done, len(tasks))

    results.update(run_specs(runner, make_specs(exp, todo), arrived))
    return [results[t] for t in tasks]


def _stat(values: np.ndarray) -> dict:
    n = values.size
    mean = float(values.mean())
    std = float(values.std(ddof=1)) if n > 1 else 0.0
    half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else 0.0
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half]}


def summarize(exp: Experiment, results: list[dict]) -> dict:
    """The ``summary.json`` document (see README for the schema)."""
    rows_out = []
    by_row: dict[int, list[dict]] = {}
    for r in results:
        by_row.setdefault(r["row"], []).append(r)
    for i, row in enumerate(exp.rows):
        rs = by_row[i]
        plan_ms = np.concatenate([r["plan_times"] for r in rs]) * 1e3
        solve_ms = np.concatenate([r["solve_times"] for r in rs]) * 1e3
        counts: dict[str, int] = {}
        for r in rs:
            for k, v in r["status_counts"].items():
                counts[k] = counts.get(k, 0) + v
        out = {
            "planner": row.planner.name,
            "type": row.planner.type,
            "params": row.params,
            **{m: _stat(np.array([r[m] for r in rs])) for m in _METRICS[:3]},
            "mean_subcarriers": float(np.mean([r["mean_subcarriers"] for r in rs])),
            "plan_time_ms": {
                "median": float(np.median(plan_ms)),
                "p95": float(np.percentile(plan_ms, 95)),
            },
            "solve_time_ms": {"median": float(np.median(solve_ms))},
            "status_counts": dict(sorted(counts.items())),
            "non_optimal_steps": int(
                sum(v for k, v in counts.items() if k not in OPTIMAL_STATUSES)
            ),
        }
        gaps = [r["gap_max"] for r in rs if np.isfinite(r["gap_max"])]
        if gaps:
            out["integer_gap_max"] = float(max(gaps))
            out["nodes_mean"] = float(np.mean([r["nodes_mean"] for r in rs]))
        rows_out.append(out)
    return {
        "experiment": exp.name,
        "description": exp.description,
        "scenario": exp.scenario.name,
        "seeds": list(exp.seeds),
        "steps": exp.steps,
        "rows": rows_out,
        "paired_differences": _paired(exp, results),
        "references": list(exp.references),
    }


def _paired(exp: Experiment, results: list[dict]) -> list[dict]:
    """Per-seed differences ``a - b`` of each metric, at matching scenario parameters."""
    out = []
    per_row = {}
    for r in results:
        per_row.setdefault(r["row"], {})[r["seed"]] = r
    for a, b in exp.paired:
        for ia, ra in enumerate(exp.rows):
            if ra.planner.name != a:
                continue
            for ib, rb in enumerate(exp.rows):
                if rb.planner.name != b or ra.scenario_point != rb.scenario_point:
                    continue
                oa, ob = dict(ra.swept_options), dict(rb.swept_options)
                if any(oa[k] != ob[k] for k in oa.keys() & ob.keys()):
                    continue  # both swept on this option: pair equal values only
                entry = {"a": a, "b": b, "params_a": ra.params, "params_b": rb.params}
                for m in ("control_cost", "sensing_cost", "total_cost"):
                    d = np.array([per_row[ia][s][m] - per_row[ib][s][m] for s in exp.seeds])
                    entry[m] = _stat(d)
                lo, hi = entry["total_cost"]["ci95"]
                entry["verdict"] = "a lower" if hi < 0 else ("a higher" if lo > 0 else "tie")
                out.append(entry)
    return out
