"""The ``risk-ambiguity`` objective (design.md, "Risk + ambiguity")."""

import numpy as np
import pytest

from scc_opt import Belief, load_planner, load_scenario
from scc_opt.core.errors import ConfigError
from scc_opt.planning.efe import EFEOptions, EFEPlanner

from .conftest import random_belief


def _risk_ambiguity(sc, m, W, xd, U, k):
    """sum 1/2 |mu - xd|^2_Q + 1/2 tr(Q Sigma) + 1/2 log det R(k, mu) + 1/2 u'R u, plain numpy
    (open-loop predicted covariances)."""
    d, g = sc.dynamics, sc.goal
    A, B, Q = np.array(d.A), np.array(d.B), np.array(d.Q)
    mu, Sig, out = np.array(m, float), np.array(W, float), 0.0
    for t in range(U.shape[0]):
        mu = A @ mu + B @ U[t]
        Sig = A @ Sig @ A.T + Q
        e = mu - xd[t]
        out += 0.5 * e @ g.Q_goal @ e + 0.5 * np.trace(g.Q_goal @ Sig)
        out += 0.5 * np.log(np.linalg.det(sc.sensing.R(k, mu))) + 0.5 * U[t] @ g.R_goal @ U[t]
    return out


@pytest.mark.parametrize("backend", ["daqp", "clarabel", "cvxpy"])
@pytest.mark.parametrize("N", [1, 10])
def test_constant_channel_equals_certainty_equivalent(paper, backend, N):
    """Same plan, objective higher by sum 1/2 tr(Q Sigma) + 1/2 log det R(k*) exactly."""
    ce = EFEPlanner(paper, EFEOptions(horizon=N, objective="certainty_equivalent", backend=backend))
    ra = EFEPlanner(paper, EFEOptions(horizon=N, objective="risk-ambiguity", backend=backend))
    rng = np.random.default_rng(11)
    k_star = paper.k_star()
    for step in (0, 7, 40):
        b = random_belief(rng, paper, step)
        p_ce, p_ra = ce.plan(b, step), ra.plan(b, step)
        assert p_ce.status == p_ra.status == "optimal"
        np.testing.assert_allclose(p_ra.u_sequence, p_ce.u_sequence, rtol=0, atol=1e-12)
        xd = paper.desired(np.arange(step + 1, step + N + 1))
        ref = _risk_ambiguity(paper, b.mean, b.cov, xd, p_ra.u_sequence, k_star)
        np.testing.assert_allclose(p_ra.objective, ref, rtol=1e-10)
        # the constant: risk's covariance part and the ambiguity, independent of U
        Sig, const = np.array(b.cov), 0.0
        for _ in range(N):
            Sig = paper.dynamics.A @ Sig @ paper.dynamics.A.T + paper.dynamics.Q
            const += 0.5 * np.trace(paper.goal.Q_goal @ Sig)
        const += 0.5 * N * np.log(np.linalg.det(paper.sensing.R(k_star)))
        np.testing.assert_allclose(p_ra.objective - p_ce.objective, const, rtol=1e-9, atol=1e-9)


def test_shipped_ra_planner_runs_and_matches_ce(paper):
    ra, ce = load_planner("ra-n10", paper), load_planner("ce-n10", paper)
    b = random_belief(np.random.default_rng(2), paper, 5)
    np.testing.assert_allclose(ra.plan(b, 5).u, ce.plan(b, 5).u, atol=1e-12)


@pytest.mark.parametrize("n", [2, 4])
def test_varying_channel_solves_the_linearised_program(n):
    """U minimises CE + the ambiguity linearised at the unconstrained CE trajectory
    (scipy on the dense objective), differs from CE, and the reported objective is exact."""
    sc = load_scenario("paper", channel="path-loss", path_loss_exponent=n, rho_offset=40)
    N = 5
    ra = EFEPlanner(sc, EFEOptions(horizon=N, objective="risk-ambiguity"))
    ce = EFEPlanner(sc, EFEOptions(horizon=N, objective="certainty_equivalent"))
    rng = np.random.default_rng(n)
    b = random_belief(rng, sc, 3)
    p, p_ce = ra.plan(b, 3), ce.plan(b, 3)
    xd = sc.desired(np.arange(4, 4 + N))
    A, B = np.array(sc.dynamics.A), np.array(sc.dynamics.B)

    def means(U):
        mu, out = np.array(b.mean), []
        for t in range(N):
            mu = A @ mu + B @ U[t]
            out.append(mu)
        return np.array(out)

    mu_ref = means(p_ce.u_sequence)  # the unconstrained CE trajectory (no constraints here)
    h = 1e-5  # central differences of 1/2 log det R(k*, x) in x, plain numpy
    g = np.zeros((N, 4))
    for t in range(N):
        for i in range(4):
            dx = np.zeros(4)
            dx[i] = h
            lp = np.log(np.linalg.det(sc.sensing.R(8, mu_ref[t] + dx)))
            lm = np.log(np.linalg.det(sc.sensing.R(8, mu_ref[t] - dx)))
            g[t, i] = 0.25 * (lp - lm) / h

    # the linearised objective is quadratic: its minimiser from the dense normal equations,
    # with the input-to-mean map built column by column from means()
    mu0 = means(np.zeros((N, 2))).ravel()
    G = np.stack([means(e.reshape(N, 2)).ravel() - mu0 for e in np.eye(2 * N)], axis=1)
    Qb = np.kron(np.eye(N), sc.goal.Q_goal)
    H = G.T @ Qb @ G + np.kron(np.eye(N), sc.goal.R_goal)
    u_ref = np.linalg.solve(H, -(G.T @ Qb @ (mu0 - xd.ravel()) + G.T @ g.ravel()))
    np.testing.assert_allclose(p.u_sequence.ravel(), u_ref, rtol=1e-7, atol=1e-8)
    assert np.abs(p.u_sequence - p_ce.u_sequence).max() > 1e-3  # the channel moved the plan
    ref = _risk_ambiguity(sc, b.mean, b.cov, xd, p.u_sequence, sc.k_star())
    np.testing.assert_allclose(p.objective, ref, rtol=1e-10)


@pytest.mark.parametrize("backend", ["clarabel", "cvxpy"])
def test_corridor_with_a_varying_channel_needs_daqp(backend):
    sc = load_scenario("paper", channel="path-loss")
    with pytest.raises(ConfigError, match="field 'backend'.*backend = 'daqp'"):
        EFEPlanner(sc, EFEOptions(objective="risk-ambiguity", rho_corridor=5.0, backend=backend))
    EFEPlanner(sc, EFEOptions(objective="risk-ambiguity", rho_corridor=5.0))  # daqp
    EFEPlanner(load_scenario("paper"), EFEOptions(objective="risk-ambiguity", rho_corridor=5.0))


@pytest.mark.parametrize("name,col,c", [("psi_corridor", 1, 0.05), ("rho_corridor", 0, 0.03)])
def test_corridor_is_measured_from_the_unshifted_desired_states(name, col, c):
    """The ambiguity shifts the cost's target; the corridor stays around x_des. Checked
    against cvxpy on the same cost with the corridor written from x_des (plain numpy
    prediction), where the corridor is active."""
    import cvxpy as cp

    sc = load_scenario("ckm-zones")
    free = EFEPlanner(sc, EFEOptions(objective="risk-ambiguity"))
    p = EFEPlanner(sc, EFEOptions(objective="risk-ambiguity", **{name: c}))
    step = 150  # azimuth 1.5 rad: at the blockage's edge, where the map's gradient is steep
    b = Belief(sc.desired(step), np.eye(4) * 1e-3)
    xd = p.control.desired.window(step)
    pf = free.plan(b, step)
    mu_free = pf.info["planned_mean"]
    assert np.abs(mu_free[:, col] - xd[:, col]).max() > 1.5 * c  # the shift leaves the corridor
    plan = p.plan(b, step)
    assert plan.status == "optimal"
    mu = plan.info["planned_mean"]
    gap = np.abs(mu[:, col] - xd[:, col])
    assert gap.max() <= c + 1e-8 and gap.max() >= c - 1e-6  # held, and active
    # the reference: min sum 1/2 |mu - xs|_Q^2 + 1/2 u'R u, |mu - x_des|_col <= c
    xs = p.control.shifted_desired(b.mean, b.cov, xd)
    d, g = sc.dynamics, sc.goal
    A, B = np.array(d.A), np.array(d.B)
    N = xd.shape[0]
    U = cp.Variable((N, 2))
    x, cost, cons = b.mean, 0, []
    for t in range(N):
        x = A @ x + B @ U[t]
        cost += 0.5 * cp.quad_form(x - xs[t], g.Q_goal) + 0.5 * cp.quad_form(U[t], g.R_goal)
        cons.append(cp.abs(x[col] - xd[t, col]) <= c)
    cp.Problem(cp.Minimize(cost), cons).solve(
        solver=cp.CLARABEL, tol_gap_rel=1e-12, tol_feas=1e-12, tol_gap_abs=1e-12
    )
    np.testing.assert_allclose(plan.u_sequence, U.value, rtol=0, atol=1e-5)


def test_risk_ambiguity_with_constraints_holds_them():
    sc = load_scenario("paper", channel="path-loss", path_loss_exponent=4, rho_offset=40)
    p = EFEPlanner(sc, EFEOptions(objective="risk-ambiguity", a_max=2.0, alpha_max=0.05))
    b = Belief(sc.desired(0) + np.array([8.0, 0.1, 0.0, 0.0]), np.eye(4) * 0.1)
    plan = p.plan(b, 0)
    assert plan.status == "optimal"
    assert np.abs(plan.u_sequence[:, 0]).max() <= 2.0 + 1e-9
    assert np.abs(plan.u_sequence[:, 1]).max() <= 0.05 + 1e-9
