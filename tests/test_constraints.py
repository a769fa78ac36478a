"""Constraints as data: one description read by every backend (design.md, "Constraints").

The two constraints added through the data layer alone -- a maximum planned angular speed
and a tracking corridor on the range -- hold on every step of a closed-loop run, on both
backends and both objectives, and bind (the unconstrained run violates them).
"""

import numpy as np
import pytest

from scc_opt import Belief, load_planner, load_scenario, simulate
from scc_opt.planning.base import Planner
from scc_opt.planning.control import CONSTRAINT_BUILDERS, ConstraintSet, StageConstraint
from scc_opt.planning.control.constraints import build_constraints

BACKENDS = ["daqp", "clarabel", "cvxpy"]
OBJECTIVES = ["efe", "certainty_equivalent"]
N, STEPS = 10, 60
# starts 3 m and 0.03 rad/s off the desired trajectory, so both limits bind early
SCENARIO = dict(x0=[103.0, 0.0, 5.0, 0.13])


class _Recorder(Planner):
    def __init__(self, inner):
        super().__init__(inner.scenario, inner.options, inner.name)
        self.inner, self.plans = inner, []

    def reset(self, rng=None):
        self.inner.reset(rng)

    def plan(self, belief, step):
        p = self.inner.plan(belief, step)
        self.plans.append((step, p))
        return p


def _closed_loop(backend, objective, **limits):
    sc = load_scenario("paper", **SCENARIO)
    rec = _Recorder(load_planner("efe-n10", sc, backend=backend, objective=objective, **limits))
    run = simulate(sc, rec, seed=0, steps=STEPS)
    mu = np.array([p.info["planned_mean"] for _, p in rec.plans])  # (T, N, 4)
    xd = np.array([sc.desired(np.arange(t + 1, t + N + 1)) for t, _ in rec.plans])
    return run, mu, xd


# planned-mean quantity each new constraint bounds
QUANTITY = {
    "omega_max": (0.105, lambda mu, xd: np.abs(mu[..., 3])),
    "rho_corridor": (2.0, lambda mu, xd: np.abs(mu[..., 0] - xd[..., 0])),
    "psi_corridor": (0.1, lambda mu, xd: np.abs(mu[..., 1] - xd[..., 1])),
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("name", sorted(QUANTITY))
def test_new_constraint_holds_on_every_closed_loop_step(backend, objective, name):
    limit, quantity = QUANTITY[name]
    run, mu, xd = _closed_loop(backend, objective, **{name: limit})
    assert set(run.statuses) == {"optimal"}  # every step solved, none from the fallback
    assert np.all(quantity(mu, xd) <= limit + 1e-6)
    # the limit binds: active at the optimum, and violated without it
    assert np.max(quantity(mu, xd)) >= limit - 1e-6
    _, mu0, xd0 = _closed_loop(backend, objective)
    assert np.max(quantity(mu0, xd0)) > 1.1 * limit


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_both_backends_read_the_same_constraints(objective):
    # the same beliefs into both backends; tight tolerances, since interior-point solutions
    # of a constrained QP agree only to the solver's accuracy (see test_qp)
    limits = dict(omega_max=0.105, rho_corridor=2.0, tol=1e-10, max_iter=500)
    run, _, _ = _closed_loop("clarabel", objective, **limits)
    sc = load_scenario("paper", **SCENARIO)
    fast = load_planner("efe-n10", sc, objective=objective, **limits)
    ref = load_planner("efe-n10", sc, backend="cvxpy", objective=objective, **limits)
    for t in range(0, STEPS, 5):
        b = Belief(run.means[t], run.covs[t])
        a, c = fast.plan(b, t), ref.plan(b, t)
        assert a.status == c.status == "optimal"
        # equal optima; the points agree to ~1e-4 only, along directions where the objective
        # is flat to 1e-9 (interior-point accuracy at tol 1e-10)
        np.testing.assert_allclose(a.objective, c.objective, rtol=1e-9)
        np.testing.assert_allclose(a.u_sequence, c.u_sequence, rtol=0, atol=1e-3)


def test_constraint_rows_as_data():
    cs = build_constraints({"a_max": 2.0, "rho_min": 10.0, "rho_corridor": 1.5})
    assert [c.name for c in cs] == ["a_max", "rho_min", "rho_corridor"]
    assert [c.sides for c in cs] == [(1.0, -1.0), (-1.0,), (1.0, -1.0)]
    np.testing.assert_array_equal(cs.input_box, [2.0, np.inf])
    assert cs.rate_box is None
    assert cs.rows[2].on == "dx" and cs.rows[2].limit(-1.0) == 1.5
    # the table's order is the documented row order, and every builder yields its option
    for name, build in CONSTRAINT_BUILDERS.items():
        assert build(1.0).name == name
    with pytest.raises(ValueError, match="unknown constraint target"):
        StageConstraint("bad", "y", [1.0, 0.0], -1.0, 1.0)
    assert len(ConstraintSet()) == 0
