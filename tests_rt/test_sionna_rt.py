"""The ray-tracing import end to end with Sionna RT itself (design.md, "Ray-traced channel
maps"). Run by ``.ci/rt`` in a venv with the ``rt`` extra; it fails, never skips, without it.
Small grids and few rays: the whole file takes seconds on a 2-core CPU."""

import json
import tomllib

import numpy as np

from scc_opt import cli
from scc_opt.model.channel import load_channel_map
from scc_opt.model.raytrace import compute_radio_map, from_sionna, import_sionna


def test_sionna_rt_is_importable_with_a_usable_llvm():
    rt = import_sionna()  # raises (test fails) without the extra or an LLVM
    assert hasattr(rt, "RadioMapSolver")


def test_free_space_offset_is_zero_where_the_plane_is_reached():
    rm = compute_radio_map(
        "empty", bs=(0.0, 0.0, 25.0), altitude=30.0, size=200.0, cell=10.0, samples=4_000_000
    )
    res = from_sionna(rm, bs=(0.0, 0.0, 25.0), altitude=30.0, echo="one-way")
    reached = np.isfinite(res.one_way_db)
    assert reached.mean() > 0.99
    assert np.abs(res.map.offset_db[reached]).max() <= 0.5  # dB


def test_a_users_own_radio_map_converts_like_the_command(tmp_path):
    rt = import_sionna()
    import mitsuba as mi

    scene = rt.load_scene(rt.scene.simple_street_canyon, merge_shapes=True)
    scene.frequency = 3.5e9
    scene.tx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.rx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.add(rt.Transmitter("bs", position=mi.Point3f(10.0, 0.0, 25.0)))
    rm = rt.RadioMapSolver()(
        scene,
        center=mi.Point3f(10.0, 0.0, 30.0),
        orientation=mi.Point3f(0.0, 0.0, 0.0),
        size=mi.Point2f(100.0, 100.0),
        cell_size=mi.Point2f(10.0, 10.0),
        samples_per_tx=200_000,
        max_depth=4,
        diffraction=True,
        seed=42,
    )
    mine = from_sionna(rm, bs=(10.0, 0.0, 25.0), altitude=30.0)  # frequency from the scene
    out = tmp_path / "canyon.toml"
    args = ["map", "sionna", "--scene", "simple_street_canyon", "--bs", "10", "0", "25"]
    args += ["--altitude", "30", "--size", "100", "--cell", "10", "--samples", "2e5"]
    assert cli.main([*args, "--out", str(out)]) == 0
    theirs = load_channel_map(out)
    np.testing.assert_allclose(theirs.x, mine.map.x)
    np.testing.assert_allclose(theirs.offset_db, mine.map.offset_db, atol=1e-4)  # 4 decimals
    assert mine.map.offset_db.min() < -3.0  # the canyon's walls shadow part of the plane


def test_map_then_fifty_steps_of_coupled_n10(tmp_path, capsys):
    maps = tmp_path / "maps"
    args = ["map", "sionna", "--scene", "simple_street_canyon", "--bs", "0", "0", "25"]
    args += ["--altitude", "30", "--size", "240", "--cell", "10", "--samples", "2e5"]
    assert cli.main([*args, "--out", str(maps / "canyon.toml")]) == 0
    prov = tomllib.loads((maps / "canyon.toml").read_text())["provenance"]
    assert prov["scene"] == "simple_street_canyon" and prov["samples_per_tx"] == 200_000
    assert cli.main(["map", "show", str(maps / "canyon.toml")]) == 0
    assert (maps / "canyon.png").stat().st_size > 10_000
    (tmp_path / "canyon-scenario.toml").write_text(
        'base = "paper"\nchannel = "map"\nchannel_map = "maps/canyon.toml"\n'
        "path_loss_exponent = 4\nref_range = 100.0\n"
    )
    (tmp_path / "canyon.toml").write_text(
        'scenario = "canyon-scenario.toml"\nseeds = 1\nsteps = 50\n'
        'planners = ["coupled-n10", "coupled-n10-blind"]\n'
    )
    out = tmp_path / "res"
    assert cli.main(["run", str(tmp_path / "canyon.toml"), "--out", str(out), "--quiet"]) == 0
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [r["planner"] for r in rows] == ["coupled-n10", "coupled-n10-blind"]
    for r in rows:
        assert np.isfinite(r["total_cost"]["mean"]) and 1 <= r["mean_subcarriers"] <= 64
    assert cli.main(["map", "show", str(maps / "canyon.toml"), "--results", str(out)]) == 0


def test_a_base_station_inside_a_building_or_outside_the_scene_is_refused(tmp_path, capsys):
    out = tmp_path / "m.toml"
    base = ["map", "sionna", "--scene", "munich", "--altitude", "30", "--size", "100"]
    # (0, 0, 25) in Munich is inside a building: every probe ray meets a wall from behind
    for bs, what in ((["0", "0", "25"], "inside an object"), (["5000", "0", "25"], "outside")):
        assert cli.main([*base, "--bs", *bs, "--samples", "1e4", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "field '--bs'" in err and what in err and err.count("\n") == 1
        assert not out.exists()
