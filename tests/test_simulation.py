import numpy as np
import pytest

from scc_opt import ConfigError, load_planner, simulate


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
