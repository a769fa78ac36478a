"""Position-dependent channels: path loss, the CKM, and their use in the loop and planners.

Every check compares against an independent computation: the path-loss formula written
out, finite differences, the grid values of the map file, a plain-numpy Kalman filter fed
the same R sequence, and brute force over every k schedule.
"""

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from scc_opt import cli
from scc_opt.core.errors import ConfigError
from scc_opt.model import load_scenario
from scc_opt.model.channel import RHO_CLAMP, ChannelMap, load_channel_map
from scc_opt.planning.sensing.program import CoupledSensing
from scc_opt.planning.specs import load_planner
from scc_opt.simulation.single import noise_streams, simulate

from .conftest import random_spd

ROOT = Path(__file__).resolve().parents[1]
C_LIGHT = 3e8


def crlb_range_variance(snr, k, K=64, B=200e6):
    """sigma_r^2 = c^2 / (8 pi^2 gamma (k/K)^2 B^2), written out independently."""
    return C_LIGHT**2 / (8 * math.pi**2 * snr * (k / K) ** 2 * B**2)


def write_map(path: Path, x, y, o) -> Path:
    rows = ",\n".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in o)
    path.write_text(
        f"x = {[float(v) for v in x]}\ny = {[float(v) for v in y]}\noffset_db = [\n{rows}\n]\n"
    )
    return path


@pytest.fixture
def small_map(tmp_path):
    rng = np.random.default_rng(3)
    x = np.array([-120.0, -40.0, 10.0, 60.0, 130.0])
    y = np.array([-110.0, -20.0, 50.0, 140.0])
    o = rng.uniform(-12.0, 6.0, size=(y.size, x.size))
    return write_map(tmp_path / "m.toml", x, y, o), x, y, o


# ------------------------------------------------------------------------------ snr(x)
@pytest.mark.parametrize("exponent, ref", [(2.0, 100.0), (4.0, 100.0), (3.0, 50.0)])
def test_path_loss_matches_the_formula(exponent, ref):
    sc = load_scenario("paper", channel="path-loss", path_loss_exponent=exponent, ref_range=ref)
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(20, 400, 50), rng.uniform(-7, 7, 50), np.zeros((50, 2))])
    expected = 10.0 * (ref / x[:, 0]) ** exponent
    np.testing.assert_allclose(sc.sensing.snr_at(x), expected, rtol=1e-13)
    np.testing.assert_allclose(sc.sensing.snr_at(x[3]), expected[3], rtol=1e-13)
    # R(k, x) from the CRLB at the local SNR; the AOA variance stays 5 degrees
    for i in range(5):
        R = sc.sensing.R(7, x[i])
        np.testing.assert_allclose(R[0, 0], crlb_range_variance(expected[i], 7), rtol=1e-12)
        np.testing.assert_allclose(R[1, 1], math.radians(5.0) ** 2, rtol=1e-15)
        assert R[0, 1] == R[1, 0] == 0.0


def test_paper_scenario_is_path_loss_at_the_reference_range():
    sc = load_scenario("paper", channel="path-loss")
    x = np.array([100.0, 0.3, 1.0, 0.1])
    assert sc.sensing.snr_at(x) == pytest.approx(10.0, rel=1e-15)
    np.testing.assert_allclose(sc.sensing.R(5, x), load_scenario("paper").sensing.R(5), rtol=1e-15)


def _fd_grad(f, x, h):
    g = np.zeros(4)
    for j in range(4):
        e = np.zeros(4)
        e[j] = h[j]
        g[j] = (f(x + e) - f(x - e)) / (2 * h[j])
    return g


@pytest.mark.parametrize("channel", ["path-loss-2", "path-loss-4", "map"])
def test_snr_gradient_agrees_with_finite_differences(channel, small_map):
    if channel == "map":
        path, *_ = small_map
        sc = load_scenario("paper", channel="map", channel_map=str(path))
    else:
        sc = load_scenario("paper", channel="path-loss", path_loss_exponent=int(channel[-1]))
    sens = sc.sensing
    rng = np.random.default_rng(1)
    n = 30
    rho = rng.uniform(30, 110, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    X = np.column_stack([rho, psi, rng.normal(size=n), rng.normal(size=n)])
    G = sens.snr_grad(X)
    assert G.shape == (n, 4)
    np.testing.assert_array_equal(G[:, 2:], 0.0)
    for i in range(n):
        fd = _fd_grad(sens.snr_at, X[i], h=np.array([1e-4, 1e-6, 1e-4, 1e-4]))
        scale = np.abs(G[i]).max()
        np.testing.assert_allclose(G[i], fd, rtol=1e-6, atol=1e-6 * scale)
        np.testing.assert_allclose(sens.snr_grad(X[i]), G[i], rtol=1e-13)


def test_map_returns_its_grid_values_at_the_nodes(small_map):
    path, x, y, o = small_map
    cmap = load_channel_map(path)
    Xg, Yg = np.meshgrid(x, y)  # rows follow y
    np.testing.assert_allclose(cmap.offset(Xg, Yg), o, atol=1e-9)
    # and the SNR at a node's state is the path loss times 10^(o/10)
    sc = load_scenario("paper", channel="map", channel_map=str(path), path_loss_exponent=2)
    for j, i in [(0, 0), (1, 3), (3, 4), (2, 2)]:
        X, Y = x[i], y[j]
        rho, psi = math.hypot(X, Y), math.atan2(Y, X)
        expected = 10.0 * (100.0 / rho) ** 2 * 10 ** (o[j, i] / 10)
        got = sc.sensing.snr_at(np.array([rho, psi, 0.0, 0.0]))
        assert got == pytest.approx(expected, rel=1e-9)


def test_the_map_clamps_to_its_edge_outside_the_grid(small_map):
    path, x, y, o = small_map
    cmap = load_channel_map(path)
    # beyond a corner: the corner value; beyond an edge: the edge's interpolated value
    assert cmap.offset(1e6, 1e6) == pytest.approx(o[-1, -1], abs=1e-9)
    assert cmap.offset(-1e9, -1e9) == pytest.approx(o[0, 0], abs=1e-9)
    for Y in (-60.0, 0.0, 90.0):
        assert cmap.offset(500.0, Y) == pytest.approx(float(cmap.offset(x[-1], Y)), abs=1e-12)
        gx, gy = cmap.offset_grad(500.0, Y)
        assert gx == 0.0 and np.isfinite(gy)
    sc = load_scenario("paper", channel="map", channel_map=str(path), path_loss_exponent=4)
    extreme = np.array(
        [
            [0.0, 0.0, 0, 0],
            [-5.0, 1.0, 0, 0],
            [1e50, 2.0, 0, 0],
            [1e-300, -3.0, 0, 0],
            [np.nan, 0.0, 0, 0],
        ]
    )
    g = sc.sensing.snr_at(extreme[:4])
    assert np.all(np.isfinite(g)) and np.all(g > 0)
    assert np.all(np.isfinite(sc.sensing.snr_grad(extreme[:4])))
    # the range clamp: [1e-2, 1e2] x ref_range
    far = sc.sensing.snr_at(np.array([1e50, 0.3, 0, 0]))
    at_clamp = sc.sensing.snr_at(np.array([RHO_CLAMP[1] * 100.0, 0.3, 0, 0]))
    assert far == pytest.approx(at_clamp, rel=1e-12)
    assert np.isfinite(sc.sensing.info_coeff(extreme)).all()


def test_aoa_variance_scales_with_snr_only_when_asked():
    x = np.array([200.0, 0.0, 0.0, 0.0])
    off = load_scenario("paper", channel="path-loss")
    on = load_scenario("paper", channel="path-loss", aoa_scales_with_snr=True)
    st2 = math.radians(5.0) ** 2
    assert off.sensing.aoa_variance(x) == pytest.approx(st2, rel=1e-15)
    assert on.sensing.aoa_variance(x) == pytest.approx(st2 * 4.0, rel=1e-12)  # gamma/4 at 2x


def test_log_det_r_separates_so_the_paper_rule_ignores_the_channel():
    sc = load_scenario("ckm-zones", alpha=1e-2)
    ks = np.arange(1, sc.sensing.K + 1)
    rng = np.random.default_rng(4)
    for _ in range(6):
        x = np.array([rng.uniform(60, 140), rng.uniform(-np.pi, np.pi), 0.0, 0.0])
        J = sc.sensing_cost(ks, x)
        assert int(ks[np.argmin(J)]) == sc.k_star() == 10
        # J_s(k, x) - J_s(k) = -beta log(gamma(x) / gamma_0), the same for every k
        d = J - sc.sensing_cost(ks)
        np.testing.assert_allclose(d, -math.log(sc.sensing.snr_at(x) / 10.0), rtol=1e-9)


# ------------------------------------------------------------------------------ bad maps
BAD_MAPS = {
    "missing": (None, "No such file|not found"),
    "ragged": ("x = [0.0, 1.0, 2.0]\ny = [0.0, 1.0]\noffset_db = [[0, 1, 2], [0, 1]]\n", "row 1"),
    "non-monotone": (
        "x = [0.0, 2.0, 1.0]\ny = [0.0, 1.0]\noffset_db = [[0, 1, 2], [0, 1, 2]]\n",
        "strictly increasing",
    ),
    "nan": ("x = [0.0, 1.0]\ny = [0.0, 1.0]\noffset_db = [[0, nan], [0, 1]]\n", "finite"),
    "shape": ("x = [0.0, 1.0]\ny = [0.0, 1.0, 2.0]\noffset_db = [[0, 1], [0, 1]]\n", "rows"),
    "unknown-key": (
        "x = [0.0, 1.0]\ny = [0.0, 1.0]\noffset_db = [[0, 1], [0, 1]]\nz = 3\n",
        "unknown key",
    ),
    "bool-offset": (
        "x = [0.0, 1.0]\ny = [0.0, 1.0]\noffset_db = [[0, true], [0, 1]]\n",
        "true/false is not a number",
    ),
    "string-offset": ("x = [0.0, 1.0]\ny = [0.0, 1.0]\noffset_db = [[0, '1'], [0, 1]]\n", "dB"),
    "bool-axis": ("x = [0.0, true]\ny = [0.0, 1.0]\noffset_db = [[0, 1], [0, 1]]\n", "metres"),
}
BAD_FIELDS = {
    "ragged": "offset_db",
    "non-monotone": "x",
    "nan": "offset_db",
    "shape": "offset_db",
    "bool-offset": "offset_db",
    "string-offset": "offset_db",
    "bool-axis": "x",
}


@pytest.mark.parametrize("case", sorted(BAD_MAPS))
def test_bad_map_files_exit_2_write_nothing_and_name_file_and_field(case, tmp_path, capsys):
    text, pattern = BAD_MAPS[case]
    mpath = tmp_path / "bad-map.toml"
    if text is not None:
        mpath.write_text(text)
    exp = tmp_path / "e.toml"
    exp.write_text(
        'scenario = "paper"\nseeds = 1\nsteps = 3\nplanners = ["aif-one-step"]\n'
        '[scenario_overrides]\nchannel = "map"\nchannel_map = "bad-map.toml"\n'
    )
    out = tmp_path / "out"
    assert cli.main(["run", str(exp), "--out", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "bad-map.toml" in err and "Traceback" not in err
    assert pytest.approx(0) == len(list(tmp_path.glob("out*")))
    import re

    assert re.search(pattern, err), err
    if case in BAD_FIELDS:
        assert f"field '{BAD_FIELDS[case]}'" in err
    if case == "unknown-key":
        assert "field 'z'" in err
    with pytest.raises(ConfigError, match="bad-map.toml"):
        load_scenario("paper", channel="map", channel_map=str(mpath))


def test_channel_map_is_required_for_the_map_channel():
    with pytest.raises(ConfigError, match="channel_map"):
        load_scenario("paper", channel="map")
    with pytest.raises(ConfigError, match="channel"):
        load_scenario("paper", channel="ray-tracing")
    with pytest.raises(ConfigError, match="path_loss_exponent"):
        load_scenario("paper", channel="path-loss", path_loss_exponent=-1)
    with pytest.raises(ConfigError, match="strictly increasing"):
        ChannelMap([0.0, 0.0], [0.0, 1.0], [[0, 0], [0, 0]])


def test_map_paths_are_relative_to_the_file_that_names_them(small_map, tmp_path):
    path, *_ = small_map
    sub = tmp_path / "exp"
    sub.mkdir()
    (sub / "maps").mkdir()
    (sub / "maps" / "m.toml").write_text(path.read_text())
    (sub / "scen.toml").write_text('base = "paper"\nchannel = "map"\nchannel_map = "maps/m.toml"\n')
    sc = load_scenario(sub / "scen.toml")
    assert Path(sc.sensing.channel_map.source).resolve() == (sub / "maps" / "m.toml").resolve()
    # [sweep] values are relative to the experiment file
    (sub / "e.toml").write_text(
        'scenario = "paper"\nseeds = 1\nsteps = 4\nplanners = ["aif-one-step"]\n'
        '[sweep]\nchannel = ["map"]\nchannel_map = ["maps/m.toml"]\n'
    )
    out = tmp_path / "o"
    assert cli.main(["run", str(sub / "e.toml"), "--out", str(out), "--no-figures"]) == 0
    assert json.loads((out / "summary.json").read_text())["rows"][0]["k_by_snr_zone"]


# ------------------------------------------------------------------------------ the loop
def test_constant_channel_keys_change_nothing():
    a = load_scenario("paper")
    b = load_scenario("paper", channel="constant", path_loss_exponent=4, aoa_scales_with_snr=True)
    # a path loss of exponent 0 is constant too, but runs the position-dependent code path
    c = load_scenario("paper", channel="path-loss", path_loss_exponent=0)
    p = load_planner("aif-one-step", a)
    ra, rb, rc = simulate(a, p, 3, 80), simulate(b, p, 3, 80), simulate(c, p, 3, 80)
    assert ra.total_cost == rb.total_cost
    np.testing.assert_array_equal(ra.x, rb.x)
    np.testing.assert_allclose(rc.x, ra.x, rtol=1e-12)
    np.testing.assert_allclose(rc.covs, ra.covs, rtol=1e-12)
    np.testing.assert_allclose(rc.sensing_costs, ra.sensing_costs, rtol=1e-12)
    np.testing.assert_array_equal(ra.snr, 10.0)


def test_filter_with_r_at_the_predicted_mean_equals_an_independent_kalman_filter():
    sc = load_scenario("path-loss")
    planner = load_planner("efe-n10", sc)
    seed, T = 5, 60
    run = simulate(sc, planner, seed, T)
    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    B = np.vstack([0.5 * dt**2 * np.eye(2), dt * np.eye(2)])
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q = np.diag([1e-2, 1e-3, 1e-2, 1e-3])
    st2 = math.radians(5.0) ** 2

    def snr(x):
        return 10.0 * (100.0 / x[0]) ** 4

    _, g_meas, _ = noise_streams(seed)
    e = g_meas.standard_normal((T, 2))
    m, W = run.means[0].copy(), run.covs[0].copy()
    for t in range(T):
        k, u = run.k[t], run.u[t]
        xt = run.x[t + 1]
        # the measurement noise is drawn at the true state's R
        std = np.sqrt([crlb_range_variance(snr(xt), k), st2])
        np.testing.assert_allclose(run.y[t], C @ xt + std * e[t], rtol=1e-12, atol=1e-12)
        assert run.snr[t] == pytest.approx(snr(xt), rel=1e-12)
        js = 1e-3 * k**2 + math.log(crlb_range_variance(snr(xt), k) * st2)
        assert run.sensing_costs[t] == pytest.approx(js, rel=1e-12)
        # the filter uses R at its predicted mean, information form
        mp = A @ m + B @ u
        Wp = A @ W @ A.T + Q
        R = np.diag([crlb_range_variance(snr(mp), k), st2])
        info = np.linalg.inv(Wp) + C.T @ np.linalg.inv(R) @ C
        W = np.linalg.inv(info)
        m = W @ (C.T @ np.linalg.inv(R) @ run.y[t] + np.linalg.solve(Wp, mp))
        np.testing.assert_allclose(run.means[t + 1], m, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(run.covs[t + 1], W, rtol=1e-8, atol=1e-14)
        m, W = run.means[t + 1], run.covs[t + 1]


# ------------------------------------------------------------------------------ planners
def _brute_force(sc, prog, W, a, K):
    """min over every schedule of sum tr(Gamma P) + J(s, a), in plain numpy."""
    A = np.array(sc.dynamics.A)
    Q = np.array(sc.dynamics.Q)
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    st2 = math.radians(5.0) ** 2
    alpha, beta = sc.goal.alpha, sc.goal.beta
    best, arg = math.inf, None
    for ks in itertools.product(range(1, K + 1), repeat=prog.N):
        P, f = W, 0.0
        for tau, k in enumerate(ks):
            M = A @ P @ A.T + Q
            R = np.diag([1.0 / (a[tau] * k**2), st2])
            P = np.linalg.inv(np.linalg.inv(M) + C.T @ np.linalg.inv(R) @ C)
            f += np.trace(prog.gammas[tau] @ P) + alpha * k**2 + beta * math.log(R[0, 0] * st2)
        if f < best:
            best, arg = f, ks
    return best, np.array(arg)


@pytest.mark.parametrize("N", [1, 2])
@pytest.mark.parametrize("alpha", [1e-3, 3e-2, 0.3])
def test_coupled_program_with_a_vector_a_tau_equals_brute_force(N, alpha):
    K = 8
    sc = load_scenario("paper", K=K, alpha=alpha)
    rng = np.random.default_rng(int(alpha * 1e4) + N)
    prog = CoupledSensing(sc, N, integer="exact", sensing_tol=1e-10, time_limit_s=600)
    a0 = sc.sensing.info_coeff()
    for _ in range(3):
        W = random_spd(rng, 4, scale=rng.uniform(0.01, 3.0))
        a = a0 * np.exp(rng.uniform(-3.0, 2.0, N))
        res = prog.solve(W, info_coeff=a)
        best, k_best = _brute_force(sc, prog, W, a, K)
        assert res.objective == pytest.approx(best, rel=1e-9, abs=1e-9)
        assert res.bound <= res.objective + 1e-9
        if res.status == "optimal":
            assert res.objective - best <= 1e-7 * max(1.0, abs(best))
        np.testing.assert_array_equal(res.k, k_best)


def test_aware_rule_plans_along_the_planned_trajectory_and_blind_with_the_nominal_snr():
    sc = load_scenario("ckm-zones", alpha=1e-2)
    aware = load_planner("coupled-n10", sc)
    blind = load_planner("coupled-n10-blind", sc)
    rng = np.random.default_rng(9)
    from .conftest import random_belief

    differ = 0
    for step in (150, 170, 190):  # around the blockage
        b = random_belief(rng, sc, step)
        pa, pb = aware.plan(b, step), blind.plan(b, step)
        mu = pa.info["planned_mean"]
        ref = CoupledSensing(sc, 10, integer="round", terminal_Q=aware.terminal_Q)
        expect = ref.solve(b.cov, info_coeff=sc.sensing.info_coeff(mu))
        np.testing.assert_array_equal(pa.k_sequence, expect.k)
        expect_blind = ref.solve(b.cov, info_coeff=np.full(10, sc.sensing.info_coeff()))
        np.testing.assert_array_equal(pb.k_sequence, expect_blind.k)
        differ += int(np.any(pa.k_sequence != pb.k_sequence))
    assert differ >= 1
