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
    flights = 5                          # optional (default 1): consecutive flights of one
                                         #   base station per seed; its map belief carries
                                         #   over (design.md, "Channel-map learning")
    [[closure]]                          # optional, with flights: (J_blind - J_learned) /
    learned = "joint-learned"            #   (J_blind - J_oracle) per flight
    blind = "joint-prior"
    oracle = "joint-oracle"

Runs are independent given their seed, so the numbers do not depend on the
number of worker processes; results are aggregated in row/seed order.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..core.resources import find_config
from ..core.tomlio import read_toml
from ..core.validation import (
    MAX_ROWS,
    MAX_SEED,
    MAX_SEEDS,
    MAX_STEPS,
    MAX_TOTAL_STEPS,
    as_finite,
    as_int,
    as_name,
    as_path,
    as_str,
    fmt_limit,
    short_repr,
)
from ..model import (
    SCENARIO_NAMES,
    SCENARIO_OVERRIDES,
    Fleet,
    Scenario,
    load_scenario,
    resolve_paths,
)
from ..model.fleet import FLEET_SWEEP_KEYS, fleet_from_dict, load_fleet
from ..planning.registry import planner_class
from ..planning.specs import PlannerSpec, load_planner_spec
from ..simulation.single import MAX_FLIGHTS

__all__ = ["Experiment", "Row", "load_experiment", "METRICS"]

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
    "fleet",
    "flights",
    "closure",
}
#: The per-run metrics a summary and a reference row speak of.
METRICS = ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers")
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
    flights: int = 1
    closure: tuple[dict, ...] = ()

    @property
    def is_fleet(self) -> bool:
        """Whether the experiment flies a fleet (a ``fleet`` key) rather than one UAV."""
        return isinstance(self.scenario, Fleet)

    @property
    def tasks(self) -> list[tuple[int, int]]:
        """Every ``(row, seed)`` run, row-major then in seed order (the order of results)."""
        return [(i, s) for i in range(len(self.rows)) for s in self.seeds]


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def load_experiment(
    path_or_name: str | Path, seeds: int | None = None, steps: int | None = None
) -> Experiment:
    """Read and fully validate an experiment (and every planner/scenario it names).

    Parameters
    ----------
    path_or_name : str or Path
        An experiment TOML file, or the name of one in ``experiments/``.
    seeds, steps : int, optional
        Override the file's ``seeds`` / ``steps`` (the file's values are still
        validated).

    Returns
    -------
    Experiment
        With every planner already built once for its scenario, so that any
        error surfaces before a run starts.

    Raises
    ------
    ConfigError
        Naming the file and the field. Sizes are capped: ``seeds <= MAX_SEEDS``,
        ``steps <= MAX_STEPS``, at most ``MAX_ROWS`` rows (planners x sweep
        points) and ``rows x seeds x steps <= MAX_TOTAL_STEPS``.
    """
    as_path(None, path_or_name)
    path = find_config("experiments", path_or_name)
    src = str(path)
    data = read_toml(path)
    top = _parse_top(data, path, src)
    base = _parse_scenario(data, path, src)
    seed_values, n_steps = _parse_sizes(data, src, base, seeds, steps)
    specs = _parse_planners(data, path, src)
    _check_fleet_planners(base, specs, src)
    sweep = _parse_sweep(data, src, specs, base)
    names = [s.name for s in specs]
    refs = _parse_references(data, src, names)
    pairs = _parse_paired(data, src, names)
    flights = _located(
        as_int, "flights", data.get("flights", 1), source=src, minimum=1, maximum=MAX_FLIGHTS
    )
    if flights > 1 and isinstance(base, Fleet):
        raise ConfigError("not available for a fleet (one UAV's base station only)", "flights", src)
    closure = _parse_closure(data, src, names, flights)
    rows = _build_rows(base, specs, sweep, src)
    total = len(rows) * len(seed_values) * n_steps * flights
    if total > MAX_TOTAL_STEPS:
        raise ConfigError(
            f"{len(rows)} rows x {len(seed_values)} seeds x {n_steps} steps x {flights} flights"
            f" = {total} steps; the limit is {fmt_limit(MAX_TOTAL_STEPS)} (use fewer seeds,"
            " steps, flights or sweep points)",
            field="steps",
            source=src,
        )
    for row in rows:  # build each planner once now: errors surface before any run starts
        row.planner.build(row.scenario)
    return Experiment(
        name=top["name"],
        scenario=base,
        rows=tuple(rows),
        seeds=seed_values,
        steps=n_steps,
        description=top["description"],
        sweep=sweep,
        references=refs,
        paired=pairs,
        source=src,
        flights=flights,
        closure=closure,
    )


def _located(fn, *args, source: str, **kwargs):
    """Call a validator, attributing its ConfigError to ``source``."""
    try:
        return fn(*args, **kwargs)
    except ConfigError as exc:
        raise exc.located(source) from None


def _table(data: dict, key: str, src: str, default):
    """``data[key]`` if it is a TOML table (dict), else a ConfigError."""
    val = data.get(key, default)
    if not isinstance(val, dict):
        raise ConfigError(f"expected a table, got {short_repr(val)}", field=key, source=src)
    return val


def _array(data: dict, key: str, src: str, default):
    """``data[key]`` if it is a TOML array (list), else a ConfigError."""
    val = data.get(key, default)
    if not isinstance(val, list):
        raise ConfigError(f"expected a list, got {short_repr(val)}", field=key, source=src)
    return val


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except (OSError, ValueError):
        return False


def _parse_top(data: dict, path: Path, src: str) -> dict[str, Any]:
    """Unknown keys, ``name`` (a plain name: it names the results folder), ``description``."""
    for key in data:
        if key not in _KEYS:
            raise ConfigError(
                f"unknown experiment key; valid keys are: {', '.join(sorted(_KEYS))}",
                field=key,
                source=src,
            )
    return {
        "name": _located(as_name, "name", data.get("name", path.stem), source=src),
        "description": _located(as_str, "description", data.get("description", ""), source=src),
    }


def _parse_scenario(data: dict, path: Path, src: str) -> Scenario:
    """``scenario`` (a name, or a TOML path relative to the experiment) and its overrides;
    or ``fleet`` (a :class:`~scc_opt.model.fleet.Fleet`, design.md "Fleet")."""
    if "fleet" in data:
        return _parse_fleet(data, path, src)
    ref = _located(as_str, "scenario", data.get("scenario", "paper"), source=src, max_len=4095)
    overrides = resolve_paths(_table(data, "scenario_overrides", src, {}), path.parent)
    try:
        if ref in SCENARIO_NAMES:
            arg: str | Path = ref
        else:
            as_path("scenario", ref)
            rel = path.parent / ref
            arg = rel if ref.endswith(".toml") and _exists(rel) else ref
        base = load_scenario(arg)
    except ConfigError as exc:
        if exc.source and exc.source != src:  # the scenario file's own error, via this field
            raise ConfigError(str(exc), field="scenario", source=src) from None
        raise exc.located(src) from None
    try:
        return base.replace(**overrides) if overrides else base
    except ConfigError as exc:
        raise exc.located(src) from None


def _parse_fleet(data: dict, path: Path, src: str):
    """``fleet``: a fleet file (name or path relative to the experiment) or an inline
    ``[fleet]`` table with ``[[fleet.uav]]`` entries; ``scenario_overrides`` are shared."""
    if "scenario" in data:
        raise ConfigError("give either 'scenario' or 'fleet', not both", "scenario", src)
    ref = data["fleet"]
    if isinstance(ref, dict):
        try:
            fleet = fleet_from_dict(ref, src, default_name=path.stem, base_dir=path.parent)
        except ConfigError as exc:
            field = f"fleet.{exc.field}" if exc.field else "fleet"
            raise ConfigError(exc.reason, field, src) from None
    elif isinstance(ref, str):
        ref = _located(as_str, "fleet", ref, source=src, max_len=4095)
        as_path("fleet", ref, source=src)
        rel = path.parent / ref
        try:
            fleet = load_fleet(rel if ref.endswith(".toml") and _exists(rel) else ref)
        except ConfigError as exc:
            raise ConfigError(str(exc), field="fleet", source=src) from None
    else:
        raise ConfigError(f"expected a table or a file name, got {short_repr(ref)}", "fleet", src)
    overrides = _table(data, "scenario_overrides", src, {})
    try:
        return fleet.replace(**overrides) if overrides else fleet
    except ConfigError as exc:
        raise ConfigError(exc.reason, f"scenario_overrides.{exc.field}", src) from None


def _check_fleet_planners(base, specs: list[PlannerSpec], src: str) -> None:
    """Fleet planners in fleet experiments only, and only fleet planners there
    (:meth:`PlannerSpec.check_target`), reported with the planner's index."""
    for i, spec in enumerate(specs):
        try:
            spec.check_target(base)
        except ConfigError as exc:
            raise ConfigError(exc.reason, f"planners[{i}]", src) from None


def _scenario_keys(base) -> set[str]:
    """Keys a sweep point applies to the scenario (or fleet) of a row."""
    keys = set(SCENARIO_OVERRIDES)
    return keys | set(FLEET_SWEEP_KEYS) if isinstance(base, Fleet) else keys


def _parse_sizes(
    data: dict, src: str, base: Scenario, seeds: int | None, steps: int | None
) -> tuple[tuple[int, ...], int]:
    """``seeds``, ``seed_start``, ``steps`` (the file's values even when overridden)."""

    def n_seeds(value, source):
        return _located(as_int, "seeds", value, source=source, minimum=1, maximum=MAX_SEEDS)

    def n_steps(value, source):
        return _located(as_int, "steps", value, source=source, minimum=1, maximum=MAX_STEPS)

    file_seeds = n_seeds(data.get("seeds", 20), src)
    file_steps = n_steps(data.get("steps", base.steps), src)
    count = file_seeds if seeds is None else n_seeds(seeds, "argument")
    n = file_steps if steps is None else n_steps(steps, "argument")
    start = _located(
        as_int, "seed_start", data.get("seed_start", 0), source=src, minimum=0, maximum=MAX_SEED
    )
    if start + count - 1 > MAX_SEED:
        raise ConfigError(
            f"the last seed, seed_start + seeds - 1 = {start + count - 1}, exceeds"
            f" {fmt_limit(MAX_SEED)}",
            field="seed_start",
            source=src,
        )
    return tuple(range(start, start + count)), n


def _parse_planners(data: dict, path: Path, src: str) -> list[PlannerSpec]:
    """``planners``: a non-empty list of planner names or paths, with unique names."""
    if "planners" not in data:
        raise ConfigError("missing required key", field="planners", source=src)
    names = _array(data, "planners", src, None)
    if not names or not all(isinstance(n, str) and n for n in names):
        raise ConfigError("expected a non-empty list of planner names", "planners", src)
    specs = []
    for i, n in enumerate(names):
        where = f"planners[{i}]"
        try:
            as_path(where, n)
            ppath = find_config("planners", n, relative_to=path.parent)
        except ConfigError as exc:
            raise ConfigError(f"unknown planner {n!r}: {exc.reason}", where, src) from None
        except OSError as exc:
            raise ConfigError(f"cannot look up planner {n!r}: {exc.strerror}", where, src) from None
        specs.append(load_planner_spec(ppath))
    if len({s.name for s in specs}) != len(specs):
        raise ConfigError("planner names must be unique", field="planners", source=src)
    return specs


def _parse_sweep(data: dict, src: str, specs: list[PlannerSpec], base=None) -> dict[str, list]:
    """``[sweep]``: key = non-empty list; scenario keys or options of a listed planner."""
    sweep = _table(data, "sweep", src, {})
    points = 1
    for key, vals in sweep.items():
        if not isinstance(vals, list) or not vals:
            raise ConfigError("expected a non-empty list of values", f"sweep.{key}", src)
        if key in _NOT_SWEEPABLE:
            raise ConfigError(
                "cannot be swept (steps and seeds are experiment-wide: use 'steps' / --steps)",
                field=f"sweep.{key}",
                source=src,
            )
        is_scen = key in _scenario_keys(base)
        is_opt = any(key in _option_names(s) for s in specs)
        if not (is_scen or is_opt):
            raise ConfigError(
                "sweep key is neither a scenario key nor an option of any listed planner",
                field=f"sweep.{key}",
                source=src,
            )
        points *= len(vals)
        if points > MAX_ROWS:
            raise ConfigError(
                f"the sweep has more than {MAX_ROWS} points (the limit of rows)",
                field=f"sweep.{key}",
                source=src,
            )
    return sweep


def _build_rows(
    base: Scenario, specs: list[PlannerSpec], sweep: dict[str, list], src: str
) -> list[Row]:
    """One row per planner and sweep point it depends on (at most ``MAX_ROWS``)."""
    rows: list[Row] = []
    seen = set()
    keys = list(sweep)
    scen_keys = _scenario_keys(base)
    for combo in itertools.product(*(sweep[k] for k in keys)):
        point = dict(zip(keys, combo, strict=True))
        # the values as written name the row (params, pairing, the fingerprint: the same
        # whatever the folder the experiment is run from); paths resolve for the scenario
        scen_over = {k: v for k, v in point.items() if k in scen_keys}
        try:
            resolved = resolve_paths(scen_over, Path(src).parent)
            scen = base.replace(**resolved) if scen_over else base
        except ConfigError as exc:
            field = f"sweep.{exc.field}" if exc.field else "sweep"
            raise ConfigError(exc.reason, field, src) from None
        for spec in specs:
            opt_over = {k: v for k, v in point.items() if k in _option_names(spec)}
            used = {**scen_over, **opt_over}
            ident = (spec.name, tuple(sorted((k, repr(v)) for k, v in used.items())))
            if ident in seen:
                continue  # this planner does not depend on the swept key
            seen.add(ident)
            if len(rows) == MAX_ROWS:
                raise ConfigError(
                    f"more than {MAX_ROWS} rows (planners x sweep points)", "sweep", src
                )
            row_spec = spec.with_options(**opt_over) if opt_over else spec
            horizon = row_spec.options.get("horizon", 1)
            params = {"alpha": scen.goal.alpha, "horizon": horizon, **opt_over}
            if isinstance(scen, Fleet):  # a fleet: its size and budget, no horizon
                params = {"alpha": scen.goal.alpha, "uavs": scen.M, **opt_over}
                params["slot_budget"] = scen.slot_budget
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
    return rows


def _planner_name(value, field: str, src: str, names: list[str]) -> str:
    if not isinstance(value, str) or value not in names:
        raise ConfigError(f"not a planner of this experiment: {short_repr(value)}", field, src)
    return value


def _parse_references(data: dict, src: str, names: list[str]) -> tuple[dict, ...]:
    """``[[reference]]``: a planner of the experiment, numeric params and metrics."""
    refs = _array(data, "reference", src, [])
    for i, ref in enumerate(refs):
        where = f"reference[{i}]"
        if not isinstance(ref, dict) or "planner" not in ref:
            raise ConfigError("expected a table with a 'planner' key", where, src)
        bad = set(ref) - {"planner", "params", *METRICS}
        if bad:
            raise ConfigError(f"unknown keys {sorted(bad)}", where, src)
        _planner_name(ref["planner"], f"{where}.planner", src, names)
        params = ref.get("params", {})
        if not isinstance(params, dict):
            raise ConfigError("expected a table of parameter values", f"{where}.params", src)
        for k, v in params.items():
            as_number(f"{where}.params.{k}", v, src)
        for m in METRICS:
            if m in ref:
                as_number(f"{where}.{m}", ref[m], src)
    return tuple(refs)


def _parse_paired(data: dict, src: str, names: list[str]) -> tuple[tuple[str, str], ...]:
    """``[[paired]]``: tables with exactly the keys ``a`` and ``b``, both planners."""
    pairs = []
    for i, pr in enumerate(_array(data, "paired", src, [])):
        if not isinstance(pr, dict) or set(pr) != {"a", "b"}:
            raise ConfigError("expected a table with keys 'a' and 'b'", f"paired[{i}]", src)
        a, b = (_planner_name(pr[k], f"paired[{i}].{k}", src, names) for k in ("a", "b"))
        pairs.append((a, b))
    return tuple(pairs)


def _parse_closure(data: dict, src: str, names: list[str], flights: int) -> tuple[dict, ...]:
    """``[[closure]]``: tables with exactly ``learned``, ``blind`` and ``oracle``, planners of
    the experiment (the closure of each flight is in summary.json)."""
    out = []
    keys = {"learned", "blind", "oracle"}
    for i, tb in enumerate(_array(data, "closure", src, [])):
        if not isinstance(tb, dict) or set(tb) != keys:
            raise ConfigError(
                "expected a table with keys 'learned', 'blind' and 'oracle'", f"closure[{i}]", src
            )
        out.append({k: _planner_name(tb[k], f"closure[{i}].{k}", src, names) for k in sorted(keys)})
    return tuple(out)


def _option_names(spec: PlannerSpec) -> set[str]:
    return {f.name for f in dataclasses.fields(planner_class(spec.type).Options)}
