"""Planner configs: TOML files in ``planners/`` -> :class:`PlannerSpec` -> planner.

A planner file is flat TOML::

    type = "efe"                 # registered planner type (required)
    name = "efe-n10"             # optional, default: the file's stem
    description = "..."          # optional
    horizon = 10                 # every other key is an option of that type

Unknown keys are errors listing the valid options.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..model import Scenario
from ..tomlio import read_toml
from ..validation import as_path
from .base import Planner, planner_class

__all__ = ["PlannerSpec", "load_planner_spec", "load_planner", "config_dirs", "find_config"]

_RESERVED = ("type", "name", "description")


def config_dirs(kind: str) -> list[Path]:
    """Folders searched for named configs of ``kind`` (``"planners"`` or ``"experiments"``):
    ``./<kind>`` then the installed copy (see :mod:`scc_opt.resources`)."""
    from ..resources import search_dirs

    return [folder for folder, _ in search_dirs(kind)]


def find_config(kind: str, name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """Resolve a config given as a path or as a bare name (``"greedy"``)."""
    p = as_path(kind[:-1], name_or_path)
    candidates = [p]
    if relative_to is not None and not p.is_absolute():
        candidates.append(relative_to / p)
    if p.suffix != ".toml":
        stem = p.name
        if relative_to is not None:
            candidates.append(relative_to.parent / kind / f"{stem}.toml")
            candidates.append(relative_to / f"{stem}.toml")
        candidates += [d / f"{stem}.toml" for d in config_dirs(kind)]
    for c in candidates:
        if c.is_file():
            return c
    known = sorted({f.stem for d in config_dirs(kind) if d.is_dir() for f in d.glob("*.toml")})
    raise ConfigError(
        f"no such {kind[:-1]} file or name; known names: {', '.join(known) or '(none)'}",
        source=str(name_or_path),
    )


@dataclass(frozen=True)
class PlannerSpec:
    """A validated, picklable planner description (type + options)."""

    name: str
    type: str
    options: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = "argument"

    def __post_init__(self):
        cls = planner_class(self.type, self.source)
        cls.Options.parse(dict(self.options), self.source)  # validate now, fail early

    def with_options(self, **overrides) -> PlannerSpec:
        return PlannerSpec(
            self.name, self.type, {**self.options, **overrides}, self.description, self.source
        )

    def build(self, scenario: Scenario) -> Planner:
        from ..fleet import Fleet
        from .fleet.planners import FLEET_TYPES, is_fleet_type

        if isinstance(scenario, Fleet) and not is_fleet_type(self.type):
            raise ConfigError(
                f"planner {self.name!r} (type {self.type!r}) plans one UAV; a fleet needs a"
                f" fleet planner (type {' / '.join(FLEET_TYPES)}, e.g. fleet-coupled), whose"
                " 'control' names the UAVs' planner",
                field="planner",
                source=self.source,
            )
        cls = planner_class(self.type, self.source)
        opts = cls.Options.parse(dict(self.options), self.source)
        try:
            return cls(scenario, opts, name=self.name)
        except ConfigError as exc:
            raise exc.located(self.source) from None


def load_planner_spec(path_or_name: str | Path, relative_to: Path | None = None) -> PlannerSpec:
    """Read and validate a planner TOML (a path, or a name from ``planners/``)."""
    path = find_config("planners", path_or_name, relative_to)
    data = read_toml(path)
    if "type" not in data:
        raise ConfigError("missing required key 'type'", field="type", source=str(path))
    ptype = data.pop("type")
    if not isinstance(ptype, str):
        raise ConfigError(f"expected a string, got {ptype!r}", field="type", source=str(path))
    name = data.pop("name", path.stem)
    desc = data.pop("description", "")
    for key, val in (("name", name), ("description", desc)):
        if not isinstance(val, str):
            raise ConfigError(f"expected a string, got {val!r}", field=key, source=str(path))
    return PlannerSpec(name=name, type=ptype, options=data, description=desc, source=str(path))


def load_planner(path_or_name: str | Path, scenario: Scenario, **overrides) -> Planner:
    """Build a planner from a TOML file or a shipped name, with option overrides."""
    spec = load_planner_spec(path_or_name)
    if overrides:
        spec = spec.with_options(**overrides)
    return spec.build(scenario)
