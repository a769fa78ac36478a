"""Options of the sensing rule of a planner (design.md, "Sensing rules"). TOML keys.

sensing : ``"goal-prior"`` (the paper's rule, default) | ``"coupled"`` | ``"joint"`` (the
    schedule and the trajectory planned together: planner type ``joint``, design.md, "Joint
    planning (SCP)"; the coupled-only options apply to its sensing block)
k_min, k_max : per-step subcarrier bounds (default 1 and K)
integer : ``"exact"`` | ``"round"`` | ``"relaxed"`` (default ``"round"``; coupled only)
budget : total subcarriers over the planned N measurements (coupled only); it binds each
    plan (a rolling budget): the applied k over N consecutive steps can exceed it
relaxation : ``"riccati"`` (default) | ``"clarabel"`` -- how the coupled program's
    relaxations are solved (``bound`` is the deprecated name of this key)
node_limit, time_limit_s : branch-and-bound limits of ``integer = "exact"``
sensing_tol : optimality tolerance of the integer search (absolute and relative)
deadline_ms : a bound on the whole ``plan()`` call, in milliseconds from its start (default
    None: none). With ``sensing = "coupled"`` only with ``integer = "exact"`` (the search
    returns its incumbent at the deadline); with ``sensing = "joint"`` it bounds the SCP too
channel_aware : plan each measurement's information along the planned trajectory,
    ``a_tau = a(mu_tau)`` (default: whenever the scenario's channel varies); ``false`` plans
    with the nominal constant SNR (the blind baseline). Coupled only.
epistemic : with ``channel = "learned"``, add the expected information gain about the map
    of the planned readings to the objective (design.md, "Channel-map learning"; default
    false: certainty equivalence in the map). Coupled and joint only; not with
    ``relaxation = "clarabel"`` (its conic program has no such term)
epistemic_weight : the gain's weight ``w`` >= 0 in nats (default 1: the units of the
    ambiguity term at ``beta = 1``)
map_knowledge : what the base station knows of a ``channel = "learned"`` map:
    ``"learned"`` (default: its belief, updated by every reading), ``"prior"`` (its prior,
    never updated: the no-learning baseline) or ``"oracle"`` (the true map)

The options only the coupled program reads are validated for every planner, and must stay
at their defaults with ``sensing = "goal-prior"`` (a planner accepts no option it ignores).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, fields

from ...core.errors import ConfigError
from ...core.validation import as_bool, as_choice, as_int, as_positive

__all__ = [
    "SensingOptions",
    "SENSING_RULES",
    "INTEGER_MODES",
    "RELAXATIONS",
    "COUPLED_ONLY",
    "MAX_NODES",
    "MAX_TIME_S",
    "MAP_KNOWLEDGE",
    "check_search_limits",
    "check_deadline",
    "resolve_k_max",
    "resolve_k_bounds",
]

SENSING_RULES = ("goal-prior", "coupled", "joint")
#: how the integer schedule is found, and how the relaxations are solved
INTEGER_MODES = ("relaxed", "round", "exact")
RELAXATIONS = ("riccati", "clarabel")
#: options read only by the coupled rule
COUPLED_ONLY = (
    "integer",
    "budget",
    "relaxation",
    "node_limit",
    "time_limit_s",
    "sensing_tol",
    "channel_aware",
    "deadline_ms",
    "epistemic",
    "epistemic_weight",
)
#: what the base station knows of a learned map (design.md, "Channel-map learning")
MAP_KNOWLEDGE = ("learned", "prior", "oracle")
#: largest epistemic weight accepted
MAX_EPISTEMIC_WEIGHT = 1e6
#: largest node limit and time limit accepted
MAX_NODES, MAX_TIME_S = 10**7, 3600.0


@dataclass(frozen=True)
class SensingOptions:
    """Validated sensing-rule options (see the module docstring for the keys)."""

    sensing: str = "goal-prior"
    k_min: int = 1
    k_max: int | None = None
    integer: str = "round"
    budget: int | None = None
    relaxation: str = "riccati"
    node_limit: int = 200
    time_limit_s: float = 5.0
    sensing_tol: float = 1e-7
    channel_aware: bool | None = None
    deadline_ms: float | None = None
    epistemic: bool = False
    epistemic_weight: float = 1.0
    map_knowledge: str = "learned"
    bound: str | None = None  # deprecated alias of relaxation

    def __post_init__(self):
        s = object.__setattr__
        if self.bound is not None:
            default = type(self).__dataclass_fields__["relaxation"].default
            if self.relaxation not in (default, self.bound):  # both given, and they differ
                raise ConfigError(
                    f"give 'relaxation' only ('bound' is its deprecated name; got bound ="
                    f" {self.bound!r} and relaxation = {self.relaxation!r})",
                    field="bound",
                )
            warnings.warn(
                "planner option 'bound' is deprecated; use 'relaxation'",
                FutureWarning,
                stacklevel=2,
            )
            s(self, "relaxation", self.bound)
            s(self, "bound", None)
        s(self, "sensing", as_choice("sensing", self.sensing, SENSING_RULES))
        s(self, "integer", as_choice("integer", self.integer, INTEGER_MODES))
        s(self, "relaxation", as_choice("relaxation", self.relaxation, RELAXATIONS))
        s(self, "k_min", as_int("k_min", self.k_min, minimum=1))
        if self.k_max is not None:
            s(self, "k_max", as_int("k_max", self.k_max, minimum=1))
            if self.k_max < self.k_min:
                raise ConfigError(
                    f"expected k_max >= k_min = {self.k_min}, got {self.k_max}", field="k_max"
                )
        if self.budget is not None:
            s(self, "budget", as_int("budget", self.budget, minimum=1))
        limits = check_search_limits(self.node_limit, self.time_limit_s, self.sensing_tol)
        for name, value in zip(("node_limit", "time_limit_s", "sensing_tol"), limits, strict=True):
            s(self, name, value)
        if self.channel_aware is not None:
            s(self, "channel_aware", as_bool("channel_aware", self.channel_aware))
        s(self, "deadline_ms", check_deadline(self.deadline_ms))
        s(self, "epistemic", as_bool("epistemic", self.epistemic))
        w = as_positive("epistemic_weight", self.epistemic_weight, allow_zero=True)
        if w > MAX_EPISTEMIC_WEIGHT:
            raise ConfigError(
                f"expected at most {MAX_EPISTEMIC_WEIGHT:g} nats, got {w:g}", "epistemic_weight"
            )
        s(self, "epistemic_weight", w)
        s(self, "map_knowledge", as_choice("map_knowledge", self.map_knowledge, MAP_KNOWLEDGE))
        if self.epistemic and self.relaxation == "clarabel":
            raise ConfigError(
                "not available with relaxation = 'clarabel' (the conic program has no"
                " information-gain term; use 'riccati')",
                field="epistemic",
            )
        if self.epistemic and self.map_knowledge != "learned":
            raise ConfigError(
                f"only read with map_knowledge = 'learned' (a {self.map_knowledge!r} map is"
                " not learned)",
                field="epistemic",
            )
        if self.deadline_ms is not None and self.sensing == "coupled" and self.integer != "exact":
            raise ConfigError(
                "only read with integer = 'exact' (the search it stops) or sensing = 'joint'",
                field="deadline_ms",
            )

    def replace(self, **changes) -> SensingOptions:
        """A copy with ``changes`` (keys of this class), validated again; an unknown key is
        a :class:`ConfigError` listing the valid ones."""
        valid = {f.name for f in fields(self)}
        for key in changes:
            if key not in valid:
                raise ConfigError(
                    f"unknown sensing option; valid options are: {', '.join(sorted(valid))}",
                    field=key,
                )
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(SensingOptions) if f.name != "bound")

    def sensing_options(self) -> SensingOptions:
        """The sensing part alone (for subclasses that add other options)."""
        return SensingOptions(**{n: getattr(self, n) for n in SensingOptions.field_names()})

    def check_unused(self) -> None:
        """With the goal-prior rule, every coupled-only option must be at its default."""
        if self.sensing in ("coupled", "joint"):
            return
        defaults = SensingOptions()
        for name in COUPLED_ONLY:
            if getattr(self, name) != getattr(defaults, name):
                raise ConfigError(
                    "only read with sensing = 'coupled' (the goal-prior rule ignores it)", name
                )


def check_search_limits(node_limit, time_limit_s, sensing_tol) -> tuple[int, float, float]:
    """The integer search's limits, validated: ``1 <= node_limit <= MAX_NODES``,
    ``0 < time_limit_s <= MAX_TIME_S`` (s), ``sensing_tol >= 0`` (the fleet program's
    options use the same checks)."""
    nodes = as_int("node_limit", node_limit, minimum=1, maximum=MAX_NODES)
    tl = as_positive("time_limit_s", time_limit_s)
    if tl > MAX_TIME_S:
        raise ConfigError(f"expected at most {MAX_TIME_S:g} s, got {tl:g}", "time_limit_s")
    return nodes, tl, as_positive("sensing_tol", sensing_tol, allow_zero=True)


def check_deadline(deadline_ms) -> float | None:
    """A plan's deadline ``deadline_ms``, validated: None (none) or ``0 < deadline_ms <=
    1000 * MAX_TIME_S`` (ms; the cap of the time limits). Every planner with a deadline
    (the coupled and joint planners, the fleet program) uses this check."""
    if deadline_ms is None:
        return None
    ms = as_positive("deadline_ms", deadline_ms)
    if ms > 1000.0 * MAX_TIME_S:
        raise ConfigError(
            f"expected at most {1000.0 * MAX_TIME_S:g} ms (the time-limit cap), got {ms:g}",
            "deadline_ms",
        )
    return ms


def resolve_k_max(scenario, k_min: int, k_max: int | None) -> int:
    """``k_max`` (default ``K``), checked against ``1 <= k_min <= k_max <= K``."""
    K = scenario.sensing.K
    out = K if k_max is None else k_max
    if out > K or k_min > out:
        raise ConfigError(
            f"expected 1 <= k_min <= k_max <= K = {K}, got k_min = {k_min}, k_max = {out}",
            field="k_max",
        )
    return out


def resolve_k_bounds(scenario, k_min: int, k_max: int | None, budget, horizon: int) -> int:
    """:func:`resolve_k_max`, and a budget (if any) checked against ``k_min * horizon``."""
    out = resolve_k_max(scenario, k_min, k_max)
    if budget is not None and budget < k_min * horizon:
        raise ConfigError(
            f"infeasible budget: {budget} < k_min * horizon = {k_min * horizon}",
            field="budget",
        )
    return out
