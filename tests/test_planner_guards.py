"""Plans are checked before they are returned (design.md, "Statuses and fallback").

- "optimal" means the returned point solves the original program: with the model's Q and
  the belief covariance scaled by eps (a nearly noise-free model, where the sparse form's
  Q^-1 blocks are huge), every backend returns the dense closed form's u to 1e-6 relative
  or a non-optimal status;
- no planner returns a non-finite u or a k outside its bounds; where even the fallback
  cannot give a finite plan it raises PlanningError with a clear message;
- random beliefs and steps into every shipped planner (hypothesis).
"""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scc_opt import Belief, ConfigError, Plan, Scenario, load_planner, load_scenario, simulate
from scc_opt.bench.planners import shipped_planner_names
from scc_opt.core.errors import PlanningError, SimulationError
from scc_opt.inference import measurement_update

from .conftest import random_belief
from .test_qp import BACKENDS, dense_qp, dense_solution

Q_PAPER = np.diag([1e-2, 1e-3, 1e-2, 1e-3])
UNCONSTRAINED = ["efe-one-step", "efe-n5", "efe-n10", "ce-n10"]


@pytest.mark.parametrize("eps", [1e-2, 1e-4, 1e-6, 1e-8])
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", UNCONSTRAINED)
def test_ill_conditioned_model_optimal_means_exact(name, backend, eps):
    sc = load_scenario("paper", Q=(eps * Q_PAPER).tolist())
    planner = load_planner(name, sc, backend=backend)
    N, objective = planner.options.horizon, planner.options.objective
    rng = np.random.default_rng(7)
    n_optimal = 0
    for _ in range(4):
        step = int(rng.integers(0, 600))
        b0 = random_belief(rng, sc, step)
        b = Belief(b0.mean, eps * b0.cov)
        U = dense_solution(sc, b.mean, b.cov, step, N, objective)
        plan = planner.plan(b, step)
        assert np.all(np.isfinite(plan.u_sequence))
        if plan.status == "optimal":
            n_optimal += 1
            err = np.abs(plan.u_sequence - U).max() / max(1.0, np.abs(U).max())
            assert err <= 1e-6, (plan.status, err)
    # the exact backend certifies every step; the others may fall back, never lie
    if backend == "daqp":
        assert n_optimal == 4


def test_belief_of_1e300_is_refused():
    # the case: coupled planners returned k = -2**63 as "optimal" for it
    with pytest.raises(ConfigError, match=r"field 'belief'.*\|x\| <= 1e\+50"):
        Belief(Scenario.paper().x0, 1e300 * np.eye(4))


@pytest.mark.parametrize("name", ["coupled-n10", "coupled-n10-exact", "coupled-one-step"])
@pytest.mark.parametrize("scale", [1e20, 1e45])
def test_huge_covariance_gives_k_in_range(name, scale):
    sc = Scenario.paper()
    planner = load_planner(name, sc, time_limit_s=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning reaches the user
        plan = planner.plan(Belief(sc.x0, scale * np.eye(4)), 0)
    assert np.all(np.isfinite(plan.u))
    assert plan.k_sequence.dtype.kind == "i"
    assert plan.k_sequence.min() >= 1 and plan.k_sequence.max() <= sc.sensing.K
    if plan.status == "optimal" and planner.options.integer == "exact":  # certified
        assert plan.gap <= 1e-6 * max(1.0, abs(plan.info["sensing_objective"]))


@pytest.mark.parametrize("name", ["greedy", "efe-n10", "ce-n10", "efe-n10-limited", "coupled-n10"])
def test_extreme_mean_gives_finite_plan_or_planning_error(name):
    sc = Scenario.paper()
    planner = load_planner(name, sc)
    with pytest.raises(ConfigError, match="field 'belief'"):  # the 1e308
        Belief(np.full(4, 1e308), np.eye(4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning reaches the user
        try:
            plan = planner.plan(Belief(np.full(4, 1e50), np.eye(4)), 0)
        except PlanningError as exc:
            assert f"planner '{name}' at step 0" in str(exc)
        else:
            assert np.all(np.isfinite(plan.u_sequence))


@pytest.mark.parametrize("name", ["aif-one-step", "fixed-k", "random-sensing"])
def test_closed_form_on_a_covariance_it_cannot_invert_is_a_planning_error(name):
    # a huge covariance whose S_u = A W A' + Q + Q_goal^-1 is exactly singular in floating
    # point, whatever the BLAS kernel: W = c u u' with u = e_rho + e_psi (both positions,
    # perfectly correlated) and c = 2^70. A's first two columns are unit vectors, so every
    # product in A W A' is exact and gives W again; c absorbs Q + Q_goal^-1 (below half of its
    # ulp), so S_u has two equal rows and no LU factorisation of it has a nonzero pivot.
    # (Rank-deficient, so it is given as a trusted posterior, as the loop gives its own.)
    sc = Scenario.paper()
    d, goal = sc.dynamics, sc.goal
    u = np.array([1.0, 1.0, 0.0, 0.0])
    W = 2.0**70 * np.outer(u, u)
    S_u = d.A @ W @ d.A.T + (d.Q + np.linalg.inv(goal.Q_goal))
    assert np.array_equal(S_u[0], S_u[1]) and np.array_equal(S_u[:2, :2], W[:2, :2])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.inv(S_u)
    with pytest.raises(PlanningError, match=rf"planner '{name}' at step 1: .*\(numerical_error\)"):
        load_planner(name, sc).plan(Belief.trusted(sc.x0, W), 1)


def test_a_w0_whose_kalman_recursion_loses_definiteness_is_refused(monkeypatch):
    # whether a huge W0 (1e20 I) loses definiteness, and at which step, depends on how the
    # BLAS kernel rounds the cancellation; so the loss is made explicit: the loop's update
    # (the scenario check's own), from its third call on, gives a posterior with an exactly
    # negative variance, which no Cholesky factorisation accepts
    real_update, calls = measurement_update, []

    def loses_definiteness(*args):
        m, W, F = real_update(*args)
        calls.append(len(calls) + 1)
        if calls[-1] >= 3:
            W = W.copy()
            W[3, 3] = -W[3, 3]
        return m, W, F

    sc = Scenario.paper()
    with monkeypatch.context() as mp:
        mp.setattr("scc_opt.model.scenario.measurement_update", loses_definiteness)
        with pytest.raises(
            ConfigError, match=r"field 'W0': the Kalman covariance .* with k = 1 .* at step 3 "
        ):
            sc.replace(W0=[1e10] * 4)
    assert calls == [1, 2, 3]
    # a large W0 whose every posterior keeps a factor with a wide margin (the rounding errors
    # of the cancellation, about 1e-6 at step 2, against a smallest eigenvalue of 2e-3;
    # around 1e14 I they are of the eigenvalue's size) is accepted, and the loop runs
    sc = sc.replace(W0=[1e10] * 4)
    run = simulate(sc, load_planner("ce-n10", sc), seed=0, steps=20)
    for t in range(run.covs.shape[0]):
        np.linalg.cholesky(run.covs[t])


def test_a_planner_refusing_its_belief_is_reported_with_the_step():
    class Refuses(load_planner("aif-one-step", Scenario.paper()).__class__):
        def plan(self, belief, step):
            if step == 3:
                raise ConfigError("expected a positive-definite covariance", field="W")
            return super().plan(belief, step)

    sc = Scenario.paper()
    with pytest.raises(
        SimulationError, match=r"step 3 \(planner 'x', seed 4\): the planner refused"
    ):
        simulate(sc, Refuses(sc, name="x"), seed=4, steps=6)


def test_checked_refuses_non_finite_and_out_of_range_plans():
    sc = Scenario.paper()
    planner = load_planner("efe-n10", sc, k_min=4, k_max=40)
    good = planner.plan(Belief(sc.x0, np.array(sc.dynamics.Q)), 0)
    bad_u = Plan(np.array([np.nan, 0.0]), 32, good.u_sequence, good.k_sequence, "optimal")
    with pytest.raises(PlanningError, match=r"planner 'efe-n10' at step 3: no finite input"):
        planner.checked(bad_u, 3)
    k = good.k_sequence.copy()
    k[0] = 41
    bad_k = Plan(good.u, 41, good.u_sequence, k, "optimal")
    with pytest.raises(PlanningError, match=r"subcarriers .* outside 4\.\.40"):
        planner.checked(bad_k, 3)


def test_plan_init_follows_the_fields():
    """Plan's hand-written __init__ takes the dataclass fields in order, with their defaults,
    converts and validates as documented, and the instance stays frozen."""
    import dataclasses
    import inspect

    fields = dataclasses.fields(Plan)
    params = list(inspect.signature(Plan.__init__).parameters.values())[1:]
    assert [p.name for p in params] == [f.name for f in fields]
    for p, f in zip(params, fields, strict=True):
        if f.default is not dataclasses.MISSING:
            assert p.default == f.default or (np.isnan(p.default) and np.isnan(f.default)), f.name
        elif f.default_factory is not dataclasses.MISSING:
            assert p.default is None, f.name  # None -> a fresh dict
        else:
            assert p.default is inspect.Parameter.empty, f.name
    # only u, k_next, the two sequences and the status may be given by position
    positional = [p.name for p in params if p.kind is not inspect.Parameter.KEYWORD_ONLY]
    assert positional == ["u", "k_next", "u_sequence", "k_sequence", "status"]
    a, b = Plan([1, 2], np.int64(7), [[1, 2]], [7], "optimal"), Plan([1, 2], 7, [[1, 2]], [7], "x")
    assert a.u.dtype == float and a.u.shape == (2,) and a.u_sequence.shape == (1, 2)
    assert type(a.k_next) is int and a.k_next == 7 and a.info == {} and a.info is not b.info
    assert np.isnan(a.objective) and a.solver == "closed-form" and a.nodes == 0
    c = dataclasses.replace(a, u=np.array([3.0, 4.0]), info={"x": 1})
    assert c.u.tolist() == [3.0, 4.0] and c.info == {"x": 1} and c.k_sequence.tolist() == [7]
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.u = np.zeros(2)
    with pytest.raises(ValueError, match="k_sequence"):
        Plan([1, 2], 7, [[1, 2]], [], "optimal")
    with pytest.raises(ValueError):
        Plan([1, 2, 3], 7, [[1, 2]], [7], "optimal")  # u is not (2,)


@pytest.mark.parametrize("step", [-1, 1.5, True, "3", 10**10])
def test_step_is_validated(step):
    planner = load_planner("efe-n10", Scenario.paper())
    with pytest.raises(ConfigError, match="field 'step'"):
        planner.plan(Belief(Scenario.paper().x0, np.eye(4)), step)


def test_far_step_plans_without_growing_tables():
    sc = Scenario.paper()
    planner = load_planner("coupled-n10-exact", sc, time_limit_s=1.0)
    plan = planner.plan(Belief(sc.desired(10**8), np.array(sc.dynamics.Q)), 10**8)
    assert np.all(np.isfinite(plan.u)) and 1 <= plan.k_next <= sc.sensing.K
    assert planner.control.desired._xd.shape[0] < 10**4  # the window was computed alone


def test_plan_rejects_non_belief():
    planner = load_planner("aif-one-step", Scenario.paper())
    with pytest.raises(ConfigError, match="expected a Belief"):
        planner.plan((np.zeros(4), np.eye(4)), 0)


# ------------------------------------------------------------------ property-based
SHIPPED = shipped_planner_names()
_PLANNERS: dict = {}


def _planner(name):
    if name not in _PLANNERS:
        over = {"time_limit_s": 0.2} if "exact" in name or name == "coupled-one-step" else {}
        _PLANNERS[name] = load_planner(name, Scenario.paper(), **over)
    return _PLANNERS[name]


@st.composite
def beliefs(draw):
    scale = draw(st.sampled_from([1e-12, 1e-6, 1e-2, 1.0, 1e3, 1e8, 1e150]))
    off = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4)))
    L = np.array(draw(st.lists(st.floats(-1, 1), min_size=16, max_size=16))).reshape(4, 4)
    cov = scale * (L @ L.T + 1e-3 * np.eye(4))
    step = draw(st.integers(0, 10**6))
    mean = Scenario.paper().desired(step) + off * draw(st.sampled_from([1.0, 1e3, 1e100]))
    return mean, 0.5 * (cov + cov.T), step


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(name=st.sampled_from(SHIPPED), belief=beliefs())
def test_random_beliefs_into_shipped_planners(name, belief):
    mean, cov, step = belief
    planner = _planner(name)
    planner.reset()
    K = planner.scenario.sensing.K
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            b = Belief(mean, cov)
            plan = planner.plan(b, step)
        except ConfigError as exc:  # invalid belief, or no finite plan: a clear message
            assert str(exc) and "\n" not in str(exc)
            return
    assert np.all(np.isfinite(plan.u)) and np.all(np.isfinite(plan.u_sequence))
    lo, hi = planner.k_bounds
    assert 1 <= lo <= plan.k_next <= hi <= K
    assert plan.k_sequence.dtype.kind == "i"
    assert np.all((plan.k_sequence >= lo) & (plan.k_sequence <= hi))


# ------------------------------------------------------------------ constrained, ill-conditioned
LIMITS = dict(a_max=2.0, alpha_max=0.05, da_max=1.0, dalpha_max=0.04, rho_min=90.0, v_rho_max=6.0)


def _dense_constrained_kkt(sc, m, W, step, N, objective, U, u_prev):
    """Independent KKT residual of ``U`` for the dense QP of ``dense_solution`` with the rows
    of ``LIMITS`` built here: multipliers of the active rows by non-negative least squares."""
    from scipy.optimize import nnls

    H, f, Phi, G = dense_qp(sc, m, W, step, N, objective)
    rows, rhs = [], []
    D = np.eye(2 * N) - np.eye(2 * N, k=-2)  # rate: u_t - u_{t-1}
    d0 = np.zeros(2 * N)
    d0[:2] = u_prev
    for sgn in (1.0, -1.0):
        for c, lim in ((0, LIMITS["a_max"]), (1, LIMITS["alpha_max"])):
            rows += [sgn * np.eye(2 * N)[c::2]]
            rhs += [np.full(N, lim)]
        for c, lim in ((0, LIMITS["da_max"]), (1, LIMITS["dalpha_max"])):
            rows += [sgn * D[c::2]]
            rhs += [lim + sgn * d0[c::2]]
        rows += [sgn * G[2::4]]  # v_rho of the planned mean
        rhs += [LIMITS["v_rho_max"] - sgn * (Phi @ m)[2::4]]
    rows += [-G[0::4]]  # rho >= rho_min
    rhs += [-LIMITS["rho_min"] + (Phi @ m)[0::4]]
    Ac, bc = np.vstack(rows), np.concatenate(rhs)
    u = U.ravel()
    grad = H @ u + f
    slack = bc - Ac @ u
    act = slack <= 1e-7 * np.maximum(1.0, np.abs(bc))
    z = nnls(Ac[act].T, -grad)[0] if act.any() else np.zeros(0)
    stat = np.abs(grad + Ac[act].T @ z).max() / max(1.0, np.abs(grad).max(), np.abs(f).max())
    return max(stat, max(0.0, -slack.min()) / max(1.0, np.abs(bc).max()))


@pytest.mark.parametrize("eps", [1e-2, 1e-4, 1e-6, 1e-8])
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
def test_ill_conditioned_constrained_optimal_is_a_kkt_point(objective, backend, eps):
    sc = load_scenario("paper", Q=(eps * Q_PAPER).tolist())
    planner = load_planner("efe-n10", sc, backend=backend, objective=objective, **LIMITS)
    rng = np.random.default_rng(11)
    for _ in range(3):
        step = int(rng.integers(0, 600))
        b0 = random_belief(rng, sc, step)
        b = Belief(b0.mean, eps * b0.cov)
        planner.reset()
        plan = planner.plan(b, step)
        assert np.all(np.isfinite(plan.u_sequence))
        if plan.status == "optimal":
            r = _dense_constrained_kkt(sc, b.mean, b.cov, step, 10, objective, plan.u_sequence,
                                       np.zeros(2))  # fmt: skip
            assert r <= 1e-6, r
