"""Channel-map learning in the loop (design.md, "Channel-map learning"): the learned channel,
the readings, the filter on the belief, the epistemic term of the coupled and joint
planners, flights and their summaries.

The references are independent: the information gain from the node covariance and the
bilinear rows in plain numpy, gradients by central differences, the oracle by the
``channel = "map"`` scenario of the same true map, closures by hand.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scc_opt import cli
from scc_opt.core.errors import ConfigError
from scc_opt.inference import Belief, map_prior, planned_cov, update_map
from scc_opt.model import Fleet, load_scenario
from scc_opt.planning.sensing.information import MapInformation
from scc_opt.planning.specs import load_planner
from scc_opt.runner.runs import map_calibration
from scc_opt.runner.summary import CLOSURE_RESAMPLES, closure_stat
from scc_opt.simulation import simulate, simulate_flights
from scc_opt.simulation.single import MAX_FLIGHTS, _MapLearning

ROOT = Path(__file__).resolve().parents[1]
ZONES = str(ROOT / "experiments" / "maps" / "ckm-zones.toml")
START = dict(alpha=1e-2, phase=1.4, x0=[100.0, 1.4, 5.0, 0.1])
LEARNED = dict(
    channel="learned",
    true_map=ZONES,
    map_grid=20.0,
    map_extent=[-160.0, 160.0, -160.0, 160.0],
    path_loss_exponent=2,
    **START,
)


def learned(steps=12, **kw):
    return load_scenario("paper", steps=steps, **{**LEARNED, **kw})


def trained_belief(sc, n=25, seed=0):
    """A belief after ``n`` readings at seeded positions on the flight's area."""
    rng = np.random.default_rng(seed)
    b = map_prior(sc.sensing)
    for _ in range(n):
        p = rng.uniform(-110.0, 110.0, 2)
        b = update_map(b, p, 0.3 * np.eye(2), float(rng.normal(0.0, 4.0)), 10)
    return b


def ref_information(b, positions, k, s):
    """``1/2 log det(I + H Sigma H' / diag(s^2 / k))`` in plain numpy from the dense node
    covariance and the bilinear rows (``observation_matrix``)."""
    H = b.observation_matrix(positions)
    A = H @ b.cov @ H.T
    D = np.diag(s * s / np.asarray(k, float))
    sign, logdet = np.linalg.slogdet(np.eye(len(k)) + np.linalg.solve(D, A))
    assert sign > 0
    return 0.5 * logdet


# -- the epistemic term --------------------------------------------------------------------
@pytest.mark.parametrize("s_read", [0.5, 1.0, 3.0])
def test_information_gain_equals_its_closed_form(s_read):
    sc = learned()
    b = trained_belief(sc)
    rng = np.random.default_rng(1)
    pos = rng.uniform(-120.0, 120.0, (10, 2))
    k = rng.uniform(2.0, 30.0, 10)
    info = MapInformation(planned_cov(b, pos), s_read**2, 1.0)
    got, _ = info.gain((k**2)[None, :])
    np.testing.assert_allclose(got[0], ref_information(b, pos, k, s_read), rtol=1e-10)


def test_information_gain_gradient_in_s_matches_differences():
    sc = learned()
    b = trained_belief(sc)
    rng = np.random.default_rng(2)
    pos = rng.uniform(-120.0, 120.0, (10, 2))
    info = MapInformation(planned_cov(b, pos), 1.0, 1.0)
    s = rng.uniform(4.0, 400.0, 10)
    _, g = info.gain(s[None, :], grad=True)
    h = 1e-4
    fd = [
        (info.gain((s + h * e)[None, :])[0][0] - info.gain((s - h * e)[None, :])[0][0]) / (2 * h)
        for e in np.eye(10)
    ]
    np.testing.assert_allclose(g[0], fd, rtol=1e-6, atol=1e-10)


def test_coupled_objective_gains_minus_twice_the_information():
    sc = learned()
    b = trained_belief(sc)
    pl = load_planner("coupled-ra-n10-epistemic", sc)
    pl.use_map(sc.believed(b.mean.reshape(b.shape)), b)
    mean = np.column_stack(
        [np.full(10, 100.0), np.linspace(1.4, 1.7, 10), np.zeros(10), np.full(10, 0.1)]
    )
    prog = pl.rule.program
    s = np.random.default_rng(3).uniform(20.0, 300.0, 10)
    prog.set_channel(None, None, None)
    f_without = prog.objective(sc.W0, s)
    prog.set_channel(None, None, pl.rule.map_information(mean))
    X, Y = mean[:, 0] * np.cos(mean[:, 1]), mean[:, 0] * np.sin(mean[:, 1])
    ref = ref_information(b, np.column_stack([X, Y]), np.sqrt(s), 1.0)
    np.testing.assert_allclose(prog.objective(sc.W0, s) - f_without, -2.0 * ref, rtol=1e-9)
    # the gradient the relaxations use, against central differences
    g = prog.gradient(sc.W0, s)
    h = 1e-4
    fd = [
        (prog.objective(sc.W0, s + h * e) - prog.objective(sc.W0, s - h * e)) / (2 * h)
        for e in np.eye(10)
    ]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), t=st.floats(0.05, 0.95))
def test_the_epistemic_objective_stays_convex_in_s(seed, t):
    sc = learned()
    b = trained_belief(sc, n=10)
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-120.0, 120.0, (10, 2))
    info = MapInformation(planned_cov(b, pos), rng.uniform(0.3, 3.0) ** 2, 1.0)
    s0, s1 = rng.uniform(1.0, 4096.0, (2, 10))
    f = lambda s: -2.0 * info.gain(s[None, :])[0][0]  # noqa: E731
    mid = f(t * s0 + (1 - t) * s1)
    assert mid <= t * f(s0) + (1 - t) * f(s1) + 1e-9 * (1 + abs(mid))


def test_joint_linear_term_matches_differences_of_the_exact_objective():
    sc = learned()
    b = trained_belief(sc)
    pj = load_planner("joint-n10-epistemic", sc)
    pj.use_map(sc.believed(b.mean.reshape(b.shape)), b)
    m, W = np.asarray(sc.x0), np.asarray(sc.W0)
    res = pj.control.solve(Belief(m, W), 0)
    data = pj.cq.fill(m, W, pj.control.desired.window(0), pj.control.u_prev)
    U, k = res.U, np.full(10, 12)
    c = pj.linear_term(m, W, U, k)

    def f(V):
        return pj.exact_objective(m, W, data, V, k)[1]

    h = 1e-5
    fd = np.array(
        [
            (f(U + h * e.reshape(U.shape)) - f(U - h * e.reshape(U.shape))) / (2 * h)
            for e in np.eye(U.size)
        ]
    )
    np.testing.assert_allclose(c, fd, rtol=1e-6, atol=1e-6)
    assert np.abs(c).max() > 1e-3  # the term is there: the test can fail


# -- the learned loop reduces to the known map -------------------------------------------
@pytest.mark.parametrize("name", ["coupled-ra-n10", "coupled-n10", "joint-n10"])
@pytest.mark.parametrize("epistemic", [False, True])
def test_an_exact_map_belief_reproduces_the_oracle(name, epistemic):
    steps = 8
    oracle_sc = load_scenario("ckm-zones", steps=steps, **START)
    exact = load_scenario(
        "ckm-zones",
        steps=steps,
        channel="learned",
        true_map=ZONES,
        prior_map=ZONES,  # the true map's own grid and values
        map_prior_std_db=1e-6,
        **START,
    )
    a = simulate(oracle_sc, load_planner(name, oracle_sc), 5)
    b = simulate_flights(exact, load_planner(name, exact, epistemic=epistemic), 5, 1)[0]
    for what in ("control_cost", "sensing_cost", "total_cost"):
        np.testing.assert_allclose(getattr(b, what), getattr(a, what), rtol=1e-9)
    np.testing.assert_array_equal(b.k, a.k)
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-7)


def test_the_planner_never_sees_the_true_map():
    sc = learned()
    for name in ("coupled-ra-n10", "joint-n10", "coupled-n10-prior"):
        pl = load_planner(name, sc)
        assert pl.map_knowledge in ("learned", "prior")
        assert pl.scenario.sensing.channel == "map"
        assert pl.scenario.sensing.channel_map.source == "belief"
        np.testing.assert_array_equal(pl.scenario.sensing.channel_map.offset_db, 0.0)
    oracle = load_planner("coupled-n10-oracle", sc)
    assert oracle.scenario.sensing.channel_map is sc.sensing.true_map


# -- the loop ------------------------------------------------------------------------------
def test_readings_update_the_belief_and_flights_carry_it():
    sc = learned(steps=15)
    runs = simulate_flights(sc, load_planner("coupled-ra-n10", sc), 2, 3)
    assert [r.flight for r in runs] == [0, 1, 2]
    assert [r.map_belief.readings for r in runs] == [15, 30, 45]
    assert np.all(np.isfinite(runs[0].readings))
    # flight 0 is the seed's own run: the same numbers as simulate alone
    alone = simulate(sc, load_planner("coupled-ra-n10", sc), 2)
    assert alone.total_cost == runs[0].total_cost
    # later flights meet fresh noise
    assert runs[1].total_cost != runs[0].total_cost
    # the std at the flown positions falls as the belief learns
    assert np.nanmean(runs[2].map_std_before) < 0.5 * np.nanmean(runs[0].map_std_before[:3])


def test_prior_knowledge_never_updates_and_the_oracle_has_no_belief():
    sc = learned(steps=10)
    prior = simulate_flights(sc, load_planner("coupled-ra-n10-prior", sc), 0, 2)
    assert [r.map_belief.readings for r in prior] == [0, 0]
    assert np.all(np.isfinite(prior[0].readings))  # recorded, not used
    oracle = simulate_flights(sc, load_planner("coupled-ra-n10-oracle", sc), 0, 2)
    assert all(r.map_belief is None for r in oracle)


def test_a_reading_is_the_true_offset_plus_its_noise_when_the_position_is_known():
    # W0 tiny and no process noise move: the predicted position is the true one to ~1e-6 m,
    # so the offset reading is o(p) + N(0, s^2 / k) with the readings' own normals
    sc = learned(steps=6, Q=np.diag([1e-12] * 4).tolist(), W0=np.diag([1e-12] * 4).tolist())
    from scc_opt.simulation.single import reading_stream

    run = simulate(sc, load_planner("fixed-k", sc), 4)
    e = reading_stream(4).standard_normal(6)
    X, Y = run.x[1:, 0] * np.cos(run.x[1:, 1]), run.x[1:, 0] * np.sin(run.x[1:, 1])
    want = sc.sensing.true_map.offset(X, Y) + 1.0 / np.sqrt(run.k) * e
    np.testing.assert_allclose(run.readings, want, atol=1e-4)


@pytest.mark.parametrize("mode", ["expected", "mean"])
def test_the_filter_variance_on_the_belief(mode):
    sc = learned(map_filter=mode)
    b = trained_belief(sc)
    pl = load_planner("coupled-ra-n10", sc)
    lm = _MapLearning(sc, pl, 0, 0, 5, b)
    m = np.array([100.0, 1.5, 0.0, 0.1])
    sr2, st2 = lm.variances(12, m)
    view = sc.believed(b.mean.reshape(b.shape)).sensing
    base_sr2, base_st2 = view.variances(12, m)
    p = np.array([[100 * math.cos(1.5), 100 * math.sin(1.5)]])
    var = float(b.offset_var(p)[0])
    factor = math.exp(0.5 * (math.log(10) / 10) ** 2 * var) if mode == "expected" else 1.0
    np.testing.assert_allclose(sr2, base_sr2 * factor, rtol=1e-12)
    assert st2 == base_st2
    # the expected inverse gain under the lognormal, by its own closed form
    mu = float(b.offset_mean(p)[0])
    if mode == "expected":
        lognormal = 10 ** (-mu / 10) * math.exp(0.5 * (math.log(10) / 10 * math.sqrt(var)) ** 2)
        np.testing.assert_allclose(factor, lognormal / 10 ** (-mu / 10), rtol=1e-12)


# -- calibration and closure ---------------------------------------------------------------
def test_map_calibration_by_hand():
    sc = learned()
    b = map_prior(sc.sensing)  # mean 0, std 6 dB everywhere
    truth = sc.sensing.true_map
    nodes = b.nodes
    o = truth.offset(nodes[:, 0], nodes[:, 1])
    visited = np.zeros(b.n, bool)
    visited[[0, 50, 100, 150]] = True
    cal = map_calibration(b, truth, visited)
    assert cal["visited_nodes"] == 4
    np.testing.assert_allclose(cal["coverage95"], np.mean(np.abs(o[visited]) <= 1.96 * 6.0))
    np.testing.assert_allclose(cal["rmse_db"], np.sqrt(np.mean(o[visited] ** 2)))
    assert map_calibration(b, truth, np.zeros(b.n, bool))["coverage95"] is None


def test_closure_stat_by_hand():
    jb = np.array([10.0, 12.0, 11.0, 9.0])
    jl = np.array([4.0, 5.0, 6.0, 3.0])
    jo = np.array([2.0, 3.0, 2.5, 1.5])
    out = closure_stat(jb, jl, jo)
    np.testing.assert_allclose(out["closure"], (42 - 18) / (42 - 9), rtol=1e-14)
    np.testing.assert_allclose(out["gap_blind_oracle"], 33 / 4, rtol=1e-14)
    lo, hi = out["ci95"]
    # every resample's ratio lies between the smallest and largest per-seed ratios
    ratios = (jb - jl) / (jb - jo)
    assert ratios.min() - 1e-12 <= lo <= out["closure"] <= hi <= ratios.max() + 1e-12
    assert CLOSURE_RESAMPLES >= 1000
    assert closure_stat(jb, jl, jo) == out  # seeded: reproducible


# -- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key, value",
    [
        ("map_prior_std_db", 0.0),
        ("map_prior_std_db", -1.0),
        ("map_length_scale", 0.0),
        ("map_length_scale", -5.0),
        ("snr_reading_std_db", 0.0),
        ("snr_reading_std_db", -1.0),
        ("map_grid", 0.0),
        ("map_extent", [0.0, 50.0, 0.0, 50.0]),  # the flight is outside
        ("map_extent", [1.0, 0.0, 0.0, 1.0]),
        ("true_map", "/nonexistent/map.toml"),
        ("map_filter", "median"),
    ],
)
def test_bad_learning_keys_name_the_field(key, value):
    with pytest.raises(ConfigError) as exc:
        learned(**{key: value})
    assert exc.value.field == key, str(exc.value)


def test_learned_needs_a_true_map():
    with pytest.raises(ConfigError, match="true_map"):
        load_scenario("paper", channel="learned")


def test_epistemic_needs_a_learned_map_and_the_riccati_relaxation():
    sc = learned()
    with pytest.raises(ConfigError, match="clarabel"):
        load_planner("coupled-ra-n10", sc, epistemic=True, relaxation="clarabel")
    with pytest.raises(ConfigError) as exc:
        load_planner("coupled-ra-n10", sc, epistemic=True, map_knowledge="oracle")
    assert exc.value.field == "epistemic"
    with pytest.raises(ConfigError) as exc:
        load_planner("efe-n10", sc, epistemic=True)  # goal-prior sensing: not read
    assert exc.value.field == "epistemic"


def test_flights_beyond_the_cap():
    sc = learned()
    with pytest.raises(ConfigError) as exc:
        simulate_flights(sc, load_planner("fixed-k", sc), 0, MAX_FLIGHTS + 1)
    assert exc.value.field == "flights"


def test_the_fleet_refuses_a_learned_channel():
    with pytest.raises(ConfigError) as exc:
        Fleet(name="f", base=learned(), uav_overrides=({}, {}))
    assert exc.value.field == "channel"


def _experiment(tmp_path, body: str) -> Path:
    exp = tmp_path / "e.toml"
    exp.write_text(
        'planners = ["coupled-ra-n10-prior", "coupled-ra-n10-oracle", "coupled-ra-n10"]\n'
        "seeds = 3\nsteps = 6\n" + body + "\n[scenario_overrides]\n"
        f'channel = "learned"\ntrue_map = "{ZONES}"\nmap_grid = 20.0\n'
        "map_extent = [-160.0, 160.0, -160.0, 160.0]\npath_loss_exponent = 2\n"
        "phase = 1.4\nx0 = [100.0, 1.4, 5.0, 0.1]\nalpha = 1e-2\n"
    )
    return exp


@pytest.mark.parametrize(
    "body, field",
    [
        ("flights = 0", "flights"),
        (f"flights = {MAX_FLIGHTS + 1}", "flights"),
        (
            'flights = 2\n[[closure]]\nlearned = "coupled-ra-n10"\nblind = "nope"\noracle = "x"',
            "closure[0].blind",
        ),
        ('flights = 2\n[[closure]]\nlearned = "coupled-ra-n10"', "closure[0]"),
    ],
)
def test_bad_flights_and_closure_through_the_cli(tmp_path, capsys, body, field):
    exp = _experiment(tmp_path, body)
    out = tmp_path / "out"
    assert cli.main(["run", str(exp), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"field '{field}'" in err, err
    assert not out.exists()


def test_a_missing_true_map_through_the_cli(tmp_path, capsys):
    exp = _experiment(tmp_path, "flights = 2").read_text().replace(ZONES, "no-such-map.toml")
    path = tmp_path / "m.toml"
    path.write_text(exp)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "true_map" in err and "no-such-map.toml" in err, err
    assert not out.exists()


# -- a tiny learning experiment through the CLI, end to end -------------------------------
def test_a_learning_experiment_end_to_end(tmp_path):
    body = (
        'flights = 2\n[[closure]]\nlearned = "coupled-ra-n10"\nblind = "coupled-ra-n10-prior"\n'
        'oracle = "coupled-ra-n10-oracle"\n[[paired]]\na = "coupled-ra-n10"\n'
        'b = "coupled-ra-n10-prior"\n'
    )
    exp = _experiment(tmp_path, body)
    docs = []
    for workers in ("1", "2"):
        out = tmp_path / f"out{workers}"
        assert cli.main(["run", str(exp), "--out", str(out), "--workers", workers]) == 0
        docs.append(json.loads((out / "summary.json").read_text()))
    doc = docs[0]
    assert doc["flights"] == 2
    rows = {r["planner"]: r for r in doc["rows"]}
    learned_row = rows["coupled-ra-n10"]
    assert [f["flight"] for f in learned_row["per_flight"]] == [1, 2]
    total = sum(f["total_cost"]["mean"] for f in learned_row["per_flight"])
    np.testing.assert_allclose(learned_row["total_cost"]["mean"], total, rtol=1e-12)
    assert learned_row["per_flight"][1]["map"]["visited_nodes"] > 0
    assert "map" not in rows["coupled-ra-n10-oracle"]["per_flight"][0]
    (clo,) = doc["closure"]
    assert [f["flight"] for f in clo["per_flight"]] == [1, 2]
    # the closure is the summary's own per-flight means, recombined by hand
    for f, entry in enumerate(clo["per_flight"]):
        jb = rows["coupled-ra-n10-prior"]["per_flight"][f]["total_cost"]["mean"]
        jl = learned_row["per_flight"][f]["total_cost"]["mean"]
        jo = rows["coupled-ra-n10-oracle"]["per_flight"][f]["total_cost"]["mean"]
        np.testing.assert_allclose(entry["closure"], (jb - jl) / (jb - jo), rtol=1e-9)
    (pair,) = doc["paired_differences"]
    assert len(pair["per_flight_total_cost"]) == 2
    # the same numbers whatever the worker count (timing fields aside)
    for a, b in zip(docs[0]["rows"], docs[1]["rows"], strict=True):
        assert a["per_flight"] == b["per_flight"] and a["total_cost"] == b["total_cost"]
    assert docs[0]["closure"] == docs[1]["closure"]


def test_bench_runs_a_learned_scenario(tmp_path):
    # the bench's recorder hands each step's map view to the planner it wraps
    out = tmp_path / "bench.json"
    scen = ROOT / "experiments" / "scenarios" / "ckm-learning.toml"
    args = ["bench", "--scenario", str(scen), "--planners", "coupled-ra-n10-epistemic"]
    assert cli.main([*args, "--steps", "3", "--repeat", "1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["rows"][0]["planner"] == "coupled-ra-n10-epistemic"


def test_the_recorder_forwards_the_map():
    from scc_opt.bench.planners import _Recorder

    sc = learned(steps=4)
    inner = load_planner("coupled-ra-n10-epistemic", sc)
    rec = _Recorder(inner)
    assert rec.map_knowledge == "learned"
    run = simulate(sc, rec, 0)
    assert inner.rule.map_belief is not None and inner.rule.map_belief.readings == 3
    assert run.map_belief.readings == 4


def test_a_swept_path_names_the_row_as_written_wherever_the_experiment_is_run(tmp_path):
    # params and the fingerprint must not depend on how the experiment's path was given
    import contextlib

    from scc_opt.runner.experiment import load_experiment
    from scc_opt.runner.runstore import experiment_hash

    exp = ROOT / "experiments" / "ckm-learning.toml"
    a = load_experiment(exp, seeds=1)
    with contextlib.chdir(ROOT):
        b = load_experiment("experiments/ckm-learning.toml", seeds=1)
    assert experiment_hash(a) == experiment_hash(b)
    maps = {r.params["true_map"] for r in a.rows}
    assert maps == {"maps/ckm-zones.toml", "maps/ckm-ridge.toml"}
    ridge = [r for r in a.rows if r.params["true_map"] == "maps/ckm-ridge.toml"][0]
    assert ridge.scenario.sensing.true_map.source.endswith("ckm-ridge.toml")
