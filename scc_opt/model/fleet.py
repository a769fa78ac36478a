r"""A fleet: several UAVs sensed by one base station over the same K subcarriers.

design.md, section "Fleet". A fleet is ``M`` scenarios that share the sensing model's
subcarriers: in every slot the allocation ``k_t = (k_{1,t}, .., k_{M,t})`` must satisfy

.. math::

    \sum_{i=1}^M k_{i,t} \le b \quad (b = \text{slot\_budget}, \text{ default } K),
    \qquad k_{i,t} \in \{1..K\} \ \text{or, with allow\_skip, } \{0..K\},

where ``k_{i,t} = 0`` means UAV ``i`` is not measured in slot ``t`` (no Kalman update,
zero sensing cost). The total cost is the sum of the UAVs' costs.

Fleet file (flat TOML; unknown keys are errors)::

    name = "fleet-4"            # optional, default: the file's stem
    base = "paper"              # the shared scenario ("paper", "paper-as-written")
    alpha = 1e-3                # any flat scenario key: shared by every UAV
    slot_budget = 64            # subcarriers per slot shared by all UAVs (default K)
    allow_skip = false          # k = 0 allowed (UAV not measured in that slot)
    [[uav]]
    name = "nominal"
    [[uav]]
    name = "windy"
    Q = [4e-2, 4e-3, 4e-2, 4e-3]   # any flat scenario key except K, dt and steps

Each ``[[uav]]`` entry accepts every key of :data:`~scc_opt.model.SCENARIO_OVERRIDES`
(applied with :meth:`~scc_opt.model.Scenario.replace` on top of the shared scenario), so
model keys added there (a channel, say) work per UAV with no change here. ``K``, ``dt``
and ``steps`` are the fleet's: the UAVs share the slots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..core.resources import config_dirs
from ..core.tomlio import read_toml
from ..core.validation import as_bool, as_int, as_name, as_path, short_repr
from .scenario import SCENARIO_NAMES, SCENARIO_OVERRIDES, Scenario, load_scenario, resolve_paths

__all__ = [
    "Fleet",
    "load_fleet",
    "fleet_from_dict",
    "FLEET_KEYS",
    "FLEET_SWEEP_KEYS",
    "SHARED_ONLY",
    "MAX_UAVS",
]

#: keys of a fleet file besides the flat scenario keys
FLEET_KEYS = ("name", "base", "slot_budget", "allow_skip", "uav", "description")
#: fleet keys an experiment can sweep or override besides the shared scenario keys
FLEET_SWEEP_KEYS = ("slot_budget", "allow_skip", "uavs")
#: scenario keys a UAV entry may not override (the fleet shares its slots)
SHARED_ONLY = ("K", "dt", "steps")
#: most UAVs in one fleet
MAX_UAVS = 64


def _uav_defaults(overrides: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in overrides.items() if k != "name"}


@dataclass(frozen=True, eq=False)
class Fleet:
    """``M`` UAVs sharing one base station's subcarriers (design.md, "Fleet").

    Parameters
    ----------
    name : str
    base : Scenario
        The shared scenario (the fleet's sensing model, ``K``, ``dt``, ``steps``).
    uav_overrides : tuple of dict
        Per-UAV flat scenario overrides (``name`` is the UAV's name), applied on ``base``.
    slot_budget : int, optional
        ``b`` in ``sum_i k_{i,t} <= b``; default ``K``. At least ``M`` without
        ``allow_skip``, at least 1 with it.
    allow_skip : bool
        ``k_{i,t} = 0`` allowed.

    Attributes
    ----------
    uavs : tuple of Scenario
        The UAVs' scenarios, shape (M,).
    uav_names : tuple of str
    """

    name: str
    base: Scenario
    uav_overrides: tuple
    slot_budget: int | None = None
    allow_skip: bool = False
    uavs: tuple = field(init=False)
    uav_names: tuple = field(init=False)
    budget_is_default: bool = field(init=False)

    def __post_init__(self):
        s = object.__setattr__
        s(self, "name", as_name("name", self.name))
        if not isinstance(self.base, Scenario):
            raise ConfigError(f"expected a Scenario, got {short_repr(self.base)}", "base")
        raw = self.uav_overrides
        if not isinstance(raw, list | tuple) or not all(isinstance(o, dict) for o in raw):
            raise ConfigError(f"expected a list of [[uav]] tables, got {short_repr(raw)}", "uav")
        ov = tuple(dict(o) for o in raw)
        if not 1 <= len(ov) <= MAX_UAVS:
            raise ConfigError(f"expected 1..{MAX_UAVS} [[uav]] entries, got {len(ov)}", "uav")
        uavs, names = [], []
        for i, o in enumerate(ov):
            where = f"uav[{i}]"
            for key in o:
                if key in SHARED_ONLY:
                    raise ConfigError(
                        "shared by the fleet (the UAVs share the slots); set it at top level",
                        f"{where}.{key}",
                    )
                if key not in SCENARIO_OVERRIDES:
                    raise ConfigError(
                        "unknown scenario key; expected one of"
                        f" {', '.join(sorted(set(SCENARIO_OVERRIDES) - set(SHARED_ONLY)))}",
                        f"{where}.{key}",
                    )
            nm = o.get("name", f"uav{i}")
            nm = as_name(f"{where}.name", nm)
            if nm in names:
                raise ConfigError(f"UAV names must be unique ({nm!r} twice)", f"{where}.name")
            try:
                uavs.append(self.base.replace(**{**_uav_defaults(o), "name": nm}))
            except ConfigError as exc:
                # a file the entry names (a channel map) keeps its name in the message
                reason = f"{exc.source}: {exc.reason}" if exc.source else exc.reason
                raise ConfigError(reason, f"{where}.{exc.field or ''}".rstrip(".")) from None
            names.append(nm)
        for i, sc in enumerate(uavs):  # the fault model and the gate are single-UAV only
            sens = sc.sensing
            for key, on in (
                ("dropout_prob", sens.dropout_prob > 0),
                ("outlier_prob", sens.outlier_prob > 0),
                ("gate_prob", sc.gate_prob is not None),
                ("channel", sens.channel == "learned"),
            ):
                if on:
                    where = key if key not in ov[i] else f"uav[{i}].{key}"
                    raise ConfigError(
                        "the fault model, the innovation gate and a learned channel map are"
                        ' not supported by the fleet loop (design.md, "Fleet"); leave it at'
                        " its default",
                        where,
                    )
        s(self, "uav_overrides", ov)
        s(self, "uavs", tuple(uavs))
        s(self, "uav_names", tuple(names))
        K, M = self.base.sensing.K, len(uavs)
        self_budget_none = self.slot_budget is None
        b = K if self.slot_budget is None else self.slot_budget
        s(self, "allow_skip", as_bool("allow_skip", self.allow_skip))
        lo = 1 if self.allow_skip else M
        b = as_int("slot_budget", b, minimum=1, maximum=M * K)
        if b < lo:
            raise ConfigError(
                f"infeasible: every UAV needs at least one subcarrier per slot without"
                f" allow_skip, so expected >= {M} UAVs, got {b}",
                "slot_budget",
            )
        s(self, "slot_budget", b)
        s(self, "budget_is_default", self_budget_none)

    @property
    def M(self) -> int:
        """Number of UAVs."""
        return len(self.uavs)

    @property
    def K(self) -> int:
        return self.base.sensing.K

    @property
    def steps(self) -> int:
        return self.base.steps

    @property
    def k_min(self) -> int:
        """Least subcarriers of a UAV in a slot: 0 with ``allow_skip``, else 1."""
        return 0 if self.allow_skip else 1

    def replace(self, **overrides) -> Fleet:
        """A copy with shared flat scenario keys, ``slot_budget``, ``allow_skip`` or
        ``uavs`` (keep the first ``uavs`` UAVs) replaced. An explicit ``slot_budget``
        stays; a default one follows ``K``."""
        name = overrides.pop("name", self.name)  # the fleet's (and its shared scenario's)
        scen = {k: v for k, v in overrides.items() if k in SCENARIO_OVERRIDES}
        if name != self.name:
            scen["name"] = name
        rest = {k: v for k, v in overrides.items() if k not in SCENARIO_OVERRIDES}
        for key in rest:
            if key not in ("slot_budget", "allow_skip", "uavs"):
                raise ConfigError(
                    "unknown fleet key; expected a scenario key, slot_budget, allow_skip or uavs",
                    field=key,
                )
        base = self.base.replace(**scen) if scen else self.base
        uav_ov = self.uav_overrides
        if "uavs" in rest:
            n = as_int("uavs", rest["uavs"], minimum=1, maximum=len(uav_ov))
            uav_ov = uav_ov[:n]
        return Fleet(
            name=name,
            base=base,
            uav_overrides=uav_ov,
            slot_budget=rest.get(
                "slot_budget", None if self.budget_is_default else self.slot_budget
            ),
            allow_skip=rest.get("allow_skip", self.allow_skip),
        )

    @property
    def goal(self):
        """The shared scenario's goal prior (``alpha``, ``beta``; UAVs may override
        ``Q_goal`` and ``R_goal``)."""
        return self.base.goal

    @property
    def dynamics(self):
        """The shared scenario's dynamics (``dt``; UAVs may override ``Q``)."""
        return self.base.dynamics

    @property
    def sensing(self):
        return self.base.sensing

    @property
    def scenario(self) -> Scenario:
        """The shared scenario (what an experiment reports as its scenario)."""
        return self.base


def fleet_from_dict(
    data: dict, source: str, default_name: str = "fleet", base_dir: Path | None = None
) -> Fleet:
    """A :class:`Fleet` from a parsed fleet table (module docstring); errors name
    ``source`` and the field. Relative file paths (``channel_map``), shared or per UAV,
    are taken relative to ``base_dir`` (the folder of the file holding the table)."""
    if not isinstance(data, dict):
        raise ConfigError(f"expected a table, got {short_repr(data)}", "fleet", source)
    data = resolve_paths(dict(data), base_dir)
    if isinstance(data.get("uav"), list):
        data["uav"] = [
            resolve_paths(u, base_dir) if isinstance(u, dict) else u for u in data["uav"]
        ]
    for key in data:
        if key not in FLEET_KEYS and key not in SCENARIO_OVERRIDES:
            raise ConfigError(
                "unknown fleet key; expected a scenario key or one of"
                f" {', '.join(sorted(FLEET_KEYS))}",
                key,
                source,
            )
    base_name = data.pop("base", "paper")
    if not isinstance(base_name, str) or base_name not in SCENARIO_NAMES:
        raise ConfigError(
            f"expected one of {', '.join(SCENARIO_NAMES)}, got {short_repr(base_name)}",
            "base",
            source,
        )
    uav = data.pop("uav", None)
    if not isinstance(uav, list) or not uav or not all(isinstance(u, dict) for u in uav):
        raise ConfigError("expected one or more [[uav]] tables", "uav", source)
    name = data.pop("name", default_name)
    desc = data.pop("description", "")
    if not isinstance(desc, str) or len(desc) > 10_000:
        raise ConfigError(
            f"expected a text of at most 10000 characters, got {short_repr(desc)}",
            "description",
            source,
        )
    budget = data.pop("slot_budget", None)
    skip = data.pop("allow_skip", False)
    try:
        base = load_scenario(base_name, **data) if data else load_scenario(base_name)
    except ConfigError as exc:
        raise ConfigError(exc.reason, exc.field, source) from None
    if data.get("name") is None:
        base = base.replace(name=str(name)) if isinstance(name, str) else base
    try:
        return Fleet(name, base, tuple(uav), budget, skip)
    except ConfigError as exc:
        raise ConfigError(exc.reason, exc.field, source) from None


def _find_fleet(name_or_path) -> Path:
    p = as_path("fleet", name_or_path)
    if p.is_file():
        return p
    if p.exists():  # a folder or a device: not "no such file"
        raise ConfigError("not a regular file (a fleet file is a TOML file)", source=str(p))
    if p.suffix != ".toml":
        for d in config_dirs("experiments"):
            c = d / "fleets" / f"{p.name}.toml"
            if c.is_file():
                return c
    raise ConfigError(
        "no such fleet file or name (names resolve to experiments/fleets/<name>.toml)",
        source=str(name_or_path),
    )


def load_fleet(name_or_path: str | Path, **overrides) -> Fleet:
    """Load a fleet file (a path, or a name in ``experiments/fleets/``) with overrides.

    Parameters
    ----------
    name_or_path : str or Path
    **overrides
        Shared flat scenario keys, ``slot_budget``, ``allow_skip``, ``uavs``
        (:meth:`Fleet.replace`).

    Raises
    ------
    ConfigError
        Naming the file and the field.
    """
    path = _find_fleet(name_or_path)
    fleet = fleet_from_dict(
        read_toml(path), str(path), default_name=path.stem, base_dir=path.parent
    )
    if overrides:
        try:
            return fleet.replace(**overrides)
        except ConfigError as exc:
            raise exc.located("argument") from None
    return fleet
