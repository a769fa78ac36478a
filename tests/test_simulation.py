import numpy as np
import pytest

from scc_opt import ConfigError, load_experiment, load_planner, load_scenario, simulate


@pytest.mark.parametrize("name", ["aif-one-step", "random-sensing"])
def test_runs_are_bitwise_reproducible(paper, name):
    a = simulate(paper, load_planner(name, paper), seed=7, steps=60)
    b = simulate(paper, load_planner(name, paper), seed=7, steps=60)
    for f in ("x", "means", "covs", "y", "u", "k", "control_costs", "sensing_costs", "vfe"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    c = simulate(paper, load_planner(name, paper), seed=8, steps=60)
    assert not np.array_equal(a.x, c.x)


def test_planners_meet_the_same_disturbances(paper):
    runs = [
        simulate(paper, load_planner(n, paper), seed=3, steps=40)
        for n in ("aif-one-step", "greedy", "random-sensing")
    ]
    A, B, C = paper.dynamics.A, paper.dynamics.B, paper.dynamics.C
    w = [r.x[1:] - r.x[:-1] @ A.T - r.u @ B.T for r in runs]
    for wi in w[1:]:
        np.testing.assert_allclose(wi, w[0], atol=1e-10)
    # standardised measurement noise is the same too, whatever k was used
    e = [
        (r.y - r.x[1:] @ C.T)
        / np.array(
            [[np.sqrt(paper.sensing.sigma_r2(k)), np.sqrt(paper.sensing.sigma_theta2)] for k in r.k]
        )
        for r in runs
    ]
    for ei in e[1:]:
        np.testing.assert_allclose(ei, e[0], rtol=1e-8)


def test_cost_accounting(paper):
    run = simulate(paper, load_planner("aif-one-step", paper), seed=0, steps=50)
    Qg, Rg = paper.goal.Q_goal, paper.goal.R_goal
    jc = [
        (run.x[t + 1] - paper.desired(t + 1)) @ Qg @ (run.x[t + 1] - paper.desired(t + 1))
        + run.u[t] @ Rg @ run.u[t]
        for t in range(50)
    ]
    np.testing.assert_allclose(run.control_costs, jc, rtol=1e-12)
    np.testing.assert_allclose(run.sensing_cost, 50 * paper.sensing_cost(32), rtol=1e-12)
    np.testing.assert_allclose(run.total_cost, run.control_cost + run.sensing_cost)
    assert np.all(run.k == 32) and run.mean_subcarriers == 32
    assert np.all(np.isfinite(run.vfe))


def test_beliefs_track_the_truth(paper):
    run = simulate(paper, load_planner("aif-one-step", paper), seed=1, steps=300)
    err = run.x - run.means
    # normalised estimation error squared averages to the state dimension (consistency)
    nees = np.mean(
        [e @ np.linalg.solve(P, e) for e, P in zip(err[50:], run.covs[50:], strict=True)]
    )
    assert 2.5 < nees < 6.0


def test_bad_steps_and_seed(paper):
    p = load_planner("aif-one-step", paper)
    with pytest.raises(ConfigError, match="field 'steps'"):
        simulate(paper, p, seed=0, steps=0)
    with pytest.raises(ConfigError, match="field 'seed'"):
        simulate(paper, p, seed=-1, steps=3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"steps": 10**12}, "steps"),
        ({"steps": True}, "steps"),
        ({"steps": 2.0}, "steps"),
        ({"seed": 2**63}, "seed"),
        ({"seed": True}, "seed"),
    ],
)
def test_sizes_are_capped(paper, kwargs, field):
    p = load_planner("aif-one-step", paper)
    args = {"seed": 0, "steps": 3, **kwargs}
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        simulate(paper, p, **args)


def _sabotaged(paper, step, u=None, k=None):
    """aif-one-step, whose plan at ``step`` is replaced by ``u`` and/or ``k``."""
    import dataclasses

    planner = load_planner("aif-one-step", paper)
    orig = planner.plan

    def plan(belief, t):
        p = orig(belief, t)
        if t != step:
            return p
        return dataclasses.replace(
            p, u=p.u if u is None else np.asarray(u), k_next=p.k_next if k is None else k
        )

    planner.plan = plan
    return planner


@pytest.mark.parametrize(
    "u, k, pattern",
    [
        ([np.nan, 0.0], None, "input u is not finite"),
        ([0.0, np.inf], None, "input u is not finite"),
        ([1e200, 0.0], None, "not finite"),  # the state overflows at the next step
        (None, 0, r"k = 0, expected an integer in 1\.\.64"),
        (None, 65, r"k = 65"),
        (None, -9223372036854775808, "expected an integer in 1..64"),
    ],
)
def test_a_non_finite_value_stops_the_run_naming_step_and_planner(paper, u, k, pattern):
    from scc_opt.core.errors import SimulationError

    planner = _sabotaged(paper, step=4, u=u, k=k)
    with pytest.raises(SimulationError, match=pattern) as exc:
        simulate(paper, planner, seed=2, steps=10)
    e = exc.value
    assert isinstance(e, ConfigError)
    assert (e.step, e.planner, e.seed) in {(4, "aif-one-step", 2), (5, "aif-one-step", 2)}
    assert f"step {e.step} (planner 'aif-one-step', seed 2)" in str(e)


def test_an_overflowing_control_cost_is_reported_at_its_own_step(paper):
    """J_c is computed in one batch: u = 1e160 at step 4 overflows u' R u there, and the
    run still stops naming step 4 and the control cost, whatever fails after it."""
    from scc_opt.core.errors import SimulationError

    planner = _sabotaged(paper, step=4, u=[1e160, 0.0])
    with pytest.raises(SimulationError, match="control cost is not finite") as exc:
        simulate(paper, planner, seed=2, steps=10)
    assert exc.value.step == 4


def test_simulation_error_survives_a_worker_process():
    import pickle

    from scc_opt.core.errors import SimulationError

    e = pickle.loads(pickle.dumps(SimulationError("u is nan", planner="p", step=3, seed=1)))
    assert (e.reason, e.planner, e.step, e.seed) == ("u is nan", "p", 3, 1)
    assert str(e) == "run stopped at step 3 (planner 'p', seed 1): u is nan"
    c = pickle.loads(pickle.dumps(ConfigError("bad", field="f", source="s.toml")))
    assert (c.reason, c.field, c.source, str(c)) == ("bad", "f", "s.toml", "s.toml: field 'f': bad")


def test_cli_writes_nothing_when_a_run_stops(tmp_path, capsys, monkeypatch):
    from scc_opt import cli
    from scc_opt.planning import closed_form

    orig = closed_form.GreedyPlanner.plan

    def plan(self, belief, step):
        import dataclasses

        p = orig(self, belief, step)
        return dataclasses.replace(p, u=np.array([np.nan, 0.0])) if step == 2 else p

    monkeypatch.setattr(closed_form.GreedyPlanner, "plan", plan)
    exp = tmp_path / "e.toml"
    exp.write_text('planners = ["greedy"]\nseeds = 1\nsteps = 5\n')
    out = tmp_path / "p" / "out"
    capsys.readouterr()
    assert cli.main(["run", str(exp), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("scc-opt: error: run stopped at step 2 (planner 'greedy'")
    assert "not finite" in err[-1] and len(err) == 2  # the start line, then the error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.toml"]


def test_tracking_errors_match_an_independent_computation_from_the_run():
    """RMS estimation and tracking errors (design.md, "Simulation") against plain Python
    loops over the run's own arrays, and through the experiment summary (mean over seeds)."""
    import math

    from scc_opt.runner.runs import execute
    from scc_opt.runner.runspec import make_specs
    from scc_opt.runner.summary import summarize
    from scc_opt.simulation.record import tracking_errors

    sc = load_scenario("paper")
    run = simulate(sc, load_planner("aif-one-step", sc), seed=3, steps=40)
    xd = sc.desired(np.arange(41))
    est, rng_, az, arc, az_max = [], [], [], [], 0.0
    for t in range(1, 41):
        (r, p, _, _), (rm, pm, _, _) = run.x[t], run.means[t]
        est.append(
            math.dist((rm * math.cos(pm), rm * math.sin(pm)), (r * math.cos(p), r * math.sin(p)))
        )
        rng_.append(r - xd[t][0])
        az.append(p - xd[t][1])
        arc.append(xd[t][0] * (p - xd[t][1]))
        az_max = max(az_max, abs(p - xd[t][1]))

    def rms(v):
        return math.sqrt(sum(e * e for e in v) / len(v))

    got = tracking_errors(run.x, run.means, xd)
    want = {"rms_estimation_m": rms(est), "rms_range_m": rms(rng_), "rms_azimuth_rad": rms(az)}
    want |= {"rms_arc_m": rms(arc), "max_azimuth_rad": az_max}
    assert set(got) == set(want)
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-12, err_msg=key)
    assert got["rms_estimation_m"] > 0 and got["max_azimuth_rad"] >= got["rms_azimuth_rad"]

    exp = load_experiment("smoke", seeds=2, steps=20)
    results = [execute(s, {}) for s in make_specs(exp)]
    summary = summarize(exp, results)
    for i, row in enumerate(summary["rows"]):
        per_run = [r["tracking"] for r in results if r["row"] == i]
        for key in ("rms_estimation_m", "rms_arc_m"):
            np.testing.assert_allclose(
                row["tracking"][key]["mean"], np.mean([t[key] for t in per_run]), rtol=1e-12
            )
        assert row["tracking"]["max_azimuth_rad"] == max(t["max_azimuth_rad"] for t in per_run)
