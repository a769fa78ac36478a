"""The fault model (dropout, outliers), the innovation gate, and the filter's consistency.

design.md, "Simulation" (faults, their own seed stream) and "Inference" (the gate).

Consistency (Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and
Navigation", sec. 5.4), over ``N = 100`` fixed seeds, fault-free, after a burn-in of
``BURN`` steps (the initial belief ``N(x0, W0)`` is pessimistic: the true initial error is
0, so the first steps' NEES is below its mean until the prior is forgotten):

- NIS: for a consistent filter the innovations are independent over steps and seeds, so
  the mean NIS over all ``N T'`` values is ``chi2(2 N T') / (N T')``: it must lie in that
  distribution's two-sided 95% interval (exact);
- NEES: the estimation errors are correlated over steps, so only the per-step average over
  seeds, ``ANEES_t ~ chi2(4 N) / N``, has a known law. At least ``MIN_FRACTION`` = 90% of
  the steps must lie in its 95% interval (nominally 95% of them: the margin is for the
  correlation between steps, which widens the spread of that fraction), and the time
  average of ``ANEES_t`` must lie in the per-step interval (conservative: averaging only
  narrows its law).
- The same test rejects the filter run with ``R / 2`` and with ``2 R``.

All seeds are fixed, so the tests are deterministic; no timing is asserted.
"""

import json

import numpy as np
import pytest

from scc_opt import cli
from scc_opt.core.errors import ConfigError
from scc_opt.inference import predict
from scc_opt.model import Fleet, load_scenario
from scc_opt.model.sensing import SensingModel
from scc_opt.planning.specs import load_planner
from scc_opt.simulation import simulate
from scc_opt.simulation.consistency import consistency_bounds, nees_nis
from scc_opt.simulation.single import fault_draws, noise_streams

from .test_readme import ROOT

N_SEEDS = 100
MIN_FRACTION = 0.90


def consistency(scenario, runs, burn, r_scale=1.0, r_at_true_state=False):
    """``(ok, stats)`` of the test in the module doc."""
    nees, nis, _ = nees_nis(scenario, runs, r_scale, r_at_true_state)
    nees, nis = nees[:, burn:], nis[:, burn:]
    n, T = nis.shape
    lo4, hi4 = consistency_bounds(4, n)
    lo2, hi2 = consistency_bounds(2, n * T)
    anees = nees.mean(axis=0)
    frac = float(np.mean((anees >= lo4) & (anees <= hi4)))
    stats = {
        "anees": float(anees.mean()),
        "nees_bounds": (lo4, hi4),
        "nees_fraction": frac,
        "anis": float(nis.mean()),
        "nis_bounds": (lo2, hi2),
    }
    ok = lo2 <= stats["anis"] <= hi2 and frac >= MIN_FRACTION and lo4 <= stats["anees"] <= hi4
    return ok, stats


def _runs(scenario, planner_name, steps, n=N_SEEDS):
    planner = load_planner(planner_name, scenario)
    return [simulate(scenario, planner, seed, steps) for seed in range(n)]


@pytest.fixture(scope="module")
def paper_runs():
    sc = load_scenario("paper")
    return sc, _runs(sc, "aif-one-step", 200)


def test_refiltered_means_are_the_loops(paper_runs):
    sc, runs = paper_runs
    _, _, means = nees_nis(sc, runs[:5])
    for run, m in zip(runs[:5], means, strict=True):
        np.testing.assert_allclose(m, run.means, rtol=1e-12, atol=1e-12)


def test_paper_filter_is_consistent(paper_runs):
    ok, stats = consistency(*paper_runs, burn=20)
    assert ok, stats


@pytest.mark.parametrize("r_scale", [0.5, 2.0])
def test_consistency_test_rejects_a_mis_scaled_R(paper_runs, r_scale):
    ok, stats = consistency(*paper_runs, burn=20, r_scale=r_scale)
    assert not ok, stats
    lo, hi = stats["nis_bounds"]
    assert not lo <= stats["anis"] <= hi, stats  # the NIS alone rejects it


def test_ckm_zones_filter_is_consistent_on_average():
    # The filter's R is R(k, m-) at the predicted mean, the measurement's R(k, x) at the
    # true state; 100 steps from azimuth 1.2 rad cross the blockage's edge (pi/2 +- 0.15),
    # where the mismatch is largest. Measured (docs/results.md, "Filter consistency"): the
    # mean NEES 4.14 and NIS 2.037 against 4.06 and 1.999 for the filter with the true R,
    # and 87% of the steps' ANEES in bounds against 93%. So the averages must pass (the
    # NIS's exact bound too), the per-step fraction is not required, and the mismatch moves
    # both averages by less than 5%; the filter with the true R passes the whole test.
    sc = load_scenario("ckm-zones", phase=1.2)
    runs = _runs(sc, "fixed-k", 100)
    _, stats = consistency(sc, runs, burn=10)
    lo, hi = stats["nis_bounds"]
    assert lo <= stats["anis"] <= hi, stats
    lo, hi = stats["nees_bounds"]
    assert lo <= stats["anees"] <= hi, stats
    ok, true_r = consistency(sc, runs, burn=10, r_at_true_state=True)
    assert ok, true_r
    for key in ("anees", "anis"):
        assert abs(stats[key] / true_r[key] - 1) < 0.05, (stats, true_r)


# -- the fault model -------------------------------------------------------------------


def test_fault_stream_is_its_own_and_paired():
    sc = load_scenario("paper", dropout_prob=0.3, outlier_prob=0.1, outlier_scale=10)
    a = simulate(sc, load_planner("aif-one-step", sc), 3, 40)
    b = simulate(sc, load_planner("fixed-k", sc), 3, 40)
    np.testing.assert_array_equal(a.dropped, b.dropped)  # the same faults for every planner
    np.testing.assert_array_equal(a.outliers, b.outliers)
    assert a.dropped.any() and a.outliers.any() and not (a.dropped & a.outliers).any()
    d, o = fault_draws(3, 40, sc.sensing)
    np.testing.assert_array_equal(d, a.dropped)
    np.testing.assert_array_equal(o, a.outliers)
    # the process and measurement streams are the fault-free ones: the true states agree
    # until the first step whose belief differs
    clean = simulate(load_scenario("paper"), load_planner("fixed-k", sc), 3, 40)
    np.testing.assert_array_equal(clean.x[1], b.x[1])
    # a larger probability only adds faults
    more = fault_draws(3, 40, SensingModel(dropout_prob=0.5))[0]
    assert np.all(more[a.dropped])


def test_dropped_step_predicts_only_and_pays_sensing():
    sc = load_scenario("paper", dropout_prob=0.4)
    run = simulate(sc, load_planner("fixed-k", sc), 0, 30)
    d = sc.dynamics
    assert run.dropped.any() and not run.gated.any() and not run.outliers.any()
    for t in np.flatnonzero(run.dropped):
        assert np.all(np.isnan(run.y[t])) and run.vfe[t] == 0.0
        m, W = predict(run.means[t], run.covs[t], d.A, d.B, run.u[t], d.Q)
        np.testing.assert_array_equal(run.means[t + 1], m)
        np.testing.assert_array_equal(run.covs[t + 1], W)
    np.testing.assert_allclose(run.sensing_costs, sc.sensing_cost(run.k))
    assert run.fault_counts() == {"dropped": int(run.dropped.sum()), "outliers": 0, "gated": 0}


def test_outliers_scale_the_measurement_noise():
    sc = load_scenario("paper", outlier_prob=0.3, outlier_scale=30)
    run = simulate(sc, load_planner("fixed-k", sc), 1, 30)
    _, g_meas, _ = noise_streams(1)
    e = g_meas.standard_normal((30, 2))
    std = np.array([sc.sensing.R_chol_diag(int(k)) for k in run.k])
    noise = (run.y - run.x[1:, :2]) / std
    scale = np.where(run.outliers, 30.0, 1.0)[:, None]
    np.testing.assert_allclose(noise, e * scale, rtol=1e-6, atol=1e-6)


def test_gate_rejects_outliers_and_off_changes_nothing():
    base = load_scenario("paper")
    planner = load_planner("aif-one-step", base)
    ref = simulate(base, planner, 2, 60)
    for off in (0, 0.0):
        sc = load_scenario("paper", gate_prob=off)
        assert sc.gate_prob is None
        np.testing.assert_array_equal(simulate(sc, planner, 2, 60).means, ref.means)
    gated = load_scenario("paper", gate_prob=0.999)
    run = simulate(gated, planner, 2, 60)  # fault-free: (almost) nothing is gated
    assert run.gated.sum() <= 1
    faulty = load_scenario("paper", outlier_prob=0.2, outlier_scale=30, gate_prob=0.999)
    run = simulate(faulty, planner, 2, 60)
    assert run.outliers.sum() >= 5
    assert np.all(run.gated[run.outliers])  # a 30-sigma outlier is always caught here
    assert run.gated.sum() - run.outliers.sum() <= 1
    assert np.all(run.vfe[run.gated] == 0.0)
    assert run.fault_counts()["gated"] == int(run.gated.sum())


def _single_uav_planners():
    names = sorted(p.stem for p in (ROOT / "planners").glob("*.toml"))
    return [n for n in names if not n.startswith("fleet-")]


@pytest.mark.parametrize("name", _single_uav_planners())
def test_every_planner_survives_dropout(name):
    sc = load_scenario("paper", dropout_prob=0.2, steps=12)
    planner = load_planner(name, sc)
    lost = 0
    for seed in (0, 1, 2):
        run = simulate(sc, planner, seed, 12)
        assert run.steps == 12
        lost += int(run.dropped.sum())
        for W in run.covs:
            np.linalg.cholesky(W)  # positive definite throughout
    assert lost > 0


# -- bad input and the fleet ---------------------------------------------------------------

BAD_KEYS = {
    "dropout_prob": [1, 1.5, -0.1, "x"],
    "outlier_prob": [1.0, -1e-3],
    "outlier_scale": [0.5, 0, 1e7],
    "gate_prob": [1, -0.5, 2],
}


@pytest.mark.parametrize("key, value", [(k, v) for k, vs in BAD_KEYS.items() for v in vs])
def test_bad_fault_key_names_the_key(key, value):
    with pytest.raises(ConfigError) as exc:
        load_scenario("paper", **{key: value})
    assert exc.value.field == key


@pytest.mark.parametrize("key, value", [(k, vs[0]) for k, vs in BAD_KEYS.items()])
def test_bad_fault_key_through_the_cli(tmp_path, capsys, key, value):
    exp = tmp_path / "bad.toml"
    exp.write_text(
        f'planners = ["greedy"]\nseeds = 1\nsteps = 2\n[scenario_overrides]\n{key} = {value}\n'
    )
    out = tmp_path / "out"
    assert cli.main(["run", str(exp), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"field '{key}'" in err, err
    assert not out.exists()


@pytest.mark.parametrize("key, value", [("dropout_prob", 0.1), ("gate_prob", 0.999)])
def test_fleet_refuses_the_fault_keys(key, value):
    base = load_scenario("paper")
    with pytest.raises(ConfigError) as exc:
        Fleet(name="f", base=base.replace(**{key: value}), uav_overrides=({}, {}))
    assert exc.value.field == key
    with pytest.raises(ConfigError) as exc:
        Fleet(name="f", base=base, uav_overrides=({}, {key: value}))
    assert exc.value.field == f"uav[1].{key}"


def test_summary_counts_faults_only_when_there_are_some(tmp_path):
    for overrides, want in (("", False), ("dropout_prob = 0.3\ngate_prob = 0.999\n", True)):
        exp = tmp_path / "e.toml"
        exp.write_text(
            f'planners = ["greedy"]\nseeds = 2\nsteps = 10\n[scenario_overrides]\n{overrides}'
        )
        out = tmp_path / f"out{want}"
        assert cli.main(["run", str(exp), "--out", str(out)]) == 0
        row = json.loads((out / "summary.json").read_text())["rows"][0]
        assert ("fault_counts" in row) is want
        if want:
            assert row["fault_counts"]["dropped"] > 0
            assert set(row["fault_counts"]) == {"dropped", "outliers", "gated"}
