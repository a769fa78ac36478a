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

from .errors import ConfigError
from .validation import as_path

__all__ = [
    "KINDS",
    "ConfigEntry",
    "installed_dir",
    "search_dirs",
    "list_configs",
    "config_dirs",
    "find_config",
]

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
    package_dir = Path(__file__).resolve().parents[1]  # scc_opt/ (this file is scc_opt/core/)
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


def config_dirs(kind: str) -> list[Path]:
    """Folders searched for named configs of ``kind`` (``"planners"`` or ``"experiments"``):
    ``./<kind>`` then the installed copy."""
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
