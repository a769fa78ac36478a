import numpy as np
import pytest

from scc_opt import ConfigError, Scenario, load_planner, load_scenario
from scc_opt.planning.closed_form import aif_control, greedy_control, random_k

from .conftest import random_belief


def _latent_map(scenario, m, W, step):
    """Independent check: MAP of u in the joint Gaussian over (x_t, x_{t+1}, u).

    Minimises 1/2|x0-m|^2_{W^-1} + 1/2|x1-Ax0-Bu|^2_{Q^-1} + 1/2|x1-xd|^2_{Qg}
    + 1/2 u'Rg u by one dense linear solve over z = (x0, x1, u) (10 unknowns).
    """
    d, g = scenario.dynamics, scenario.goal
    A, B = d.A, d.B
    Wi, Qi = np.linalg.inv(W), np.linalg.inv(d.Q)
    xd = scenario.desired(step + 1)
    # residual blocks r_i = M_i z - c_i with weights P_i
    M1 = np.hstack([np.eye(4), np.zeros((4, 4)), np.zeros((4, 2))])
    M2 = np.hstack([-A, np.eye(4), -B])
    M3 = np.hstack([np.zeros((4, 4)), np.eye(4), np.zeros((4, 2))])
    M4 = np.hstack([np.zeros((2, 8)), np.eye(2)])
    blocks = [(M1, m, Wi), (M2, np.zeros(4), Qi), (M3, xd, g.Q_goal), (M4, np.zeros(2), g.R_goal)]
    H = sum(M.T @ P @ M for M, _, P in blocks)
    h = sum(M.T @ P @ c for M, c, P in blocks)
    return np.linalg.solve(H, h)[8:]


def test_closed_form_equals_dense_minimisation_on_random_beliefs(paper):
    rng = np.random.default_rng(10)
    B, Rg = paper.dynamics.B, paper.goal.R_goal
    for _ in range(100):
        step = int(rng.integers(0, 628))
        b = random_belief(rng, paper, step)
        u, obj = aif_control(paper, b.mean, b.cov, step)
        # (1) least squares on the stated quadratic, built independently
        S = paper.dynamics.A @ b.cov @ paper.dynamics.A.T + paper.dynamics.Q
        S = S + np.linalg.inv(paper.goal.Q_goal)
        Li = np.linalg.cholesky(np.linalg.inv(S)).T  # Li' Li = S^-1
        r = paper.desired(step + 1) - paper.dynamics.A @ b.mean
        M = np.vstack([Li @ B, np.linalg.cholesky(Rg).T])
        rhs = np.concatenate([Li @ r, np.zeros(2)])
        u_ls = np.linalg.lstsq(M, rhs, rcond=None)[0]
        np.testing.assert_allclose(u, u_ls, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(obj, 0.5 * np.sum((M @ u_ls - rhs) ** 2), rtol=1e-8)
        # (2) MAP over the latent states (planning as inference) gives the same u
        np.testing.assert_allclose(u, _latent_map(paper, b.mean, b.cov, step), rtol=1e-7, atol=1e-9)


def test_closed_form_objective_is_minimal(paper):
    rng = np.random.default_rng(11)
    b = random_belief(rng, paper, 5)
    u, _ = aif_control(paper, b.mean, b.cov, 5)
    S = paper.dynamics.A @ b.cov @ paper.dynamics.A.T + paper.dynamics.Q
    S += np.linalg.inv(paper.goal.Q_goal)
    r = paper.desired(6) - paper.dynamics.A @ b.mean

    def f(v):
        e = r - paper.dynamics.B @ v
        return 0.5 * e @ np.linalg.solve(S, e) + 0.5 * v @ paper.goal.R_goal @ v

    for _ in range(50):
        assert f(u + 1e-3 * rng.standard_normal(2)) > f(u)


def test_greedy_hits_the_next_desired_state_in_least_squares(paper):
    rng = np.random.default_rng(12)
    b = random_belief(rng, paper, 3)
    u = greedy_control(paper, b.mean, 3)
    r = paper.desired(4) - paper.dynamics.A @ b.mean
    u_ls = np.linalg.lstsq(paper.dynamics.B, r, rcond=None)[0]
    np.testing.assert_allclose(u, u_ls, rtol=1e-10)


@pytest.mark.parametrize("alpha", [1e-4, 1e-3, 1e-2, 1e-1])
def test_random_k_distribution(alpha):
    sc = load_scenario("paper", alpha=alpha)
    rng = np.random.default_rng(3)
    ks = np.array([random_k(sc, rng) for _ in range(4000)])
    assert ks.min() >= 1 and ks.max() <= 64
    # independent: half-normal with sd 1/sqrt(alpha), rounded and clipped
    draws = np.clip(
        np.round(np.abs(np.random.default_rng(4).normal(0, alpha**-0.5, 200000))), 1, 64
    )
    assert abs(ks.mean() - draws.mean()) < 5 * draws.std() / np.sqrt(ks.size)


@pytest.mark.parametrize("name", ["aif-one-step", "greedy", "random-sensing", "fixed-k"])
def test_shipped_planners_return_valid_plans(paper, name):
    planner = load_planner(name, paper)
    planner.reset(np.random.default_rng(0))
    rng = np.random.default_rng(5)
    plan = planner.plan(random_belief(rng, paper, 0), 0)
    assert plan.u.shape == (2,) and plan.u_sequence.shape == (1, 2)
    assert plan.k_sequence.shape == (1,) and 1 <= plan.k_next <= 64
    assert plan.status == "closed_form" and plan.ok


def test_fixed_k_validation(paper, tmp_path):
    p = tmp_path / "fk.toml"
    p.write_text('type = "fixed-k"\nk = 65\n')
    with pytest.raises(ConfigError, match="1..64"):
        load_planner(p, paper)
    p.write_text('type = "fixed-k"\nk = "many"\n')
    with pytest.raises(ConfigError, match="field 'k'"):
        load_planner(p, paper)
    p.write_text('type = "fixed-k"\nkk = 3\n')
    with pytest.raises(ConfigError, match="unknown planner option.*valid options are: k"):
        load_planner(p, paper)
    p.write_text('type = "fixd-k"\n')
    with pytest.raises(ConfigError, match="unknown planner type"):
        load_planner(p, paper)


def test_aif_k_star_follows_alpha():
    for alpha, k in [(1e-4, 64), (1e-1, 3)]:
        sc = Scenario.paper().replace(alpha=alpha)
        plan = load_planner("aif-one-step", sc).plan(
            random_belief(np.random.default_rng(0), sc, 0), 0
        )
        assert plan.k_next == k
