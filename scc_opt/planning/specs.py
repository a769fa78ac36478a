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

from ..core.errors import ConfigError
from ..core.resources import find_config
from ..core.tomlio import read_toml
from ..model import Fleet, Scenario
from .base import BasePlanner, PlannerOptions
from .registry import planner_class

__all__ = ["PlannerSpec", "load_planner_spec", "load_planner"]

_RESERVED = ("type", "name", "description")


@dataclass(frozen=True)
class PlannerSpec:
    """A validated, picklable planner description (type + options).

    The options are parsed once, when the spec is made (:meth:`PlannerOptions.parse`: unknown
    keys and bad values fail here, naming the file); :meth:`build` uses the parsed options.
    A spec sent to a worker process carries the raw ``options`` only and parses them again
    there, once (a plugin's option class need not be picklable).
    """

    name: str
    type: str
    options: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = "argument"

    def __post_init__(self):
        self.parsed_options  # validate now, fail early  # noqa: B018

    @property
    def planner_class(self) -> type[BasePlanner]:
        """The registered class of :attr:`type` (a built-in type or a plugin)."""
        return planner_class(self.type, self.source)

    @property
    def parsed_options(self) -> PlannerOptions:
        """The options parsed by the type's ``Options`` (computed once, then kept)."""
        parsed = self.__dict__.get("_parsed")
        if parsed is None:
            parsed = self.planner_class.Options.parse(dict(self.options), self.source)
            object.__setattr__(self, "_parsed", parsed)
        return parsed

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_parsed"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def with_options(self, **overrides) -> PlannerSpec:
        return PlannerSpec(
            self.name, self.type, {**self.options, **overrides}, self.description, self.source
        )

    def check_target(self, target) -> None:
        """Raise :class:`ConfigError` (naming this spec's file) unless the type plans for
        ``target``'s kind: a :class:`~scc_opt.model.Scenario` or a
        :class:`~scc_opt.model.Fleet` (:meth:`BasePlanner.check_target`)."""
        try:
            self.planner_class.check_target(target, self.name)
        except ConfigError as exc:
            raise exc.located(self.source) from None

    def build(self, target: Scenario | Fleet) -> BasePlanner:
        """The planner for ``target`` (a scenario, or a fleet for a fleet planner)."""
        self.check_target(target)
        try:
            return self.planner_class(target, self.parsed_options, name=self.name)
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


def load_planner(path_or_name: str | Path, scenario: Scenario | Fleet, **overrides) -> BasePlanner:
    """Build a planner from a TOML file or a shipped name, with option overrides."""
    spec = load_planner_spec(path_or_name)
    if overrides:
        spec = spec.with_options(**overrides)
    return spec.build(scenario)
