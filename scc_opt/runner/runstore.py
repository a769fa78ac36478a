"""Saved runs: one JSON file per finished (row, seed) run, and the fingerprints they carry.

A run being computed is saved, as soon as it arrives, into the *work folder*
``<out parent>/.<out name>.work/`` (next to the results folder, which is only created at the
end)::

    .<name>.work/run.json                 manifest: fingerprints, how to reload the experiment
    .<name>.work/runs/r0001-s000002.json  one finished run (row 1, seed 2)

Each file is written to a temporary name, flushed to disk and renamed, so a file is either
complete or absent after a crash or a power loss. Each also carries the SHA-256 of its
result (:func:`result_digest`): a file edited or damaged since is not reused (that run is
computed again), whatever it holds. A finished experiment copies the same
``run.json`` and ``runs/`` into the ``saved-runs/`` folder of its results folder
(``scc-opt report`` rebuilds the report from them) and removes the work folder.

Fingerprints: :func:`experiment_hash` hashes the resolved experiment (every row's planner
type and options, scenario, sweep point, the seeds and steps); :func:`code_hash` hashes this
package's source, the source of any plugin planner it uses, and the versions of the numerical
libraries. A saved run is reused only when both match.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import re
import shutil
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from ..core.jsonable import to_jsonable
from ..planning.registry import plugin_source_files

__all__ = [
    "MANIFEST",
    "RunStore",
    "code_hash",
    "decode_result",
    "encode_result",
    "experiment_hash",
    "result_digest",
    "work_path",
]

#: Name of the manifest in a work folder and in a results folder.
MANIFEST = "run.json"
RUNS = "runs"
FORMAT = 2  # 2: each run file carries the digest of its result
_RUN_FILE = re.compile(r"^r(\d+)-s(\d+)\.json$")
_TMP_FILE = re.compile(r"^\.r\d+-s\d+\.json\.tmp-\d+$")
_ARRAYS = ("plan_times", "solve_times")


def result_digest(payload: dict) -> str:
    """SHA-256 of an encoded result (:func:`encode_result`) in a canonical JSON text (sorted
    keys; floats by ``repr``, which reads back to the same float, so the text is stable
    through a save and a load)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def work_path(out: str | Path) -> Path:
    """The work folder of the results folder ``out``: ``<parent>/.<name>.work``."""
    out = Path(out)
    return out.parent / f".{out.name}.work"


# -- fingerprints ---------------------------------------------------------------------------
def experiment_hash(exp) -> str:
    """SHA-256 of the resolved experiment: rows (planner specs, scenarios), seeds, steps...

    The file paths the configs were read from are left out: the same experiment read from
    another folder has the same hash.
    """
    text = json.dumps(to_jsonable(exp, "canonical"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _code_digest(source: bytes, name: str) -> bytes:
    """What of a module's source can change numbers: its syntax tree without docstrings
    (comments are not in the tree), dumped as text; the raw bytes if it does not parse."""
    try:
        tree = ast.parse(source, filename=name)
    except (SyntaxError, ValueError):
        return source
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False).encode()


def code_hash(planner_types: list[str] = ()) -> str:
    """SHA-256 of the code that computes the runs.

    Covers the code of every ``.py`` module of this package and of the source files of the
    plugin planner classes among ``planner_types`` (their syntax trees without docstrings
    or comments: editing a docstring keeps the saved runs), the Python version (``ast.dump``'s
    text, like the arithmetic, may differ between Python versions, so saved runs are not
    reused across them), and the versions of numpy, scipy, cvxpy, clarabel and daqp.
    """
    h = hashlib.sha256()
    h.update(f"python {sys.version_info[0]}.{sys.version_info[1]}\0".encode())
    pkg = Path(__file__).resolve().parents[1]  # scc_opt/ (this file is scc_opt/runner/)
    for f in sorted(pkg.rglob("*.py")):
        rel = f.relative_to(pkg).as_posix()
        h.update(rel.encode() + b"\0" + _code_digest(f.read_bytes(), rel) + b"\0")
    for f in plugin_source_files(list(planner_types)):
        name = Path(f).name
        h.update(name.encode() + b"\0" + _code_digest(Path(f).read_bytes(), name) + b"\0")
    for dist in ("numpy", "scipy", "cvxpy", "clarabel", "daqp"):
        try:
            h.update(f"{dist}=={metadata.version(dist)}\0".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist} missing\0".encode())
    return h.hexdigest()


# -- one run <-> JSON -------------------------------------------------------------------------
def encode_result(result: dict) -> dict:
    """A run's result as plain JSON types (floats are written exactly by ``json``)."""
    return to_jsonable(result)


def decode_result(doc: dict) -> dict:
    """Inverse of :func:`encode_result`: arrays back to numpy arrays."""
    out = dict(doc)
    out["row"], out["seed"] = int(doc["row"]), int(doc["seed"])
    for key in _ARRAYS:
        out[key] = np.asarray(doc[key], dtype=float)
    out["status_counts"] = {str(k): int(v) for k, v in doc["status_counts"].items()}
    if "trace" in doc:
        tr = doc["trace"]
        out["trace"] = {
            "x": np.asarray(tr["x"], dtype=float),
            "x_des": np.asarray(tr["x_des"], dtype=float),
            "k": np.asarray(tr["k"], dtype=int),
            "cum_control": np.asarray(tr["cum_control"], dtype=float),
            "cum_sensing": np.asarray(tr["cum_sensing"], dtype=float),
        }
        for key in ("snr", "flight_x", "map_x", "map_y", "map_mean", "map_std"):
            if key in tr:  # a varying channel; flights and a learned map
                out["trace"][key] = np.asarray(tr[key], dtype=float)
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


class RunStore:
    """The saved runs of one experiment in a folder (a work folder or a results folder).

    Parameters
    ----------
    path : Path
        The folder holding ``run.json`` and ``runs/``.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.runs = self.path / RUNS
        self.manifest_path = self.path / MANIFEST

    def manifest(self) -> dict | None:
        """The manifest, or None if there is none (or it is not one of ours)."""
        try:
            doc = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("tool") != "scc-opt":
            return None
        if "experiment_hash" not in doc:
            return None
        return doc

    def check(self, experiment: str, code: str, what: str) -> dict:
        """The manifest, after checking that its fingerprints are ``experiment`` and ``code``.

        Raises
        ------
        ConfigError
            No manifest, or a fingerprint differs (the message gives both hashes).
        """
        doc = self.manifest()
        if doc is None:
            raise ConfigError(f"{self.manifest_path} is missing or not an scc-opt manifest", what)
        if doc["experiment_hash"] != experiment:
            raise ConfigError(
                f"the saved runs in {self.path} are of a different experiment or planner specs"
                f" (hash {doc['experiment_hash'][:12]}, now {experiment[:12]})",
                field=what,
            )
        if doc.get("code_hash") != code:
            raise ConfigError(
                f"the saved runs in {self.path} were made by a different code version (code"
                f" hash {str(doc.get('code_hash'))[:12]}, now {code[:12]})",
                field=what,
            )
        return doc

    def run_files(self) -> list[Path]:
        """The saved run files (only files named like ours)."""
        if not self.runs.is_dir():
            return []
        return sorted(f for f in self.runs.iterdir() if _RUN_FILE.match(f.name) and f.is_file())

    def load(self, experiment: str) -> dict[tuple[int, int], dict]:
        """The saved runs whose file carries the fingerprint ``experiment``.

        A file that cannot be read or does not match is skipped (that run is redone).
        """
        out = {}
        for f in self.run_files():
            try:
                doc = json.loads(f.read_text())
                if doc.get("experiment_hash") != experiment:
                    continue
                if doc.get("digest") != result_digest(doc["result"]):
                    continue  # edited or damaged since it was saved
                result = decode_result(doc["result"])
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                continue
            m = _RUN_FILE.match(f.name)
            if (result["row"], result["seed"]) == (int(m.group(1)), int(m.group(2))):
                out[(result["row"], result["seed"])] = result
        return out

    def _file(self, row: int, seed: int) -> Path:
        return self.runs / f"r{row:04d}-s{seed:06d}.json"

    def create(self, manifest: dict, keep_runs: bool) -> None:
        """Create the folder (or take over ours) and write the manifest.

        Without ``keep_runs``, run files saved there before are removed first (only files
        named like ours; anything else is left alone).
        """
        self.runs.mkdir(parents=True, exist_ok=True)
        for f in self.runs.iterdir():
            if _TMP_FILE.match(f.name) or (not keep_runs and _RUN_FILE.match(f.name)):
                f.unlink(missing_ok=True)
        _write_atomic(
            self.manifest_path,
            json.dumps({"tool": "scc-opt", "format": FORMAT, **manifest}, indent=1) + "\n",
        )

    def save(self, result: dict, experiment: str) -> None:
        """Save one finished run (atomically)."""
        payload = encode_result(result)
        doc = {
            "format": FORMAT,
            "experiment_hash": experiment,
            "digest": result_digest(payload),
            "result": payload,
        }
        _write_atomic(self._file(result["row"], result["seed"]), json.dumps(doc) + "\n")

    def copy_to(self, dest: Path, tasks: list[tuple[int, int]]) -> None:
        """Copy the manifest and the runs of ``tasks`` into ``dest`` (a new results folder)."""
        (dest / RUNS).mkdir(parents=True, exist_ok=True)
        shutil.copy2(self.manifest_path, dest / MANIFEST)
        for row, seed in tasks:
            src = self._file(row, seed)
            target = dest / RUNS / src.name
            try:
                os.link(src, target)  # same file system: no copy needed
            except OSError:
                shutil.copy2(src, target)

    def remove(self) -> None:
        """Delete what we wrote here; folders are removed only if nothing else is left."""
        if self.runs.is_dir():
            for f in self.runs.iterdir():
                if _RUN_FILE.match(f.name) or _TMP_FILE.match(f.name):
                    f.unlink(missing_ok=True)
        self.manifest_path.unlink(missing_ok=True)
        for d in (self.runs, self.path):
            try:
                d.rmdir()
            except OSError:
                pass  # not empty (someone else's files) or already gone
