"""Results folders that never destroy a user's file.

A results folder written by ``scc-opt run`` carries a marker file,
:data:`MARKER` (``.scc-opt-results.json``), recording every file the tool
wrote there with its SHA-256. The rules for ``--out DIR``:

- ``DIR`` does not exist: it is created (with its missing parents) when the
  results are written, atomically (a temporary sibling folder renamed into
  place). On an error exit nothing is created, not even the parents.
- ``DIR`` is an empty folder, or a folder holding only files listed in its
  marker and unchanged since: replaced atomically as a whole.
- ``DIR`` carries a valid marker and also holds other files (a user's
  ``thesis.tex``): only the files the marker lists are replaced or removed,
  one by one (each atomically); every other file is kept.
- Refused (exit 2) unless ``force``: a non-empty folder without a valid
  marker, or one holding a file with one of the tool's output names
  (:data:`OUTPUT_NAMES`) that the marker does not list or that was changed
  since the tool wrote it. With ``force`` the tool writes its files into such
  a folder, overwriting only files with its output names; it removes nothing
  else.
- Always refused: a symlink as ``DIR`` (the tool never writes through a
  link), an existing non-folder, an output name that is a folder, the current
  folder or one of its parents.

``scc-opt report`` rewrites some files of a results folder in place
(:func:`rewrite_outputs`): only in a folder whose marker lists every file with
an output name unchanged (so a ``report.md`` edited by hand, or saved runs
changed since, are refused); each file replaces its namesake atomically and the
marker then lists the new digests.

A single output file (``scc-opt bench --out FILE``, :func:`check_output_file`,
:func:`write_output_file`) follows the same rule: it is written only where no
file is, or over a JSON file the tool wrote (it carries ``"written_by":
"scc-opt bench"``); a symlink, a folder, any other file, or a parent that is
not a folder is refused (exit 2) before any work, and nothing is created then.
The file is written atomically (a temporary sibling, then a rename). The files of
``scc-opt map`` follow the same rule (:func:`write_owned_file`): a map file carries the
line ``# written by scc-opt map sionna``, a map picture the PNG text ``scc-opt map show``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError
from .validation import as_path

__all__ = [
    "BENCH_MARK",
    "MARKER",
    "OUTPUT_NAMES",
    "SAVED_RUNS",
    "OutputDir",
    "check_output_file",
    "check_rewritable",
    "inspect_output_dir",
    "install_outputs",
    "rewrite_outputs",
    "owned_by_marker",
    "write_output_file",
    "write_owned_file",
]

#: The marker file of a results folder.
#: The folder the outputs go to by default: ``results/<experiment>``, ``results/bench.json``.
RESULTS_DIR = Path("results")

MARKER = ".scc-opt-results.json"
#: The folder of a results folder that holds its saved runs (``scc-opt report`` reads it).
SAVED_RUNS = "saved-runs"
#: Every name the tool may write into a results folder (besides the marker).
OUTPUT_NAMES = (
    SAVED_RUNS,
    "summary.json",
    "runs.csv",
    "report.md",
    "trajectory.png",
    "subcarriers.png",
    "cumulative_costs.png",
    "alpha_tradeoff.png",
    "horizon.png",
    "channel_map.png",
    "k_zones.png",
    "uav_costs.png",
    "map_learning.png",
    "flight_costs.png",
)
#: The entry of a JSON output file that says the tool wrote it (and may replace it).
BENCH_MARK = {"written_by": "scc-opt bench"}
_MAX_MARKER_BYTES = 1 << 20
_MAX_OWN_FILE_BYTES = 64 << 20
_FIELD = "--out"


@dataclass(frozen=True)
class OutputDir:
    """What :func:`inspect_output_dir` found at an output location.

    Attributes
    ----------
    path : Path
        The folder as given.
    exists : bool
        Whether it exists (as a folder).
    owned : dict
        Output names currently present that the tool wrote (listed in the marker
        and unchanged): name -> SHA-256.
    others : tuple of str
        Entries the tool did not write and will never touch.
    forced : tuple of str
        Entries with an output name (or the marker name) that the tool did not
        write: overwritten only because ``force`` was given.
    """

    path: Path
    exists: bool
    owned: dict[str, str] = field(default_factory=dict)
    others: tuple[str, ...] = ()
    forced: tuple[str, ...] = ()

    @property
    def whole(self) -> bool:
        """True when the folder may be replaced as a whole (it holds only the tool's files)."""
        return not self.others and not self.forced


def _sha256(path: Path) -> str | None:
    """SHA-256 of a regular file (not a symlink), or None. For :data:`SAVED_RUNS` as a real
    folder: the SHA-256 of its sorted (relative path, file SHA-256) list, None if anything
    in it is not a folder or a regular file."""
    try:
        st = os.lstat(path)
        if stat.S_ISDIR(st.st_mode) and path.name == SAVED_RUNS:
            return _tree_sha256(path)
        if not stat.S_ISREG(st.st_mode):
            return None
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        return h.hexdigest()
    except OSError:
        return None


def _tree_sha256(folder: Path) -> str | None:
    """SHA-256 over the sorted lines ``relative/path NUL sha256 NL`` of every file below
    ``folder``; None if anything there is a link or not a regular file."""
    lines = []
    for root, dirs, files in os.walk(folder):
        for d in dirs:
            if os.path.islink(os.path.join(root, d)):
                return None
        for f in files:
            p = Path(root) / f
            digest = _sha256(p) if stat.S_ISREG(os.lstat(p).st_mode) else None
            if digest is None:
                return None
            lines.append(f"{p.relative_to(folder).as_posix()}\0{digest}\n")
    return hashlib.sha256("".join(sorted(lines)).encode()).hexdigest()


def _remove(path: Path) -> None:
    """Remove one of the tool's outputs (a file, or the saved-runs folder)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        os.unlink(path)


def _read_marker(folder: Path) -> dict[str, list[str]] | None:
    """The marker's ``files`` table (name -> accepted SHA-256s), or None if absent/invalid."""
    p = folder / MARKER
    try:
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_MARKER_BYTES:
            return None
        doc = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError):
        return None
    files = doc.get("files") if isinstance(doc, dict) and doc.get("tool") == "scc-opt" else None
    if not isinstance(files, dict):
        return None
    out: dict[str, list[str]] = {}
    for name, hashes in files.items():
        if name not in OUTPUT_NAMES or not isinstance(hashes, list):
            return None  # a marker never lists anything but the tool's own names
        if not all(isinstance(h, str) and len(h) == 64 for h in hashes):
            return None
        out[name] = hashes
    return out


def _refuse(msg: str) -> ConfigError:
    return ConfigError(msg, field=_FIELD)


def inspect_output_dir(out_dir: str | os.PathLike, force: bool = False) -> OutputDir:
    """Decide whether results may be written at ``out_dir`` (see the module doc).

    Parameters
    ----------
    out_dir : str or os.PathLike
    force : bool
        Allow writing into a non-empty folder the tool does not own (only the
        tool's output names are overwritten there).

    Raises
    ------
    ConfigError
        With field ``--out``, when the location is refused.
    """
    out = as_path(_FIELD, out_dir)
    try:
        st = os.lstat(out)
    except FileNotFoundError:
        return OutputDir(out, exists=False)
    except OSError as exc:
        raise _refuse(f"cannot use {out}: {exc.strerror}") from None
    if stat.S_ISLNK(st.st_mode):
        raise _refuse(f"{out} is a symbolic link: refusing to write through it (give its target)")
    if not stat.S_ISDIR(st.st_mode):
        raise _refuse(f"{out} exists and is not a folder")
    try:
        entries = sorted(os.listdir(out))
    except OSError as exc:
        raise _refuse(f"cannot list {out}: {exc.strerror}") from None
    if not entries:
        return OutputDir(out, exists=True)
    listed = _read_marker(out) if MARKER in entries else None
    owned: dict[str, str] = {}
    others, forced, problems = [], [], []
    for name in entries:
        if name == MARKER:
            if listed is None:
                forced.append(name)
                problems.append(f"{MARKER} is not a valid marker of this tool")
            continue
        if name not in OUTPUT_NAMES:
            others.append(name)
            continue
        p = out / name
        if p.is_dir() and not p.is_symlink() and name != SAVED_RUNS:
            raise _refuse(f"{p} is a folder: refusing to replace it")
        digest = _sha256(p)
        if name == SAVED_RUNS and not (listed and digest in listed.get(name, ())):
            # never replaced unless the marker lists it unchanged, even with --force
            raise _refuse(f"{p} is not the tool's unchanged saved runs: refusing to replace it")
        if listed is not None and digest is not None and digest in listed.get(name, ()):
            owned[name] = digest
        else:
            forced.append(name)
            why = "not listed in" if listed is None or name not in listed else "changed since"
            problems.append(f"{name} is {why} the tool's marker")
    if listed is None and not force:
        raise _refuse(
            f"{out} exists, is not empty and is not a previous results folder (no valid"
            f" {MARKER}): refusing to write into it (--force writes the tool's files into it,"
            " overwriting only files with its output names)"
        )
    if forced and not force:
        raise _refuse(f"{out}: {problems[0]}: refusing to overwrite it (move it away, or --force)")
    return OutputDir(out, exists=True, owned=owned, others=tuple(others), forced=tuple(forced))


def _marker_text(files: dict[str, list[str]], info: dict) -> str:
    doc = {"tool": "scc-opt", **info, "files": dict(sorted(files.items()))}
    return json.dumps(doc, indent=2) + "\n"


def _make_parents(folder: Path) -> list[Path]:
    """Create the missing parents of ``folder``; returns those created (deepest last)."""
    missing = []
    p = folder.parent
    while not os.path.lexists(p):
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    created = []
    try:
        for d in reversed(missing):
            os.mkdir(d)
            created.append(d)
    except OSError:
        _remove_dirs(created)
        raise
    return created


def _remove_dirs(created: list[Path]) -> None:
    for d in reversed(created):
        with contextlib.suppress(OSError):
            os.rmdir(d)  # only if still empty


def install_outputs(
    out_dir: str | os.PathLike,
    write: Callable[[Path], list[str]],
    force: bool = False,
    info: dict | None = None,
) -> Path:
    """Write results into a temporary folder with ``write``, then move them to ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Checked again now with :func:`inspect_output_dir` (it may have changed
        during the run).
    write : callable
        ``write(tmp_folder) -> names``: writes the files (names among
        :data:`OUTPUT_NAMES`) into ``tmp_folder``.
    force : bool
        See :func:`inspect_output_dir`.
    info : dict, optional
        Extra entries of the marker (e.g. the experiment's name).

    Returns
    -------
    Path
        ``out_dir``.
    """
    target = inspect_output_dir(out_dir, force)
    out = target.path
    created = _make_parents(out)
    tmp: Path | None = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        tmp.chmod(0o755)  # mkdtemp makes it private
        names = write(tmp)
        new = {}
        for n in names:
            if n not in OUTPUT_NAMES:
                raise ValueError(f"not an output name: {n!r}")
            digest = _sha256(tmp / n)
            if digest is None:
                raise ValueError(f"output {n!r} was not written")
            new[n] = digest
        (tmp / MARKER).write_text(_marker_text({n: [h] for n, h in new.items()}, info or {}))
        if not target.exists:
            os.rename(tmp, out)
        elif target.whole:
            _swap(tmp, out, target.owned)
        else:
            _update(tmp, out, target, new, info or {})
        tmp = None
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)  # our own temporary folder
        if not os.path.lexists(out):
            _remove_dirs(created)
        raise
    return out


def _swap(tmp: Path, out: Path, owned: dict[str, str]) -> None:
    """Replace a folder holding only the tool's files by ``tmp``, as a whole."""
    old = out.with_name(f".{out.name}.old-{tmp.name[-8:]}")
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        os.rename(old, out)
        raise
    for name, digest in owned.items():  # remove only what is still the tool's file
        if _sha256(old / name) == digest:
            with contextlib.suppress(OSError):
                _remove(old / name)
    with contextlib.suppress(OSError):
        os.unlink(old / MARKER)
    try:
        os.rmdir(old)
    except OSError:  # something else appeared during the run: keep it, next to the results
        pass


def _update(tmp: Path, out: Path, target: OutputDir, new: dict[str, str], info: dict) -> None:
    """Replace the tool's files inside a folder that holds other files too."""
    pending = {n: [h] for n, h in target.owned.items()}
    for n, h in new.items():
        pending.setdefault(n, []).append(h)
    interim = tmp / ".marker-pending"
    interim.write_text(_marker_text(pending, info))
    os.replace(interim, out / MARKER)  # covers old and new contents while files move
    for name in new:
        if name == SAVED_RUNS and os.path.isdir(out / name):  # a folder: move the old aside
            aside = out / f".{name}.old-{tmp.name[-8:]}"
            os.rename(out / name, aside)
            os.rename(tmp / name, out / name)
            shutil.rmtree(aside, ignore_errors=True)  # ours: its hash matched the marker
        else:
            os.replace(tmp / name, out / name)
    for name, digest in target.owned.items():
        if name not in new and _sha256(out / name) == digest:
            _remove(out / name)
    os.replace(tmp / MARKER, out / MARKER)
    os.rmdir(tmp)


def check_rewritable(out_dir: str | os.PathLike) -> Path:
    """The folder, if :func:`rewrite_outputs` may write there; else :class:`ConfigError`."""
    out = as_path(None, out_dir)
    try:
        target = inspect_output_dir(out, force=False)
    except ConfigError as exc:
        raise ConfigError(exc.reason, source=str(out)) from None
    if not target.exists or _read_marker(out) is None:
        raise ConfigError(f"not a results folder of this tool (no valid {MARKER})", source=str(out))
    return out


def rewrite_outputs(out_dir: str | os.PathLike, write: Callable[[Path], list[str]]) -> Path:
    """Rewrite some of the tool's files in one of its results folders (module doc).

    ``write(tmp_folder) -> names`` writes them (output names, not the saved runs) into a
    temporary sibling folder. Raises :class:`ConfigError` (no field: the folder is the
    source) when the folder is not a results folder of the tool or holds a file with an
    output name that its marker does not list unchanged; nothing is written then.
    """
    out = check_rewritable(out_dir)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.rewrite-", dir=out.parent) as tmp:
        names = write(Path(tmp))
        new = {}
        for n in names:
            if n not in OUTPUT_NAMES or n == SAVED_RUNS:
                raise ValueError(f"not a rewritable output name: {n!r}")
            new[n] = _sha256(Path(tmp, n))
        doc = json.loads((out / MARKER).read_text(encoding="utf-8"))
        doc["files"] = dict(sorted({**doc["files"], **{n: [h] for n, h in new.items()}}.items()))
        Path(tmp, MARKER).write_text(json.dumps(doc, indent=2) + "\n")
        for n in names:
            os.replace(Path(tmp, n), out / n)
        os.replace(Path(tmp, MARKER), out / MARKER)
    return out


def _own_json(path: Path) -> bool:
    """Whether ``path`` (a regular file) is a JSON object carrying :data:`BENCH_MARK`."""
    try:
        if path.stat().st_size > _MAX_OWN_FILE_BYTES:
            return False
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and BENCH_MARK.items() <= doc.items()


def owned_by_marker(marker: bytes, *, at_start: bool = False) -> Callable[[Path], bool]:
    """A test that a file was written by the tool: it starts with ``marker`` (``at_start``:
    a map file's first line) or its first 4 KiB hold it (a PNG's ``Software`` text
    chunk)."""

    def owned(path: Path) -> bool:
        try:
            with open(path, "rb") as fh:
                head = fh.read(4096)
        except OSError:
            return False
        return head.startswith(marker) if at_start else marker in head

    return owned


def check_output_file(
    path: str | os.PathLike,
    field: str = _FIELD,
    owned: Callable[[Path], bool] = _own_json,
    writer: str = "scc-opt bench",
) -> Path:
    """Where an output file may be written (module doc): nowhere a file is, or over a file
    ``owned`` says ``writer`` wrote; raises :class:`ConfigError` (on ``field``) otherwise.
    Creates nothing."""
    path = as_path(field, path)
    if path.is_symlink():
        raise ConfigError(f"{path} is a symlink; the tool never writes through a link", field)
    if path.exists():
        if not path.is_file():
            raise ConfigError(f"{path} exists and is not a regular file", field)
        if not owned(path):
            raise ConfigError(
                f"{path} exists and was not written by {writer}; the tool never"
                " overwrites a file it did not create (choose another path)",
                field,
            )
        return path
    p = path.parent
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    if os.path.lexists(p) and not p.is_dir():
        raise ConfigError(f"cannot write {path}: {p} is not a folder", field)
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write {path}: {p} is not writable", field)
    return path


def write_owned_file(
    path: str | os.PathLike,
    data: bytes,
    *,
    field: str = _FIELD,
    owned: Callable[[Path], bool] = _own_json,
    writer: str = "scc-opt bench",
) -> Path:
    """Write ``data`` at ``path`` if :func:`check_output_file` allows it: the missing
    parents, then a temporary sibling renamed into place; on an error nothing is left
    behind."""
    path = check_output_file(path, field, owned, writer)
    created = []
    tmp = None
    try:
        created = _make_parents(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        _remove_dirs(created)
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc}", field) from None
    return path


def write_output_file(path: str | os.PathLike, doc: dict, field: str = _FIELD) -> Path:
    """Write ``doc`` (with :data:`BENCH_MARK`) as JSON at ``path`` (:func:`write_owned_file`)."""
    text = json.dumps({**BENCH_MARK, **doc}, indent=2) + "\n"
    return write_owned_file(path, text.encode("utf-8"), field=field)


def check_output_dir(out_dir: str | Path, force: bool = False) -> Path:
    """Validate ``--out`` before any run; creates nothing.

    Refused (:class:`ConfigError`, field ``--out``): the current folder or one
    of its parents, a symbolic link, an existing file, a folder the tool may not
    write into (see :func:`scc_opt.core.files.inspect_output_dir`; ``force`` allows
    a non-empty folder it does not own), and a location whose nearest existing
    parent is not a writable folder.
    """
    out = as_path("--out", out_dir)
    try:
        res = out.resolve()
    except (OSError, RuntimeError) as exc:
        raise ConfigError(f"cannot resolve {out}: {exc}", field="--out") from None
    cwd = Path.cwd().resolve()
    if res == cwd or res in cwd.parents or res == Path(res.anchor):
        raise ConfigError(
            f"refusing to replace {res} (the current folder or one of its parents)",
            field="--out",
        )
    inspect_output_dir(out, force)
    parent = Path(os.path.abspath(out)).parent
    while not os.path.lexists(parent):  # the nearest existing parent: created only at the end
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"cannot create {out}: {parent} is not a folder", field="--out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write in {parent}: permission denied", field="--out")
    return out
