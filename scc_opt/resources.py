"""Where named configs come from: the current folder first, then the installed copies.

The shipped ``planners/`` and ``experiments/`` folders live at the top of the source
checkout (the source of truth). A wheel or an sdist build copies them into the package as
``scc_opt/_data/planners`` and ``scc_opt/_data/experiments`` (see ``setup.py``), where they
are found with :mod:`importlib.resources`. An editable install or a plain checkout has no
such copy; there the checkout's own top-level folders are the installed copies.

A bare name (``"greedy"``) resolves to ``./planners/greedy.toml`` if that file exists, else
to the installed ``greedy.toml``; ``scc-opt list`` shows which one each name resolves to.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from pathlib import Path

__all__ = ["KINDS", "ConfigEntry", "installed_dir", "search_dirs", "list_configs", "print_list"]

#: Kinds of named configs, each a folder of TOML files.
KINDS = ("planners", "experiments")

_PACKAGE = "scc_opt"
_DATA = "_data"  # the folder inside the package that wheels carry the configs in


def installed_dir(kind: str) -> Path | None:
    """The installed copy of the shipped ``kind`` folder, or None if there is none.

    Parameters
    ----------
    kind : str
        ``"planners"`` or ``"experiments"``.

    Returns
    -------
    Path or None
        ``scc_opt/_data/<kind>`` inside an installed wheel (found through
        :func:`importlib.resources.files`), else the ``<kind>`` folder of the source
        checkout this package is imported from (editable installs, a plain checkout).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r}; expected one of {KINDS}")
    shipped = importlib.resources.files(_PACKAGE) / _DATA / kind
    # a package installed from a wheel is a plain folder; a zipped package is not supported
    if isinstance(shipped, Path) and shipped.is_dir():
        return shipped
    package_dir = Path(__file__).resolve().parent
    checkout = package_dir.parent / kind
    if checkout.is_dir() and (package_dir.parent / "pyproject.toml").is_file():
        return checkout
    return None


def search_dirs(kind: str) -> list[tuple[Path, str]]:
    """Folders searched for named configs of ``kind``, in order, with their origin.

    Returns
    -------
    list of (Path, str)
        ``(./<kind>, "./<kind>")`` first (whether it exists or not), then the installed
        copy with origin ``"installed"`` unless it is the same folder.
    """
    cwd = Path.cwd() / kind
    out = [(cwd, f"./{kind}")]
    inst = installed_dir(kind)
    if inst is not None and inst.resolve() != cwd.resolve():
        out.append((inst, "installed"))
    return out


@dataclass(frozen=True)
class ConfigEntry:
    """One named config as ``scc-opt list`` shows it."""

    name: str
    path: Path
    origin: str  # "./planners", "./experiments" or "installed"
    shadows: bool = False  # True when it hides an installed config of the same name


def list_configs(kind: str) -> list[ConfigEntry]:
    """The names of ``kind`` that resolve, each with the file it resolves to."""
    found: dict[str, ConfigEntry] = {}
    for folder, origin in search_dirs(kind):
        if not folder.is_dir():
            continue
        for f in sorted(folder.glob("*.toml")):
            if f.stem in found:
                first = found[f.stem]
                found[f.stem] = ConfigEntry(first.name, first.path, first.origin, True)
                continue
            found[f.stem] = ConfigEntry(f.stem, f, origin)
    return sorted(found.values(), key=lambda e: e.name)


def print_list(stream=None) -> None:
    """Print the planners and experiments that names resolve to, and where from."""
    import sys

    from .errors import ConfigError
    from .model import read_toml
    from .planning.base import planner_types
    from .plugins import entry_point_types

    out = stream if stream is not None else sys.stdout
    for kind in KINDS:
        dirs = ", ".join(
            f"{origin} = {folder}" for folder, origin in search_dirs(kind) if folder.is_dir()
        )
        print(f"{kind}: ({dirs or 'none found'})", file=out)
        for e in list_configs(kind):
            try:
                data = read_toml(e.path)
                desc = data.get("description", "")
                tag = f"[{data['type']}] " if kind == "planners" and "type" in data else ""
            except ConfigError as exc:
                tag, desc = "", f"(invalid: {exc})"
            where = e.origin + (" (shadows installed)" if e.shadows else "")
            print(f"  {e.name:<28} {where:<14} {tag}{desc}", file=out)
    from .model import SCENARIO_NAMES, shipped_scenario_names

    names = [*SCENARIO_NAMES, *shipped_scenario_names()]
    print(f"scenarios (built in, then experiments/scenarios): {', '.join(names)}", file=out)
    print(f"planner types: {', '.join(planner_types())}", file=out)
    plugins = entry_point_types()
    if plugins:
        listed = ", ".join(f"{name} ({value})" for name, value in plugins)
        print(f"plugin planner types (entry points 'scc_opt.planners'): {listed}", file=out)
