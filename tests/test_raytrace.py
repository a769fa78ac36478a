"""Ray-traced channel maps (design.md, "Ray-traced channel maps"): the conversion of a path-gain
map to a CKM against an independent quadrature, its errors, the map file round trip, and the
``scc-opt map`` commands with a stand-in for the ray tracer (the real one runs in the rt CI
step: tests_rt/)."""

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import dblquad

from scc_opt import cli
from scc_opt.core.errors import ConfigError
from scc_opt.model import raytrace
from scc_opt.model.channel import load_channel_map, map_toml
from scc_opt.model.raytrace import SPEED_OF_LIGHT, from_sionna, offset_from_path_gain

ROOT = Path(__file__).resolve().parents[1]
F = 3.5e9
LAM = SPEED_OF_LIGHT / F


def plane(nx=5, ny=4, cell=10.0, z=30.0, origin=(100.0, -50.0)):
    """Cell centres (ny, nx, 3) of an axis-aligned plane whose lower-left centre is origin."""
    x = origin[0] + cell * np.arange(nx)
    y = origin[1] + cell * np.arange(ny)
    X, Y = np.meshgrid(x, y)
    return np.stack([X, Y, np.full_like(X, z)], axis=-1)


def cell_average_fs(c, cell, bs):
    """The free-space gain averaged over a cell, by adaptive quadrature (independent of the
    module's midpoint rule)."""
    h = cell / 2

    def g(yy, xx):
        d2 = (xx - bs[0]) ** 2 + (yy - bs[1]) ** 2 + (c[2] - bs[2]) ** 2
        return (LAM / (4 * math.pi)) ** 2 / d2

    val, _ = dblquad(g, c[0] - h, c[0] + h, c[1] - h, c[1] + h, epsabs=0, epsrel=1e-10)
    return val / cell**2


@pytest.mark.parametrize("bs", [(100.0, -50.0, 25.0), (0.0, 0.0, 25.0)])
@pytest.mark.parametrize("echo,m", [("one-way", 1.0), ("two-way", 2.0)])
def test_offset_of_scaled_free_space_against_quadrature(bs, echo, m):
    # a path gain c(cell) times the cell-averaged free-space gain has offset m 10 log10 c;
    # bs directly above the lower-left cell (5 m below the plane) is the hardest cell
    rng = np.random.default_rng(3)
    cc = plane()
    scale_db = rng.uniform(-12, 6, cc.shape[:2])
    pg = np.empty(cc.shape[:2])
    for j in range(cc.shape[0]):
        for i in range(cc.shape[1]):
            pg[j, i] = 10 ** (scale_db[j, i] / 10) * cell_average_fs(cc[j, i], 10.0, bs)
    res = offset_from_path_gain(pg, cc, bs=bs, frequency=F, cell_size=(10, 10), echo=echo)
    # the 8 x 8 midpoint rule is within 0.05 dB of the quadrature even right below the BS
    np.testing.assert_allclose(res.map.offset_db, m * scale_db, atol=0.05 * m)
    far = np.hypot(cc[..., 0] - bs[0], cc[..., 1] - bs[1]) > 30
    np.testing.assert_allclose(res.map.offset_db[far], m * scale_db[far], atol=2e-3 * m)
    np.testing.assert_allclose(res.map.x, cc[0, :, 0] - bs[0])
    np.testing.assert_allclose(res.map.y, cc[:, 0, 1] - bs[1])
    assert res.no_path == res.clipped_low == res.clipped_high == 0


def test_cell_average_differs_from_the_centre_value_near_the_bs():
    # the reason for the cell average: right below the BS the centre's free-space gain is
    # 1.5 dB above the cell's mean (a plain centre reference would read +1.5 dB of shadow)
    c = np.array([0.0, 0.0, 30.0])
    avg = cell_average_fs(c, 10.0, (0.0, 0.0, 25.0))
    centre = (LAM / (4 * math.pi * 5.0)) ** 2
    assert 10 * math.log10(centre / avg) > 1.0


def test_no_path_and_clipping():
    cc = plane(nx=3, ny=2)
    bs = (100.0, -50.0, 25.0)
    fs = np.array([[cell_average_fs(cc[j, i], 10.0, bs) for i in range(3)] for j in range(2)])
    pg = fs * np.array([[0.0, 1e-4, 1.0], [5.0, 1e3, 0.0]])  # one-way -/-40/0/7/30/- dB
    res = offset_from_path_gain(
        pg, cc, bs=bs, frequency=F, cell_size=(10, 10), echo="two-way", clip_db=(-60, 20)
    )
    want = np.array([[-60.0, -60.0, 0.0], [20 * math.log10(5.0), 20.0, -60.0]])
    np.testing.assert_allclose(res.map.offset_db, want, atol=0.02)  # midpoint rule, 20 m off
    assert (res.no_path, res.clipped_low, res.clipped_high) == (2, 1, 1)
    assert np.isneginf(res.one_way_db[0, 0]) and abs(res.one_way_db[0, 1] + 40) < 0.01
    assert "2 of 6 cells had no path" in res.summary()


def _bad_rotated():
    cc = plane()
    cc[..., 0] += 0.5 * cc[..., 1]  # a sheared (rotated) grid: x varies along rows
    return {"cell_centers": cc}


def _bad_tilted():
    cc = plane()
    cc[..., 2] += 0.1 * cc[..., 0]
    return {"cell_centers": cc}


@pytest.mark.parametrize(
    "change,field",
    [
        (_bad_rotated, "cell_centers"),
        (_bad_tilted, "cell_centers"),
        (lambda: {"path_gain": np.ones((3, 5))}, "path_gain"),
        (lambda: {"path_gain": -np.ones((4, 5))}, "path_gain"),
        (lambda: {"path_gain": np.full((4, 5), np.nan)}, "path_gain"),
        (lambda: {"echo": "three-way"}, "echo"),
        (lambda: {"clip_db": (10, -10)}, "clip_db"),
        (lambda: {"clip_db": (-200, 0)}, "clip_db"),
        (lambda: {"frequency": 0.0}, "frequency"),
        (lambda: {"bs": (0.0, 0.0)}, "bs"),
        (lambda: {"cell_size": (10.0, 0.0)}, "cell_size"),
    ],
)
def test_conversion_refuses_bad_input(change, field):
    kw = {
        "path_gain": np.ones((4, 5)),
        "cell_centers": plane(),
        "bs": (0.0, 0.0, 25.0),
        "frequency": F,
        "cell_size": (10.0, 10.0),
    }
    kw.update(change())
    pg, cc = kw.pop("path_gain"), kw.pop("cell_centers")
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        offset_from_path_gain(pg, cc, **kw)


class FakeRadioMap:
    """What from_sionna reads of a Sionna PlanarRadioMap (arrays with .numpy())."""

    def __init__(self, pg, cc, cell=(10.0, 10.0), frequency=F):
        self.path_gain = SimpleNamespace(numpy=lambda: pg)
        self.cell_centers = SimpleNamespace(numpy=lambda: cc)
        self.cell_size = np.asarray(cell)
        self._wavelength = np.array([SPEED_OF_LIGHT / frequency])


def test_from_sionna_reads_a_radio_map():
    cc = plane()
    bs = (130.0, -20.0, 25.0)
    pg = np.stack([np.ones((4, 5)), 0.5 * np.ones((4, 5))])  # two transmitters
    a = from_sionna(FakeRadioMap(pg, cc), bs=bs, altitude=30.0, tx=1)
    b = offset_from_path_gain(pg[1], cc, bs=bs, frequency=F, cell_size=(10, 10))
    np.testing.assert_array_equal(a.map.offset_db, b.map.offset_db)
    with pytest.raises(ConfigError, match="field 'altitude'"):
        from_sionna(FakeRadioMap(pg, cc), bs=bs, altitude=20.0)
    with pytest.raises(ConfigError, match="field 'tx'"):
        from_sionna(FakeRadioMap(pg, cc), bs=bs, tx=2)


def test_map_file_round_trip_with_provenance(tmp_path):
    rng = np.random.default_rng(0)
    cc = plane(nx=6, ny=3)
    res = offset_from_path_gain(
        rng.uniform(1e-9, 1e-7, (3, 6)),
        cc,
        bs=(110.0, -40.0, 20.0),
        frequency=F,
        cell_size=(10, 10),
        provenance={"scene": 'a "quoted" scene', "samples_per_tx": 1000},
    )
    path = tmp_path / "m.toml"
    path.write_text(map_toml(res.map, "round trip", provenance=res.provenance))
    back = load_channel_map(path)
    np.testing.assert_allclose(back.offset_db, res.map.offset_db, atol=5e-5)
    np.testing.assert_array_equal(back.x, res.map.x)
    import tomllib

    prov = tomllib.loads(path.read_text())["provenance"]
    assert prov["scene"] == 'a "quoted" scene' and prov["echo"] == "two-way"
    assert prov["bs"] == [110.0, -40.0, 20.0] and prov["no_path_cells"] == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('x = [0, 1]\ny = [0, 1]\noffset_db = [[0, 0], [0, 0]]\nprovenance = "x"\n')
    with pytest.raises(ConfigError, match="field 'provenance'"):
        load_channel_map(bad)


# -- the commands ----------------------------------------------------------------------------
SIONNA_ARGS = ["map", "sionna", "--scene", "munich", "--bs", "130", "-20", "25"]
SIONNA_ARGS += ["--altitude", "30", "--size", "50", "--cell", "10"]


def _fake_tracer(monkeypatch, calls):
    def compute(scene, *, bs, altitude, size, cell, **kw):
        calls.append((scene, tuple(bs), altitude, size, cell, kw))
        n = round(size / cell)
        c = bs[0] - size / 2 + cell * (np.arange(n) + 0.5)
        d = bs[1] - size / 2 + cell * (np.arange(n) + 0.5)
        X, Y = np.meshgrid(c, d)
        cc = np.stack([X, Y, np.full_like(X, altitude)], axis=-1)
        pg = np.full((1, n, n), 1e-8)
        pg[0, 0, 0] = 0.0  # one unreached cell
        return FakeRadioMap(pg, cc, (cell, cell), kw["frequency"])

    monkeypatch.setattr(raytrace, "compute_radio_map", compute)
    monkeypatch.setattr(raytrace, "sionna_version", lambda: "9.9.9")


def test_map_sionna_writes_a_map_with_provenance(tmp_path, monkeypatch, capsys):
    calls = []
    _fake_tracer(monkeypatch, calls)
    out = tmp_path / "maps" / "city.toml"
    args = [*SIONNA_ARGS, "--samples", "1e4", "--echo", "one-way", "--out", str(out)]
    assert cli.main(args) == 0
    assert calls[0][:5] == ("munich", (130.0, -20.0, 25.0), 30.0, 50.0, 10.0)
    assert calls[0][5]["samples"] == 10_000 and calls[0][5]["max_depth"] == 4
    m = load_channel_map(out)
    assert m.offset_db.shape == (5, 5)
    np.testing.assert_allclose(m.x, [-20, -10, 0, 10, 20])
    assert m.offset_db[0, 0] == -60.0  # the unreached cell holds the clip's LO
    import tomllib

    doc = tomllib.loads(out.read_text())
    prov = doc["provenance"]
    assert prov["scene"] == "munich" and prov["sionna_rt_version"] == "9.9.9"
    assert prov["command"].startswith("scc-opt map sionna --scene munich")
    assert prov["echo"] == "one-way" and prov["no_path_cells"] == 1
    assert prov["frequency_hz"] == 3.5e9 and prov["altitude_m"] == 30.0
    assert "1 of 25 cells had no path" in capsys.readouterr().err
    assert cli.main(args) == 0  # its own file: replaced


def test_map_sionna_never_overwrites_a_users_file(tmp_path, monkeypatch, capsys):
    calls = []
    _fake_tracer(monkeypatch, calls)
    out = tmp_path / "mine.toml"
    out.write_text("my notes\n")
    assert cli.main([*SIONNA_ARGS, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "was not written by scc-opt map sionna" in err and err.count("\n") == 1
    assert out.read_text() == "my notes\n" and calls == []  # refused before any ray tracing
    quoting = "my notes on\n# written by scc-opt map sionna: ...\n"  # the mark, not on line 1
    out.write_text(quoting)
    assert cli.main([*SIONNA_ARGS, "--out", str(out)]) == 2
    assert out.read_text() == quoting and calls == []


@pytest.mark.parametrize(
    "extra,field",
    [
        (["--cell", "7"], "--cell"),
        (["--samples", "nan"], "--samples"),
        (["--frequency", "-1"], "--frequency"),
        (["--clip", "10", "-10"], "--clip"),
    ],
)
def test_map_sionna_refuses_bad_options(tmp_path, monkeypatch, capsys, extra, field):
    calls = []
    _fake_tracer(monkeypatch, calls)
    out = tmp_path / "m.toml"
    assert cli.main([*SIONNA_ARGS, *extra, "--out", str(out)]) == 2
    assert f"field '{field}'" in capsys.readouterr().err
    assert not out.exists() and calls == []


def test_map_sionna_without_the_extra_names_it(tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "sionna" else real(n, *a)
    )
    out = tmp_path / "m.toml"
    assert cli.main([*SIONNA_ARGS, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install "scc-opt[rt]"' in err
    assert "Traceback" not in err and not out.exists()


def test_find_llvm_prefers_the_variable_then_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/opt/llvm/libLLVM.so")
    assert raytrace.find_llvm() == "/opt/llvm/libLLVM.so"
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH")
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "libLLVM.so.23.1").write_text("")
    monkeypatch.setattr(raytrace.sys, "prefix", str(tmp_path))
    monkeypatch.setattr(raytrace.sys, "base_prefix", str(tmp_path))
    assert raytrace.find_llvm() == str(tmp_path / "lib" / "libLLVM.so.23.1")
    (tmp_path / "lib" / "libLLVM.so.23.1").unlink()
    assert raytrace.find_llvm() is None


def test_map_show_draws_a_shipped_map_and_keeps_a_users_png(tmp_path, capsys):
    src = ROOT / "experiments" / "maps" / "munich-rt.toml"
    out = tmp_path / "munich.png"
    assert cli.main(["map", "show", str(src), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and b"scc-opt map show" in data[:4096]
    assert cli.main(["map", "show", str(src), "--out", str(out), "--radius", "80"]) == 0
    user = tmp_path / "photo.png"
    user.write_bytes(b"\x89PNG\r\n\x1a\nnot ours")
    assert cli.main(["map", "show", str(src), "--out", str(user)]) == 2
    assert user.read_bytes() == b"\x89PNG\r\n\x1a\nnot ours"
    assert "was not written by scc-opt map show" in capsys.readouterr().err


def test_map_show_draws_a_results_folders_trajectories(tmp_path, monkeypatch):
    exp = tmp_path / "tiny.toml"
    exp.write_text(
        'scenario = "paper"\nseeds = 1\nsteps = 12\nplanners = ["aif-one-step", "efe-n10"]\n'
    )
    res = tmp_path / "res"
    assert cli.main(["run", str(exp), "--out", str(res), "--no-figures", "--quiet"]) == 0
    src = ROOT / "experiments" / "maps" / "florence-rt.toml"
    out = tmp_path / "with-runs.png"
    assert cli.main(["map", "show", str(src), "--results", str(res), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert cli.main(["map", "show", str(src), "--results", str(tmp_path), "--out", str(out)]) == 2


@pytest.mark.parametrize("name", ["munich-rt", "florence-rt"])
def test_shipped_city_maps_cross_shadow_and_line_of_sight(name):
    # each site was chosen so the paper's 100 m circle crosses both (scripts/make_city_maps.sh)
    m = load_channel_map(ROOT / "experiments" / "maps" / f"{name}.toml")
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    o = m.offset(100 * np.cos(phi), 100 * np.sin(phi))
    assert 0.2 < np.mean(o < -6.0) < 0.7  # shadowed: below -3 dB one way
    assert np.mean(o > -1.0) > 0.3  # line of sight
    import tomllib

    prov = tomllib.loads((ROOT / "experiments" / "maps" / f"{name}.toml").read_text())
    assert prov["provenance"]["generator"] == "scc-opt map sionna"
    assert prov["provenance"]["samples_per_tx"] == 4_000_000


def test_map_sionna_names_a_bad_scene_before_importing_the_tracer(tmp_path, capsys):
    out = tmp_path / "m.toml"
    args = ["map", "sionna", "--scene", "atlantis", "--bs", "0", "0", "25", "--altitude", "30"]
    assert cli.main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "field '--scene'" in err and "munich" in err and not out.exists()
