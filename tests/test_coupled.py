"""The coupled planner: EFE QP for u plus the coupled sensing program for k.

design.md, "Coupled sensing".
"""

import numpy as np
import pytest

from scc_opt import Belief, load_experiment, load_planner, load_scenario, run_experiment, summarize
from scc_opt.planning.efe import EFEOptions, EFEPlanner
from scc_opt.planning.sensing import CoupledSensing

from .conftest import random_belief


@pytest.mark.parametrize("alpha, k_star", [(1e-4, 64), (1e-3, 32), (1e-2, 10), (1e-1, 3)])
@pytest.mark.parametrize("name", ["efe-one-step", "efe-n10", "ce-n10"])
def test_goal_prior_rule_gives_paper_k_star(name, alpha, k_star):
    sc = load_scenario("paper", alpha=alpha)
    plan = load_planner(name, sc).plan(random_belief(np.random.default_rng(0), sc, 3), 3)
    assert plan.k_next == k_star and np.all(plan.k_sequence == k_star)


def _one_step_brute_force(sc, W):
    """argmin_k tr(Gamma_1 P_1(k)) + J_s(k), everything computed here with numpy."""
    d, g = sc.dynamics, sc.goal
    A, B, C, Q = d.A, d.B, d.C, d.Q
    S = g.Q_goal  # Riccati over one step with terminal weight Q_goal
    H = g.R_goal + B.T @ S @ B
    L = np.linalg.solve(H, B.T @ S @ A)
    Gamma = L.T @ H @ L
    M = A @ W @ A.T + Q
    costs = []
    for k in range(1, sc.sensing.K + 1):
        P = np.linalg.inv(np.linalg.inv(M) + C.T @ np.linalg.inv(sc.sensing.R(k)) @ C)
        costs.append(np.trace(Gamma @ P) + sc.sensing_cost(k))
    return int(np.argmin(costs)) + 1, float(min(costs))


@pytest.mark.parametrize("alpha", [1e-3, 1e-2, 1e-1])
def test_coupled_one_step_equals_brute_force(alpha):
    sc = load_scenario("paper", alpha=alpha)
    planner = load_planner("coupled-one-step", sc)
    rng = np.random.default_rng(int(1 / alpha))
    for _ in range(5):
        b = random_belief(rng, sc, 10)
        plan = planner.plan(b, 10)
        k_ref, f_ref = _one_step_brute_force(sc, b.cov)
        assert plan.status == "optimal" and plan.k_next == k_ref
        np.testing.assert_allclose(plan.info["sensing_objective"], f_ref, rtol=1e-9)
        assert plan.bound <= plan.info["sensing_objective"] + 1e-9 * abs(f_ref)


def test_coupled_plan_combines_the_two_blocks(paper):
    planner = load_planner("coupled-n10", paper)
    control = load_planner("efe-n10", paper)
    b = random_belief(np.random.default_rng(4), paper, 20)
    plan, ref = planner.plan(b, 20), control.plan(b, 20)
    sens = CoupledSensing(paper, 10, integer="round").solve(b.cov)
    np.testing.assert_array_equal(plan.k_sequence, sens.k)
    np.testing.assert_allclose(plan.u_sequence, ref.u_sequence, rtol=1e-9, atol=1e-12)
    # objective = the control QP's; the sensing program's value, bound and gap are separate
    np.testing.assert_allclose(plan.objective, ref.objective, rtol=1e-12)
    np.testing.assert_allclose(plan.info["sensing_objective"], sens.objective, rtol=1e-12)
    assert plan.gap == pytest.approx(sens.gap) and plan.gap >= -1e-9
    assert plan.bound <= plan.info["sensing_objective"]


def test_node_limit_is_reported_in_the_status(paper):
    planner = EFEPlanner(
        paper, EFEOptions(horizon=10, sensing="coupled", integer="exact", node_limit=2)
    )
    plan = planner.plan(Belief(paper.x0, paper.W0), 0)
    assert plan.status == "sensing:node_limit" and not plan.ok
    assert plan.gap > 0 and plan.bound < plan.info["sensing_objective"]
    assert plan.k_sequence.shape == (10,)


def test_budget_and_bounds_hold_in_closed_loop(paper):
    from scc_opt import simulate

    planner = load_planner("coupled-n10-budget", paper)
    o = planner.options
    seen = []
    orig = planner.plan
    planner.plan = lambda b, t: seen.append(orig(b, t)) or seen[-1]
    simulate(paper, planner, seed=0, steps=15)
    assert len(seen) == 15
    for p in seen:
        assert p.k_sequence.sum() <= o.budget
        assert np.all((p.k_sequence >= o.k_min) & (p.k_sequence <= o.k_max))


def test_coupled_beats_the_paper_rule_where_estimation_is_expensive():
    """Coupled beats the paper's rule at alpha = 1e-1, 20 seeds, paired disturbances. The
    first 150 of 628 steps (a quarter of the run's time): the upper 95% bounds are -3521
    (vs aif-one-step) and -389 (vs efe-n10) there, measured; the full run is results.md's."""
    exp = load_experiment("coupled-alpha-sweep", steps=150)
    rows = tuple(r for r in exp.rows if r.params["alpha"] == 1e-1)
    assert [r.planner.name for r in rows] == ["aif-one-step", "efe-n10", "coupled-n10"]
    from dataclasses import replace

    exp = replace(exp, rows=rows)
    s = summarize(exp, run_experiment(exp, workers=2))
    diffs = {d["b"]: d["total_cost"] for d in s["paired_differences"]}
    assert set(diffs) == {"aif-one-step", "efe-n10"}
    for b, d in diffs.items():
        assert d["ci95"][1] < 0, (b, d)  # coupled lower, beyond the 95% CI
