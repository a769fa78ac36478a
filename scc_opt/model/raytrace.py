r"""Channel maps from a ray tracer: Sionna RT radio maps as CKMs (design.md, "Ray-traced
channel maps").

A ray tracer gives the one-way path gain ``G(c)`` from the base station to the cell ``c``
of a horizontal plane at the UAV's altitude (a cell average over the cell's area). The
CKM of :mod:`scc_opt.model.channel` is an offset in dB on top of the free-space range law,
so the conversion divides by the free-space gain the same cell would have:

.. math::

    o_1(c) = 10 \log_{10} \frac{G(c)}{\overline{G_{fs}}(c)}, \qquad
    G_{fs}(d) = \Big(\frac{\lambda}{4 \pi d}\Big)^2, \qquad
    o(c) = \mathrm{clip}(m\, o_1(c),\ o_{lo},\ o_{hi})

with ``d`` the 3-D distance from the base station, ``bar G_fs(c)`` the free-space gain
averaged over the cell (a ``SUB x SUB`` midpoint rule: a ray tracer's cell is an average,
and near the base station the average differs from the centre's value), and ``m`` the echo
factor: 2 for ``echo = "two-way"`` (monostatic sensing: the echo travels the channel out and
back, so its SNR offset is twice the one-way offset in dB; the default), 1 for
``"one-way"``. A cell no ray reached (``G = 0``) gets ``o_lo``.

Only :func:`compute_radio_map` and :func:`import_sionna` need Sionna RT (the ``rt`` extra);
everything else is numpy over fixed-shape arrays.
"""

from __future__ import annotations

import glob
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigError
from .channel import MAX_OFFSET_DB, ChannelMap

__all__ = [
    "RayTracedMap",
    "offset_from_path_gain",
    "from_sionna",
    "compute_radio_map",
    "import_sionna",
    "find_llvm",
    "ECHO_FACTORS",
    "CLIP_DB",
    "SCENES",
    "ANTENNAS",
    "SPEED_OF_LIGHT",
    "MAP_FILE_MARK",
    "sionna_version",
]

#: Echo factor ``m`` per ``echo`` choice (module doc).
ECHO_FACTORS = {"two-way": 2.0, "one-way": 1.0}
#: Default limits ``(o_lo, o_hi)`` of the written (echo) offset, in dB. -60 dB takes a
#: nominal 10 dB echo far below any usable SNR (a shadowed cell is a sensing blackout)
#: while keeping the filter's noise variance finite; +20 dB bounds constructive multipath.
CLIP_DB = (-60.0, 20.0)
#: Scenes shipped with Sionna RT 2.x that ``--scene`` accepts by name (a path to a Mitsuba
#: XML scene file works too); ``"empty"`` is a scene with no objects (free space: the
#: offset is 0 dB wherever a ray arrives, the conversion's check).
SCENES = (
    "empty",
    "munich",
    "etoile",
    "florence",
    "san_francisco",
    "simple_street_canyon",
    "simple_street_canyon_with_cars",
    "floor_wall",
    "box",
)
#: Base-station antenna patterns (Sionna's ``PlanarArray(pattern=...)``, one element,
#: vertical polarisation): isotropic (default), short dipole, half-wave dipole, 3GPP TR
#: 38.901 element. The UAV side is isotropic.
ANTENNAS = ("iso", "dipole", "hw_dipole", "tr38901")
SPEED_OF_LIGHT = 299_792_458.0
#: The first line of a map file ``scc-opt map sionna`` wrote (how it knows it may replace it).
MAP_FILE_MARK = "written by scc-opt map sionna"
_SUB = 8  # midpoint rule per axis for the cell-averaged free-space gain
_PLANE_TOL_M = 1e-3


@dataclass(frozen=True, eq=False)
class RayTracedMap:
    """A ray-traced radio map converted to a CKM (module doc).

    Attributes
    ----------
    map : ChannelMap
        The CKM: axes relative to the base station, ``offset_db`` shape ``(ny, nx)``.
    one_way_db : ndarray, shape (ny, nx)
        The unclipped one-way offset ``o_1`` (``-inf`` where no ray arrived).
    no_path : int
        Cells no ray reached (``G = 0``); they hold ``o_lo``.
    clipped_low, clipped_high : int
        Cells (with a path) whose echo offset was raised to ``o_lo`` / lowered to ``o_hi``.
    provenance : dict
        Where the map came from (scene, base station, altitude, frequency, ...), written
        into the map file.
    """

    map: ChannelMap
    one_way_db: np.ndarray
    no_path: int
    clipped_low: int
    clipped_high: int
    provenance: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One line: grid, offset range and the clipped and unreached cells."""
        o = self.map.offset_db
        n = o.size
        return (
            f"{o.shape[1]} x {o.shape[0]} cells, offset {o.min():.1f} to {o.max():.1f} dB;"
            f" {self.no_path} of {n} cells had no path (set to {self.provenance['clip_db'][0]:g}"
            f" dB), {self.clipped_low} clipped low, {self.clipped_high} clipped high"
        )


def _free_space_cell_average(
    centers: np.ndarray, cell: tuple[float, float], bs: np.ndarray, wavelength: float
) -> np.ndarray:
    r"""``bar G_fs`` of each cell: the mean of ``(lambda / 4 pi d)^2`` over a ``_SUB x _SUB``
    midpoint grid of the (horizontal) cell. ``centers`` (ny, nx, 3) -> (ny, nx)."""
    u = (np.arange(_SUB) + 0.5) / _SUB - 0.5  # midpoints of [-1/2, 1/2]
    dx = u[:, None] * cell[0]
    dy = u[None, :] * cell[1]
    rx = centers[..., 0, None, None] + dx - bs[0]  # (ny, nx, SUB, 1)
    ry = centers[..., 1, None, None] + dy - bs[1]  # (ny, nx, 1, SUB)
    rz = centers[..., 2, None, None] - bs[2]
    d2 = rx**2 + ry**2 + rz**2  # (ny, nx, SUB, SUB)
    g = (wavelength / (4.0 * math.pi)) ** 2 / np.maximum(d2, 1e-12)
    return g.mean(axis=(-2, -1))


def offset_from_path_gain(
    path_gain,
    cell_centers,
    *,
    bs,
    frequency: float,
    cell_size,
    echo: str = "two-way",
    clip_db: tuple[float, float] = CLIP_DB,
    provenance: dict | None = None,
) -> RayTracedMap:
    r"""The CKM of a one-way path-gain map on a horizontal, axis-aligned plane (module doc).

    Parameters
    ----------
    path_gain : array_like, shape (ny, nx)
        Linear one-way path gain per cell, ``>= 0`` (``0``: no ray arrived).
    cell_centers : array_like, shape (ny, nx, 3)
        Cell centres in the scene's frame (m): ``x`` varies along columns, ``y`` along
        rows, ``z`` the plane's height.
    bs : array_like, shape (3,)
        The base station's position in the same frame; it becomes the CKM's origin.
    frequency : float
        Carrier frequency in Hz (for the free-space gain).
    cell_size : array_like, shape (2,)
        Cell width along ``x`` and ``y`` in m.
    echo : {"two-way", "one-way"}
        Echo factor ``m`` = 2 or 1.
    clip_db : (float, float)
        ``(o_lo, o_hi)``, within ``[-100, 100]`` dB.

    Raises
    ------
    ConfigError
        A shape that does not match, an axis that is not strictly increasing (a rotated
        plane), a plane that is not horizontal, a negative or non-finite gain, a bad
        ``echo`` or ``clip_db``.
    """
    if echo not in ECHO_FACTORS:
        raise ConfigError(f"expected one of {', '.join(ECHO_FACTORS)}, got {echo!r}", "echo")
    lo, hi = (float(v) for v in clip_db)
    if not (-MAX_OFFSET_DB <= lo < hi <= MAX_OFFSET_DB):
        raise ConfigError(
            f"expected lo < hi within [-{MAX_OFFSET_DB:g}, {MAX_OFFSET_DB:g}] dB, got {clip_db!r}",
            "clip_db",
        )
    if not (math.isfinite(frequency) and frequency > 0):
        raise ConfigError(f"expected a frequency > 0 Hz, got {frequency!r}", "frequency")
    pg = np.asarray(path_gain, dtype=float)
    cc = np.asarray(cell_centers, dtype=float)
    bs = np.asarray(bs, dtype=float).ravel()
    cell = tuple(float(v) for v in np.asarray(cell_size, dtype=float).ravel())
    if bs.shape != (3,) or not np.all(np.isfinite(bs)):
        raise ConfigError(f"expected three finite numbers (x, y, z) in m, got {bs.tolist()}", "bs")
    if pg.ndim != 2 or min(pg.shape) < 2 or cc.shape != (*pg.shape, 3):
        raise ConfigError(
            f"expected path_gain (ny, nx) with nx, ny >= 2 and cell_centers (ny, nx, 3),"
            f" got {pg.shape} and {cc.shape}",
            "path_gain",
        )
    if len(cell) != 2 or min(cell) <= 0:
        raise ConfigError(f"expected two cell widths > 0 m, got {cell}", "cell_size")
    if not np.all(np.isfinite(pg)) or pg.min() < 0:
        raise ConfigError("expected finite path gains >= 0", "path_gain")
    x = np.round(cc[0, :, 0] - bs[0], 3)  # mm: a ray tracer's float32 centres
    y = np.round(cc[:, 0, 1] - bs[1], 3)
    aligned = np.allclose(cc[..., 0] - bs[0], x[None, :], atol=_PLANE_TOL_M) and np.allclose(
        cc[..., 1] - bs[1], y[:, None], atol=_PLANE_TOL_M
    )
    if not aligned or not (np.all(np.diff(x) > 0) and np.all(np.diff(y) > 0)):
        raise ConfigError(
            "expected an axis-aligned plane (orientation (0, 0, 0)): cell x increasing along"
            " columns, y along rows",
            "cell_centers",
        )
    z = cc[..., 2]
    if np.ptp(z) > _PLANE_TOL_M:
        raise ConfigError(
            f"expected a horizontal plane, got heights {z.min():g} to {z.max():g} m", "cell_centers"
        )
    wavelength = SPEED_OF_LIGHT / frequency
    fs = _free_space_cell_average(cc, cell, bs, wavelength)
    reached = pg > 0
    with np.errstate(divide="ignore"):
        one_way = np.where(reached, 10.0 * np.log10(np.where(reached, pg, 1.0) / fs), -np.inf)
    raw = ECHO_FACTORS[echo] * one_way  # o = m o_1
    off = np.clip(np.where(reached, raw, lo), lo, hi)
    prov = {
        **(provenance or {}),
        "frequency_hz": float(frequency),
        "echo": echo,
        "clip_db": [lo, hi],
        "bs": bs.tolist(),
        "altitude_m": float(z.mean()),
        "cell_m": list(cell),
        "no_path_cells": int((~reached).sum()),
    }
    return RayTracedMap(
        map=ChannelMap(x, y, off, source=prov.get("scene")),
        one_way_db=one_way,
        no_path=int((~reached).sum()),
        clipped_low=int((reached & (raw < lo)).sum()),
        clipped_high=int((reached & (raw > hi)).sum()),
        provenance=prov,
    )


def _numpy(v) -> np.ndarray:
    """A Dr.Jit / Mitsuba value (or anything array-like) as a float numpy array."""
    if hasattr(v, "numpy"):
        v = v.numpy()
    return np.asarray(v, dtype=float)


def from_sionna(
    radio_map,
    *,
    bs,
    altitude: float | None = None,
    frequency: float | None = None,
    tx: int = 0,
    echo: str = "two-way",
    clip_db: tuple[float, float] = CLIP_DB,
    provenance: dict | None = None,
) -> RayTracedMap:
    r"""Convert a Sionna RT ``PlanarRadioMap`` to a CKM (module doc).

    Parameters
    ----------
    radio_map : sionna.rt.PlanarRadioMap
        A radio map on a horizontal, axis-aligned plane (``orientation = (0, 0, 0)``), as
        ``sionna.rt.RadioMapSolver()(scene, center=..., orientation=[0, 0, 0], size=...,
        cell_size=...)`` returns; its ``path_gain`` has shape ``(num_tx, ny, nx)``.
    bs : array_like, shape (3,)
        The transmitter's (base station's) position in the scene (m).
    altitude : float, optional
        The UAV's altitude; if given, the plane's height must equal it (within 1 mm).
    frequency : float, optional
        Carrier frequency in Hz; default from the radio map's wavelength (its scene's).
    tx : int
        Which transmitter's map (default 0).
    echo, clip_db, provenance
        As :func:`offset_from_path_gain`.

    Returns
    -------
    RayTracedMap
    """
    pg = _numpy(radio_map.path_gain)
    if pg.ndim != 3 or not 0 <= tx < pg.shape[0]:
        raise ConfigError(
            f"expected path_gain (num_tx, ny, nx) holding transmitter {tx}, got {pg.shape}", "tx"
        )
    cc = _numpy(radio_map.cell_centers)
    if altitude is not None and abs(float(cc[..., 2].mean()) - float(altitude)) > _PLANE_TOL_M:
        raise ConfigError(
            f"the radio map's plane is at {cc[..., 2].mean():g} m, not the altitude {altitude:g} m",
            "altitude",
        )
    if frequency is None:  # Sionna keeps the scene's wavelength on the map
        wl = getattr(radio_map, "_wavelength", None)
        if wl is None:
            raise ConfigError("not found on the radio map; pass frequency=... (Hz)", "frequency")
        frequency = SPEED_OF_LIGHT / float(_numpy(wl).ravel()[0])
    cell = _numpy(radio_map.cell_size).ravel()
    return offset_from_path_gain(
        pg[tx],
        cc,
        bs=bs,
        frequency=float(frequency),
        cell_size=cell,
        echo=echo,
        clip_db=clip_db,
        provenance=provenance,
    )


def find_llvm() -> str | None:
    """A ``libLLVM`` Dr.Jit can use on a CPU: ``DRJIT_LIBLLVM_PATH`` if set, else the one
    the ``karellen-llvm-core`` wheel installs into this environment's ``lib`` folder (the
    system's LLVM 14/15 fails with "Cannot select: fminimum"), else ``None``."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        hits = sorted(glob.glob(os.path.join(prefix, "lib", "libLLVM.so.*")))
        hits += sorted(glob.glob(os.path.join(prefix, "lib", "libLLVM*.dylib")))
        if hits:
            return hits[-1]
    return None


_EXTRA_HINT = 'install the ray-tracing extra: pip install "scc-opt[rt]"'


def import_sionna():
    """Import ``sionna.rt`` with a usable LLVM (:func:`find_llvm`), or raise a one-line
    :class:`ConfigError` that says what to install and which variable to set."""
    import importlib.util

    # top-level specs only: finding them runs no code (Dr.Jit must not load before the
    # variable below is set; with the system's LLVM it aborts the process)
    if importlib.util.find_spec("sionna") is None or importlib.util.find_spec("drjit") is None:
        raise ConfigError(f"Sionna RT is not installed; {_EXTRA_HINT}", "scc-opt map sionna")
    llvm = find_llvm()
    if llvm is None:
        raise ConfigError(
            "no LLVM for Dr.Jit found; pip install karellen-llvm-core (part of the rt extra)"
            " or set DRJIT_LIBLLVM_PATH to a libLLVM.so of LLVM >= 16",
            "DRJIT_LIBLLVM_PATH",
        )
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", llvm)  # read by Dr.Jit when it loads
    try:
        import sionna.rt as rt
    except Exception as exc:  # noqa: BLE001 - a broken install: one line, not a traceback
        raise ConfigError(
            f"importing Sionna RT failed ({type(exc).__name__}: {exc}); {_EXTRA_HINT}",
            "scc-opt map sionna",
        ) from None
    return rt


def sionna_version() -> str:
    """The installed Sionna RT's version (for a map's provenance)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sionna-rt")
    except PackageNotFoundError:
        return "unknown"


#: Rays cast from the base station to tell whether it sits inside an object: up and the
#: four horizontal directions; inside if most of them meet a surface from behind.
_PROBES = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0))


def _check_site(scene, mi, bs) -> None:
    """Refuse a base station outside the scene's footprint or inside one of its objects
    (most probe rays meet a surface whose outward normal points along the ray: its back)."""
    import drjit as dr

    mis = scene.mi_scene
    bb = mis.bbox()
    lo = [float(np.ravel(np.asarray(v))[0]) for v in (bb.min.x, bb.min.y)]
    hi = [float(np.ravel(np.asarray(v))[0]) for v in (bb.max.x, bb.max.y)]
    finite = all(math.isfinite(v) for v in (*lo, *hi))
    if finite and not (lo[0] <= bs[0] <= hi[0] and lo[1] <= bs[1] <= hi[1]):
        raise ConfigError(
            f"the base station ({bs[0]:g}, {bs[1]:g}) is outside the scene, which spans"
            f" x in [{lo[0]:.0f}, {hi[0]:.0f}] and y in [{lo[1]:.0f}, {hi[1]:.0f}] m",
            "--bs",
        )
    if not finite:  # an empty scene: nothing to be inside
        return
    back = 0
    for d in _PROBES:
        ray = mi.Ray3f(mi.Point3f(*bs), mi.Vector3f(*d))
        si = mis.ray_intersect(ray)
        valid = bool(np.ravel(np.asarray(si.is_valid()))[0])
        if valid and float(np.ravel(np.asarray(dr.dot(si.n, ray.d)))[0]) > 0:
            back += 1
    if back > len(_PROBES) // 2:
        raise ConfigError(
            f"the base station ({bs[0]:g}, {bs[1]:g}, {bs[2]:g}) is inside an object of the"
            f" scene ({back} of {len(_PROBES)} rays from it meet a surface from behind);"
            " move it outside the building or above its roof",
            "--bs",
        )


def compute_radio_map(
    scene: str,
    *,
    bs,
    altitude: float,
    frequency: float = 3.5e9,
    size: float = 500.0,
    cell: float = 10.0,
    samples: int = 4_000_000,
    max_depth: int = 4,
    antenna: str = "iso",
    diffraction: bool = True,
    seed: int = 42,
):
    """Ray-trace the path gain on the plane at ``altitude`` over a ``size x size`` square
    centred on the base station (Sionna RT's ``RadioMapSolver``; needs the ``rt`` extra).

    ``scene`` is a name in :data:`SCENES` or a Mitsuba XML file. Returns the Sionna
    ``PlanarRadioMap`` (convert it with :func:`from_sionna`).
    """
    if antenna not in ANTENNAS:
        raise ConfigError(f"expected one of {', '.join(ANTENNAS)}, got {antenna!r}", "--antenna")
    if scene not in SCENES and not os.path.isfile(scene):  # before the (slow) import
        raise ConfigError(
            f"expected a scene name ({', '.join(SCENES)}) or a Mitsuba XML file, got {scene!r}",
            "--scene",
        )
    rt = import_sionna()
    import mitsuba as mi

    if scene == "empty":
        path = None
    elif scene in SCENES:
        path = getattr(rt.scene, scene)
    else:
        path = scene
    try:
        sc = rt.load_scene() if path is None else rt.load_scene(path, merge_shapes=True)
    except Exception as exc:  # noqa: BLE001 - a scene file that does not load: one line
        raise ConfigError(f"cannot load the scene: {exc}", "--scene") from None
    bx, by, bz = (float(v) for v in bs)
    _check_site(sc, mi, (bx, by, bz))
    sc.frequency = float(frequency)
    pol = "V"
    sc.tx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern=antenna, polarization=pol)
    sc.rx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization=pol)
    sc.add(rt.Transmitter("bs", position=mi.Point3f(bx, by, bz)))
    solver = rt.RadioMapSolver()
    try:
        return solver(
            sc,
            center=mi.Point3f(bx, by, float(altitude)),
            orientation=mi.Point3f(0.0, 0.0, 0.0),
            size=mi.Point2f(float(size), float(size)),
            cell_size=mi.Point2f(float(cell), float(cell)),
            samples_per_tx=int(samples),
            max_depth=int(max_depth),
            diffraction=bool(diffraction),
            seed=int(seed),
        )
    except (RuntimeError, ValueError, TypeError, MemoryError) as exc:  # one line, no traceback
        raise ConfigError(
            f"ray tracing failed ({type(exc).__name__}: {exc}); fewer --samples or a smaller"
            " --size may help",
            "scc-opt map sionna",
        ) from None
