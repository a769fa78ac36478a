"""Fleets: the loader, the one-UAV equivalence, the exact allocation against brute force,
certified bounds and the slot budget at every step (design.md, "Fleet")."""

import itertools

import numpy as np
import pytest

import scc_opt as so
from scc_opt.core.errors import ConfigError
from scc_opt.model.fleet import Fleet, fleet_from_dict, load_fleet
from scc_opt.planning.fleet.allocation import equal_split, paper_split
from scc_opt.planning.fleet.program import FleetSensing
from scc_opt.planning.riccati import finite_horizon_weights
from scc_opt.simulation.fleet import fleet_noise_streams, simulate_fleet
from scc_opt.simulation.single import noise_streams

from .conftest import random_spd


def _fleet(uavs, **top):
    return fleet_from_dict({"base": "paper", **top, "uav": uavs}, "test")


# -- loader -------------------------------------------------------------------------------


def test_fleet_file_per_uav_overrides():
    fl = load_fleet("fleet-4")
    assert fl.M == 4 and fl.slot_budget == 64 and not fl.allow_skip
    nominal, windy, priority, far = fl.uavs
    np.testing.assert_array_equal(windy.dynamics.Q, 4 * nominal.dynamics.Q)
    np.testing.assert_array_equal(priority.goal.Q_goal, 10 * nominal.goal.Q_goal)
    assert far.trajectory.rho_offset == 200.0 and far.x0[0] == 200.0
    # shared keys reach every UAV; a default budget follows K
    fl2 = load_fleet("fleet-4", alpha=1e-2, uavs=2)
    assert fl2.M == 2 and all(u.goal.alpha == 1e-2 for u in fl2.uavs)
    assert _fleet([{}], K=32).slot_budget == 32
    assert _fleet([{}], K=32).replace(K=16).slot_budget == 16


@pytest.mark.parametrize(
    "uavs, top, pattern",
    [
        ([{"name": "a"}, {"foo": 1}], {}, r"test: field 'uav\[1\].foo': unknown scenario key"),
        ([{"K": 8}], {}, r"field 'uav\[0\].K': shared by the fleet"),
        ([{"dt": 0.2}], {}, r"field 'uav\[0\].dt': shared by the fleet"),
        ([{"Q": [1, 1, 1]}], {}, r"field 'uav\[0\].Q'"),
        ([{}, {}, {}], {"slot_budget": 2}, r"field 'slot_budget': infeasible"),
        ([{"name": "a"}, {"name": "a"}], {}, r"field 'uav\[1\].name': UAV names must be unique"),
        ([], {}, r"field 'uav': expected one or more"),
        ([{}], {"budget": 3}, r"field 'budget': unknown fleet key"),
        ([{}], {"allow_skip": "yes"}, r"field 'allow_skip'"),
    ],
)
def test_bad_fleets_name_file_and_field(uavs, top, pattern):
    with pytest.raises(ConfigError, match=pattern):
        _fleet(uavs, **top)


def test_a_fleet_file_names_its_channel_map_relative_to_itself(tmp_path, monkeypatch):
    import shutil
    from pathlib import Path

    maps = Path(so.__file__).resolve().parent.parent / "experiments" / "maps"
    (tmp_path / "maps").mkdir()
    shutil.copy(maps / "ckm-zones.toml", tmp_path / "maps" / "ckm.toml")
    (tmp_path / "fleets").mkdir()
    body = (
        'base = "paper"\n[[uav]]\nname = "a"\n[[uav]]\nname = "b"\nchannel = "map"\n'
        'channel_map = "../maps/ckm.toml"\n'
    )
    (tmp_path / "fleets" / "fl.toml").write_text(body)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # not the fleet file's folder
    fl = load_fleet(tmp_path / "fleets" / "fl.toml")
    assert fl.uavs[1].sensing.channel == "map" and fl.uavs[0].sensing.channel == "constant"
    direct = so.load_channel_map(tmp_path / "maps" / "ckm.toml")
    np.testing.assert_array_equal(fl.uavs[1].sensing.channel_map.offset_db, direct.offset_db)
    # a map that is not there: the message names the UAV entry's field and the resolved path
    (tmp_path / "fleets" / "fl.toml").write_text(body.replace("../maps/", "../nomaps/"))
    with pytest.raises(
        ConfigError, match=r"field 'uav\[1\]\.channel_map': .*nomaps.*ckm.toml: file not found"
    ):
        load_fleet(tmp_path / "fleets" / "fl.toml")


def test_skip_allows_a_budget_below_the_fleet_size():
    fl = _fleet([{}, {}, {}], slot_budget=2, allow_skip=True)
    assert fl.k_min == 0 and fl.slot_budget == 2


# -- random streams and the one-UAV fleet ------------------------------------------------------


def test_uav_streams_are_independent_and_uav0_is_simulate():
    a = fleet_noise_streams(7, 3)
    b = noise_streams(7)
    for g, h in zip(a[0], b, strict=True):
        np.testing.assert_array_equal(g.standard_normal(5), h.standard_normal(5))
    draws = [s[0].standard_normal(4) for s in fleet_noise_streams(7, 3)]
    assert not np.allclose(draws[0], draws[1]) and not np.allclose(draws[1], draws[2])


@pytest.mark.parametrize("control", ["efe-n10", "aif-one-step"])
def test_one_uav_fleet_equals_simulate_bit_for_bit(control):
    fl = _fleet([{"name": "solo"}])
    fp = so.load_planner("fleet-paper", fl, control=control)
    fr = simulate_fleet(fl, fp, seed=3, steps=25)
    sc = fl.uavs[0]
    run = so.simulate(sc, so.load_planner(control, sc), seed=3, steps=25)
    for name in ("x", "means", "covs", "u", "y", "control_costs", "sensing_costs", "vfe"):
        got = getattr(fr, name)[:, 0]
        assert np.array_equal(got, getattr(run, name)), name
    assert np.array_equal(fr.k[:, 0], run.k)
    assert fr.total_cost == run.total_cost


# -- allocation rules --------------------------------------------------------------------------


def test_equal_split_rounds_robin():
    ks = np.array([equal_split(3, 10, 64, t) for t in range(6)])
    assert np.all(ks.sum(axis=1) == 10) and set(ks.ravel()) == {3, 4}
    np.testing.assert_array_equal(ks.sum(axis=0), [20, 20, 20])  # the extra one rotates
    np.testing.assert_array_equal(equal_split(4, 64, 64, 0), [16] * 4)


def test_paper_split_by_hand():
    np.testing.assert_array_equal(paper_split([10, 10, 10], 64, False), [10, 10, 10])
    # x = (27.68, 27.68, 8.65): floors 27, 27, 8 and two leftovers to the largest remainders
    np.testing.assert_array_equal(paper_split([32, 32, 10], 64, False), [28, 28, 8])
    np.testing.assert_array_equal(paper_split([32] * 4, 64, False), [16] * 4)
    k = paper_split([64, 1, 1, 1], 5, False)
    assert k.sum() <= 5 and k.min() >= 1


# -- the coupled program against brute force -----------------------------------------------


def _reference_f(sc, W, ks, gammas):
    """Independent evaluation: the Kalman covariance recursion with R(k) from the model,
    no update where k = 0, J_s(k) from the model (0 where skipped)."""
    d = sc.dynamics
    A, C, Q = np.array(d.A), np.array(d.C), np.array(d.Q)
    P, f = np.array(W, dtype=float), 0.0
    for tau, k in enumerate(ks):
        Mm = A @ P @ A.T + Q
        if k == 0:
            P = Mm
        else:
            R = sc.sensing.R(int(k))
            S = C @ Mm @ C.T + R
            P = Mm - Mm @ C.T @ np.linalg.solve(S, C @ Mm)
            f += float(sc.sensing_cost(int(k)))
        f += float(np.trace(gammas[tau] @ P))
    return f


def _brute_force(fleet, Ws, N):
    M, K, b, lo = fleet.M, fleet.K, fleet.slot_budget, fleet.k_min
    gam = []
    for sc in fleet.uavs:
        d, g = sc.dynamics, sc.goal
        w = finite_horizon_weights(
            np.array(d.A),
            np.array(d.B),
            np.array(g.Q_goal),
            np.array(g.R_goal),
            np.array(g.Q_goal),
            N,
        )
        gam.append(w.gammas)
    per = [
        {ks: _reference_f(sc, W, ks, gm) for ks in itertools.product(range(lo, K + 1), repeat=N)}
        for sc, W, gm in zip(fleet.uavs, Ws, gam, strict=True)
    ]
    best, arg = np.inf, None
    for combo in itertools.product(*(list(p) for p in per)):
        k = np.array(combo)
        if np.any(k.sum(axis=0) > b):
            continue
        f = sum(per[i][combo[i]] for i in range(M))
        if f < best:
            best, arg = f, k
    return best, arg


SKIP_MODEL = {"snr": 1e-3, "sigma_theta_deg": 30.0, "alpha": 0.05}


@pytest.mark.parametrize("allow_skip", [False, True])
def test_exact_fleet_schedule_equals_brute_force(allow_skip):
    rng = np.random.default_rng(11)
    top = {"K": 6, "slot_budget": 4 if allow_skip else 7, "allow_skip": allow_skip}
    if allow_skip:
        top.update(SKIP_MODEL)
    fl = _fleet([{"name": "a"}, {"name": "b", "Q_goal": [100.0, 10.0, 1.0, 1.0]}], **top)
    skipped = 0
    for _ in range(3):
        Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(2)]
        best, arg = _brute_force(fl, Ws, 2)
        skipped += int(np.sum(arg == 0))
        prog = FleetSensing(
            fl.uavs,
            2,
            fl.slot_budget,
            allow_skip=allow_skip,
            integer="exact",
            tol=1e-10,
            node_limit=10**5,
            time_limit_s=600,  # never the limit: the outcome must not depend on speed
        )
        res = prog.solve(Ws)
        assert res.status == "optimal"
        assert res.objective == pytest.approx(best, rel=1e-9, abs=1e-9)
        np.testing.assert_array_equal(res.k, arg)
        assert res.bound <= best + 1e-9 * max(1.0, abs(best))
        assert res.gap <= 1e-8 * max(1.0, abs(best))
        # the round mode: a feasible schedule, a bound below the optimum
        rnd = FleetSensing(fl.uavs, 2, fl.slot_budget, allow_skip=allow_skip).solve(Ws)
        assert rnd.objective >= best - 1e-9 * max(1.0, abs(best))
        assert rnd.bound <= best + 1e-9 * max(1.0, abs(best))
        assert np.all(rnd.k.sum(axis=0) <= fl.slot_budget) and rnd.k.min() >= fl.k_min
    if allow_skip:
        assert skipped > 0  # the instances do exercise the skip


def test_bound_never_above_objective_on_closed_loop_beliefs():
    rng = np.random.default_rng(5)
    fl = load_fleet("fleet-4", K=16, slot_budget=20, uavs=3)
    for integer in ("round", "exact"):
        prog = FleetSensing(fl.uavs, 3, fl.slot_budget, integer=integer, time_limit_s=0.3)
        for _ in range(4):
            Ws = [random_spd(rng, 4, scale=rng.uniform(1e-3, 1.0)) for _ in range(fl.M)]
            res = prog.solve(Ws)
            assert res.bound <= res.objective + 1e-12 * max(1.0, abs(res.objective))
            assert np.all(res.k.sum(axis=0) <= fl.slot_budget)
            np.testing.assert_allclose(res.per_uav.sum(), res.objective, rtol=1e-12)


# -- the closed loop ---------------------------------------------------------------------------


@pytest.mark.parametrize("planner", ["fleet-equal", "fleet-paper", "fleet-coupled"])
@pytest.mark.parametrize("top", [{"slot_budget": 64}, {"slot_budget": 3, "allow_skip": True}])
def test_every_applied_allocation_respects_the_slot_budget(planner, top):
    fl = load_fleet("fleet-4", **top)
    p = so.load_planner(planner, fl, control="efe-one-step")
    run = simulate_fleet(fl, p, seed=1, steps=12)
    assert run.k.shape == (12, 4) and run.x.shape == (13, 4, 4) and run.covs.shape == (13, 4, 4, 4)
    assert np.all(run.k.sum(axis=1) <= fl.slot_budget) and run.k.min() >= fl.k_min
    skipped = run.k == 0
    assert np.all(run.sensing_costs[skipped] == 0) and np.all(np.isnan(run.y[skipped]))
    np.testing.assert_allclose(run.per_uav_total.sum(), run.total_cost, rtol=1e-12)
    assert run.plan_times.shape == (12,)


def test_a_fleet_planner_needs_a_fleet():
    with pytest.raises(ConfigError, match="plans for a fleet: it needs a fleet experiment"):
        so.load_planner("fleet-equal", so.Scenario.paper())
    with pytest.raises(ConfigError, match="field 'control'"):
        so.load_planner("fleet-equal", load_fleet("fleet-4"), control="fleet-paper")
    assert isinstance(load_fleet("fleet-4"), Fleet)


def test_a_fleet_needs_a_fleet_planner_and_names_are_paths():
    fl = load_fleet("fleet-4")
    with pytest.raises(ConfigError, match=r"efe-n10.toml: field 'planner': .* plans for one UAV"):
        so.load_planner("efe-n10", fl)
    with pytest.raises(ConfigError, match=r"field 'planner': expected a path, got 5"):
        so.load_planner(5, fl)
    with pytest.raises(ConfigError, match=r"field 'control': nope: no such planner file"):
        so.load_planner("fleet-equal", fl, control="nope")


def test_fleet_construction_and_renaming_are_validated():
    with pytest.raises(ConfigError, match=r"field 'uav': expected a list of \[\[uav\]\] tables"):
        Fleet("x", so.Scenario.paper(), None)
    with pytest.raises(ConfigError, match=r"field 'uav': expected a list"):
        Fleet("x", so.Scenario.paper(), [1])
    fl = load_fleet("fleet-4", name="renamed")
    assert fl.name == "renamed" and fl.base.name == "renamed"
    with pytest.raises(ConfigError, match=r"field 'name': expected a plain name"):
        load_fleet("fleet-4", name="a/b")
    with pytest.raises(ConfigError, match=r"test: field 'description': expected a text"):
        _fleet([{}], description=5)


def test_a_failing_control_planner_names_the_uav_and_the_run(tmp_path, monkeypatch):
    from .plugin_pkg import write_package, write_planner

    # every UAV's control planner is a plugin whose plan() raises at step 2
    monkeypatch.syspath_prepend(str(write_package(tmp_path / "site", "user_pkg_fleet")))
    ctl = write_planner(tmp_path / "ctl.toml", "user_pkg_fleet:Echo", misbehave="raises")
    fl = _fleet([{"name": "a"}, {"name": "b"}])
    planner = so.load_planner("fleet-equal", fl, control=str(ctl))
    pattern = r"step 2 \(planner 'fleet-equal', seed 3\): UAV 'a': plugin planner .* plan boom"
    with pytest.raises(ConfigError, match=pattern):
        simulate_fleet(fl, planner, seed=3, steps=5)


# -- a position-dependent channel (design.md, "Channel models") ---------------------------


def test_a_position_dependent_channel_is_read_along_the_trajectory():
    base = so.load_scenario("paper", channel="path-loss", path_loss_exponent=2)
    far = {"name": "far", "rho_offset": 200.0, "x0": [200.0, 0.0, 5.0, 0.1]}
    fl = Fleet("chan", base, ({"name": "near"}, far), slot_budget=40)
    p = so.load_planner("fleet-coupled", fl, control="efe-n5")
    run = simulate_fleet(fl, p, seed=2, steps=6)
    a = p.program.obj.a  # (M, N): a_i(mu_{i,tau}) along each UAV's planned mean
    assert a.shape == (2, 5) and np.all(a[1] < 0.3 * a[0])  # 200 m: a quarter of 100 m's
    # the measurement and J_s at the true state, J_s(k, x) = alpha k^2 + beta log det R(k, x)
    sc = fl.uavs[1]
    k, xt = int(run.k[0, 1]), run.x[1, 1]
    snr = 10.0 * (100.0 / xt[0]) ** 2
    var_r = (3e8) ** 2 / (8 * np.pi**2 * snr * (k / 64) ** 2 * (200e6) ** 2)
    want = sc.goal.alpha * k**2 + sc.goal.beta * np.log(var_r * np.radians(5.0) ** 2)
    assert run.sensing_costs[0, 1] == pytest.approx(want, rel=1e-12)
    assert np.all(run.k.sum(axis=1) <= 40)


def test_a_one_uav_fleet_on_a_varying_channel_equals_simulate():
    sc = so.load_scenario("path-loss")
    fl = Fleet("one", sc, ({"name": "solo"},), slot_budget=sc.sensing.K)
    fp = so.load_planner("fleet-paper", fl, control="efe-n5")
    single = so.simulate(sc, so.load_planner("efe-n5", sc), seed=4, steps=25)
    run = simulate_fleet(fl, fp, seed=4, steps=25)
    np.testing.assert_array_equal(run.x[:, 0], single.x)
    np.testing.assert_array_equal(run.covs[:, 0], single.covs)
    np.testing.assert_array_equal(run.sensing_costs[:, 0], single.sensing_costs)
