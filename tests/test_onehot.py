"""The paper's sensing rule as the literal joint program over u and one-hot k (design.md,
"The one-hot joint program")."""

import numpy as np
import pytest

from scc_opt import ConfigError, load_scenario
from scc_opt.planning.closed_form import aif_control
from scc_opt.planning.efe import EFEOptions, EFEPlanner
from scc_opt.planning.onehot import OneHotOptions, OneHotPlanner

from .conftest import random_belief


def onehot(sc, integer, **kw):
    return OneHotPlanner(sc, OneHotOptions(integer=integer, tol=1e-10, **kw))


@pytest.mark.parametrize("integer, u_tol", [("relaxed", 1e-7), ("exact", 2e-3)])
@pytest.mark.parametrize("alpha", [1e-4, 1e-3, 1e-2, 1e-1])
def test_one_hot_gives_closed_form_k_and_u(alpha, integer, u_tol):
    # relaxed: Clarabel on the simplex (exact: a linear cost over a simplex has a vertex
    # optimum); exact: boolean z by SCIP (its default tolerances are ~1e-6 relative)
    sc = load_scenario("paper", alpha=alpha)
    planner = onehot(sc, integer, horizon=1)
    rng = np.random.default_rng(int(alpha * 1e4))
    for _ in range(3):
        step = int(rng.integers(0, 600))
        b = random_belief(rng, sc, step)
        plan = planner.plan(b, step)
        u, _ = aif_control(sc, b.mean, b.cov, step)
        assert plan.status == "optimal"
        assert plan.k_next == sc.k_star()
        np.testing.assert_allclose(plan.u, u, rtol=0, atol=u_tol * max(1.0, np.abs(u).max()))


def test_one_hot_budget_is_solved_exactly():
    sc = load_scenario("paper", alpha=1e-1)
    plan = onehot(sc, "exact", horizon=3, budget=5).plan(
        random_belief(np.random.default_rng(0), sc, 0), 0
    )
    ks = np.arange(1, 65)
    js = sc.sensing_cost(ks)
    # brute force over all schedules with sum <= 5
    best = min(
        (
            (a, b, c)
            for a in range(1, 4)
            for b in range(1, 4)
            for c in range(1, 4)
            if a + b + c <= 5
        ),
        key=lambda t: sum(js[k - 1] for k in t),
    )
    assert sorted(plan.k_sequence.tolist()) == sorted(best)
    assert plan.k_sequence.sum() <= 5


def test_one_hot_needs_cvxpy_backend_and_goal_prior():
    sc = load_scenario("paper")
    with pytest.raises(ConfigError, match="backend must be 'cvxpy'"):
        OneHotPlanner(sc, OneHotOptions(backend="clarabel"))
    with pytest.raises(ConfigError, match="use type = 'onehot'"):
        EFEPlanner(sc, EFEOptions(formulation="one-hot"))
    with pytest.raises(ConfigError, match="not installed"):
        OneHotPlanner(sc, OneHotOptions(integer="exact", mip_solver="NOSUCH"))
    with pytest.raises(ConfigError, match="integer = 'exact'"):
        OneHotOptions(budget=10)
    with pytest.raises(ConfigError, match="field 'budget'"):
        EFEPlanner(sc, EFEOptions(budget=10))
