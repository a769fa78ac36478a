"""The planner registry: planner types by name, built in or from other packages.

Built-in planner modules register their classes with :func:`register`; user planners
(plugins) extend the registry without forking scc_opt.

A planner TOML names its type in one of three ways::

    type = "efe"                          # a built-in type (scc-opt list)
    type = "my-planner"                   # an entry point of group "scc_opt.planners"
    type = "my_package.planners:MyPlanner"  # a class, imported from the Python path

An entry point is declared by the user's package, e.g. in its ``pyproject.toml``::

    [project.entry-points."scc_opt.planners"]
    my-planner = "my_package.planners:MyPlanner"

The class must subclass :class:`scc_opt.Planner` (one UAV: ``plan(belief, step) -> Plan``)
or :class:`scc_opt.planning.fleet.FleetPlanner` (a fleet: ``allocate(beliefs, plans, step)``),
which declare what it plans for (``plans_for``), implement ``plan(belief, step) -> Plan``
and have an ``Options`` dataclass subclassing :class:`scc_opt.PlannerOptions` (the keys of
the planner TOML besides ``type``, ``name`` and ``description``). A plugin that cannot be
imported, is not such a class, or rejects its options raises :class:`ConfigError` naming the
plugin (the CLI prints it on one line and exits with code 2). In the loop, a plugin's
``plan`` or ``reset`` that raises (or calls ``sys.exit``), or a ``plan`` that returns
anything but a :class:`~scc_opt.Plan` with a finite ``u`` and integer ``k`` in range
(:meth:`~scc_opt.Planner.checked`), raises :class:`~scc_opt.core.errors.PlanningError` naming the
plugin and the step: the run stops with exit 2, nothing written. Ctrl-C passes through.

Built-in type names take precedence over entry points of the same name.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import inspect
import re
from typing import Any

from ..core.errors import ConfigError, PlanningError
from .base import PLANS_FOR, BasePlanner, Plan, PlannerOptions

__all__ = [
    "GROUP",
    "register",
    "planner_types",
    "planner_class",
    "entry_point_types",
    "load_planner_type",
    "plugin_source_files",
]

#: The entry-point group that user packages register planner types in.
GROUP = "scc_opt.planners"

_REF = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_CACHE: dict[str, type[BasePlanner]] = {}


_REGISTRY: dict[str, type[BasePlanner]] = {}


def register(cls: type[BasePlanner]) -> type[BasePlanner]:
    """Class decorator: make a planner available under ``cls.type_name``."""
    _REGISTRY[cls.type_name] = cls
    return cls


def planner_types(plans_for: str | None = None) -> list[str]:
    """Names of the registered planner types (those planning for ``"uav"`` or ``"fleet"``
    only, if given)."""
    return sorted(n for n, c in _REGISTRY.items() if plans_for in (None, c.plans_for))


def planner_class(type_name: str, source: str | None = None) -> type[BasePlanner]:
    """The planner class of ``type_name``: a registered built-in type, else a user planner
    (an entry point, or ``"package.module:Class"``) loaded by :func:`load_planner_type`."""
    if type_name not in _REGISTRY:  # user planners: entry points or "package.module:Class"
        return load_planner_type(type_name, source)
    return _REGISTRY[type_name]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _entry_points() -> dict[str, list[importlib.metadata.EntryPoint]]:
    out: dict[str, list[importlib.metadata.EntryPoint]] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        eps = out.setdefault(ep.name, [])
        if all(e.value != ep.value for e in eps):
            eps.append(ep)
    return out


def entry_point_types() -> list[tuple[str, str]]:
    """Planner types registered in the ``scc_opt.planners`` entry-point group.

    Returns
    -------
    list of (str, str)
        ``(name, "package.module:ClassName")`` pairs, sorted by name.
    """
    return sorted((name, eps[0].value) for name, eps in _entry_points().items())


def _import_ref(ref: str, label: str, source: str | None) -> Any:
    module_name, _, attr = ref.partition(":")
    importlib.invalidate_caches()  # the plugin may have been written after start-up
    try:
        obj: Any = importlib.import_module(module_name)
    except (Exception, SystemExit) as exc:  # a module that exits on import is broken too
        raise ConfigError(
            f"{label}: cannot import module {module_name!r} ({_one_line(exc)})",
            field="type",
            source=source,
        ) from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(
                f"{label}: module {module_name!r} has no attribute {attr!r}",
                field="type",
                source=source,
            ) from None
    return obj


def _load_entry_point(name: str, source: str | None) -> Any:
    eps = _entry_points().get(name)
    if not eps:
        return None
    if len(eps) > 1:
        values = ", ".join(repr(e.value) for e in eps)
        raise ConfigError(
            f"plugin planner {name!r} is registered by several packages ({values})",
            field="type",
            source=source,
        )
    ep = eps[0]
    label = f"plugin planner {name!r} (entry point {ep.value!r})"
    if not _REF.match(ep.value):
        raise ConfigError(
            f"{label}: expected an entry point 'package.module:ClassName'",
            field="type",
            source=source,
        )
    return _import_ref(ep.value, label, source), label


def _check(obj: Any, label: str, source: str | None) -> type[BasePlanner]:
    def bad(what: str) -> ConfigError:
        return ConfigError(f"{label}: {what}", field="type", source=source)

    if not (isinstance(obj, type) and issubclass(obj, BasePlanner)):
        raise bad(
            f"{obj!r} is not a subclass of scc_opt.Planner (one UAV) or of"
            " scc_opt.planning.fleet.FleetPlanner (a fleet)"
        )
    if obj.plans_for not in PLANS_FOR:
        raise bad(f"{obj.__qualname__}.plans_for must be one of {PLANS_FOR}, got {obj.plans_for!r}")
    if inspect.isabstract(obj):
        missing = ", ".join(sorted(getattr(obj, "__abstractmethods__", ()))) or "plan"
        raise bad(f"{obj.__qualname__} does not implement {missing}()")
    opts = getattr(obj, "Options", None)
    if not (
        isinstance(opts, type)
        and issubclass(opts, PlannerOptions)
        and dataclasses.is_dataclass(opts)
    ):
        raise bad(
            f"{obj.__qualname__}.Options must be a dataclass subclassing scc_opt.PlannerOptions"
        )
    return obj


def _guarded(cls: type[BasePlanner], label: str) -> type[BasePlanner]:
    """A subclass of ``cls`` whose option parsing and construction fail with ConfigError.

    Errors a plugin raises while validating its options or building itself are turned into
    one-line :class:`ConfigError` messages that name the plugin; ``Options`` instances are
    still instances of the plugin's own ``Options`` class.
    """
    base_opts = cls.Options
    base_parse = base_opts.parse.__func__  # type: ignore[attr-defined]

    def parse(opts_cls, options, source=None):
        try:
            return base_parse(opts_cls, options, source)
        except ConfigError as exc:
            raise ConfigError(f"{label}: {exc.reason}", exc.field, exc.source or source) from None
        except Exception as exc:
            raise ConfigError(
                f"{label} rejected its options ({_one_line(exc)})", source=source
            ) from None

    options_cls = type(
        base_opts.__name__,
        (base_opts,),
        {
            "parse": classmethod(parse),
            "__module__": base_opts.__module__,
            "__qualname__": base_opts.__qualname__,
        },
    )

    def __init__(self, scenario, options=None, name=None):
        try:
            cls.__init__(self, scenario, options, name)
        except ConfigError as exc:
            raise ConfigError(f"{label}: {exc.reason}", exc.field, exc.source) from None
        except Exception as exc:
            raise ConfigError(f"{label} could not be built ({_one_line(exc)})") from None

    def plan(self, belief, step):
        try:
            out = cls.plan(self, belief, step)
            if cls.plans_for == "uav" and not isinstance(out, Plan):
                raise PlanningError(
                    f"at step {step}: plan() returned {type(out).__name__}, expected a Plan"
                )
            return self.checked(out, step)
        except PlanningError as exc:  # the plugin's own, or the checks above
            raise PlanningError(f"{label}: {exc.reason}") from None
        except (Exception, SystemExit) as exc:  # not KeyboardInterrupt: Ctrl-C stops the run
            raise PlanningError(
                f"{label} at step {step}: plan() failed ({_one_line(exc)})"
            ) from None

    def reset(self, rng=None):
        try:
            cls.reset(self, rng)
        except (Exception, SystemExit) as exc:
            raise PlanningError(f"{label}: reset() failed ({_one_line(exc)})") from None

    return type(
        cls.__name__,
        (cls,),
        {
            "Options": options_cls,
            "__init__": __init__,
            "plan": plan,
            "reset": reset,
            "__module__": cls.__module__,
            "__qualname__": cls.__qualname__,
            "plugin_class": cls,
        },
    )


def load_planner_type(type_name: str, source: str | None = None) -> type[BasePlanner]:
    """Resolve a planner type that is not built in: an entry point or ``module:Class``.

    Parameters
    ----------
    type_name : str
        The ``type`` of a planner TOML.
    source : str, optional
        The file the type came from (for error messages).

    Returns
    -------
    type
        A subclass of :class:`~scc_opt.Planner` or of
        :class:`~scc_opt.planning.fleet.FleetPlanner` (a thin subclass of the plugin's class
        that reports the plugin's errors as :class:`ConfigError`).

    Raises
    ------
    ConfigError
        Unknown type, a plugin that cannot be imported, is not a Planner subclass, or has
        no valid ``Options`` dataclass.
    """
    if type_name in _CACHE:
        return _CACHE[type_name]
    if ":" in type_name:
        label = f"plugin planner {type_name!r}"
        if not _REF.match(type_name):
            raise ConfigError(
                f"{label}: expected 'package.module:ClassName'", field="type", source=source
            )
        obj = _import_ref(type_name, label, source)
    else:
        found = _load_entry_point(type_name, source)
        if found is None:
            plugins = ", ".join(name for name, _ in entry_point_types())
            raise ConfigError(
                f"unknown planner type {type_name!r}; expected one of"
                f" {', '.join(planner_types())}"
                + (f", a plugin type ({plugins})" if plugins else "")
                + " or 'package.module:ClassName'",
                field="type",
                source=source,
            )
        obj, label = found
    cls = _guarded(_check(obj, label, source), label)
    _CACHE[type_name] = cls
    return cls


def plugin_source_files(types: list[str]) -> list[str]:
    """Source files of the plugin planner classes among ``types`` (for run fingerprints)."""
    files = []
    for t in sorted(set(types)):
        cls = _CACHE.get(t)
        if cls is None:
            continue
        try:
            files.append(inspect.getfile(cls.plugin_class))  # type: ignore[attr-defined]
        except (TypeError, OSError):
            continue
    return files
