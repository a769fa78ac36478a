"""The N-step EFE / certainty-equivalent QP planners.

design.md, "The N-step control QP" and "Constraints".
"""

import inspect
import warnings

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from scc_opt import Belief, ConfigError, Scenario, load_planner, load_scenario, simulate
from scc_opt.planning.closed_form import aif_control
from scc_opt.planning.efe import EFEOptions, EFEPlanner

from .conftest import random_belief, random_spd

BACKENDS = ["daqp", "clarabel", "cvxpy"]


def make(sc, **kw):
    return EFEPlanner(sc, EFEOptions(**kw))


def dense_qp(sc, m, W, step, N, objective="efe", Qf=None):
    """The dense form (design.md, "The N-step control QP"), in numpy, apart from the planner:
    ``(H, f, Phi, G)`` of ``min 1/2 U'HU + f'U`` with the planned mean ``Phi m + G U``."""
    d, g = sc.dynamics, sc.goal
    A, B, Q = d.A, d.B, d.Q
    Phi = np.vstack([np.linalg.matrix_power(A, t + 1) for t in range(N)])
    G = np.zeros((4 * N, 2 * N))
    Lam = np.zeros((4 * N, 4 * N))
    for t in range(N):
        for j in range(t + 1):
            Ap = np.linalg.matrix_power(A, t - j)
            G[4 * t : 4 * t + 4, 2 * j : 2 * j + 2] = Ap @ B
            Lam[4 * t : 4 * t + 4, 4 * j : 4 * j + 4] = Ap
    Qs = [g.Q_goal] * N
    if Qf is not None:
        Qs[-1] = Qf
    Qbig = np.zeros((4 * N, 4 * N))
    for t in range(N):
        Qbig[4 * t : 4 * t + 4, 4 * t : 4 * t + 4] = Qs[t]
    Xd = sc.desired(np.arange(step + 1, step + N + 1)).ravel()
    Rbig = np.kron(np.eye(N), g.R_goal)
    if objective == "efe":
        Sigma = Phi @ W @ Phi.T + Lam @ np.kron(np.eye(N), Q) @ Lam.T + np.linalg.inv(Qbig)
        Wt = np.linalg.inv(Sigma)
    else:
        Wt = Qbig
    H = G.T @ Wt @ G + Rbig
    return H, G.T @ Wt @ (Phi @ m - Xd), Phi, G


def dense_solution(sc, m, W, step, N, objective="efe", Qf=None):
    """The unconstrained optimum of :func:`dense_qp`, shape (N, 2)."""
    H, f, _, _ = dense_qp(sc, m, W, step, N, objective, Qf)
    return np.linalg.solve(H, -f).reshape(N, 2)


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_step_qp_equals_paper_closed_form(paper, backend):
    planner = make(paper, horizon=1, backend=backend, tol=1e-10)
    rng = np.random.default_rng(100)
    for _ in range(200):
        step = int(rng.integers(0, 700))
        b = random_belief(rng, paper, step)
        u_cf, obj_cf = aif_control(paper, b.mean, b.cov, step)
        plan = planner.plan(b, step)
        assert plan.status == "optimal"
        np.testing.assert_allclose(plan.u, u_cf, rtol=1e-6, atol=1e-9 * np.abs(u_cf).max())
        # minimising the latent states out of the QP leaves exactly the closed form's quadratic
        np.testing.assert_allclose(plan.objective, obj_cf, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
@pytest.mark.parametrize("N", [1, 2, 5, 10])
def test_n_step_qp_equals_dense_form(paper, backend, objective, N):
    planner = make(paper, horizon=N, objective=objective, backend=backend, tol=1e-10)
    rng = np.random.default_rng(N)
    for _ in range(5):
        step = int(rng.integers(0, 600))
        b = random_belief(rng, paper, step)
        U = dense_solution(paper, b.mean, b.cov, step, N, objective)
        plan = planner.plan(b, step)
        assert plan.status == "optimal"
        np.testing.assert_allclose(plan.u_sequence, U, rtol=1e-6, atol=1e-6 * np.abs(U).max())
        np.testing.assert_array_equal(plan.u, plan.u_sequence[0])
        assert plan.k_sequence.shape == (N,) and plan.k_next == paper.k_star()


def test_terminal_weight_matrix_matches_dense_form(paper):
    Qf = np.diag([50.0, 5.0, 1.0, 1.0])
    planner = make(paper, horizon=5, terminal_weight=Qf.tolist(), tol=1e-10)
    b = random_belief(np.random.default_rng(3), paper, 40)
    U = dense_solution(paper, b.mean, b.cov, 40, 5, "efe", Qf=Qf)
    np.testing.assert_allclose(planner.plan(b, 40).u_sequence, U, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("backend", BACKENDS)
def test_certainty_equivalent_with_dare_terminal_is_lqr(backend):
    # regulation to x_des = 0: the first input is -K m with the infinite-horizon LQR gain
    sc = load_scenario(
        "paper", rho_offset=0.0, rho_amplitude=0.0, v_rho_amplitude=0.0, omega_des=0.0
    )
    d, g = sc.dynamics, sc.goal
    P = solve_discrete_are(d.A, d.B, g.Q_goal, g.R_goal)
    K = np.linalg.solve(g.R_goal + d.B.T @ P @ d.B, d.B.T @ P @ d.A)
    planner = make(
        sc,
        horizon=30,
        objective="certainty_equivalent",
        terminal_weight="dare",
        backend=backend,
        tol=1e-10,
    )
    rng = np.random.default_rng(7)
    for _ in range(5):
        m = rng.normal(0, [5.0, 0.5, 2.0, 0.1])
        plan = planner.plan(Belief(m, np.eye(4)), 0)
        np.testing.assert_allclose(plan.u, -K @ m, rtol=1e-6, atol=1e-8)
    # without the terminal weight a long horizon converges to the same gain
    long = make(sc, horizon=150, objective="certainty_equivalent", tol=1e-10)
    m = rng.normal(0, [5.0, 0.5, 2.0, 0.1])
    np.testing.assert_allclose(long.plan(Belief(m, np.eye(4)), 0).u, -K @ m, rtol=1e-5)


LIMITS = dict(a_max=2.0, alpha_max=0.05, da_max=1.0, dalpha_max=0.04, rho_min=90.0, v_rho_max=6.0)


@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
def test_cvxpy_problem_is_dpp(paper, objective):
    planner = make(paper, horizon=10, objective=objective, backend="cvxpy", **LIMITS)
    prob = planner.qp.problem
    assert prob.is_dpp()
    # the rule cvxpy applies for Clarabel: quad_form in the QP sense where is_dpp takes that
    # option (cvxpy 1.5's does not, and applies is_dpp() above to every solver)
    if "quad_form_dpp" in inspect.signature(prob.is_dpp).parameters:
        assert prob.is_dpp("dcp", quad_form_dpp="qp")


@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
def test_fast_backend_equals_cvxpy(paper, objective):
    fast = make(paper, horizon=10, objective=objective, tol=1e-10)
    ref = make(paper, horizon=10, objective=objective, backend="cvxpy", tol=1e-10)
    tight = dict(tol=1e-12, max_iter=500)
    fast_c = make(paper, horizon=10, objective=objective, **tight, **LIMITS)
    ref_c = make(paper, horizon=10, objective=objective, backend="cvxpy", **tight, **LIMITS)
    rng = np.random.default_rng(11)
    n_compared = 0
    for _ in range(12):
        step = int(rng.integers(0, 600))
        b = Belief(
            paper.desired(step) + rng.normal(0, [1.0, 0.02, 0.5, 0.01]),
            random_spd(rng, 4, scale=0.05),
        )
        a, c = fast.plan(b, step), ref.plan(b, step)
        np.testing.assert_allclose(a.u_sequence, c.u_sequence, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(a.objective, c.objective, rtol=1e-7)
        fast_c.reset(), ref_c.reset()  # same last input for the rate limits
        a, c = fast_c.plan(b, step), ref_c.plan(b, step)
        assert a.status == c.status == "optimal"
        # constrained: equal optima; at tol = 1e-12 the interior-point solutions agree to 5e-5
        # (measured max 6e-6: the objective is flat to ~1e-10 along such differences; at
        # tol = 1e-10 both backends are off by up to 3e-4 from a tol = 1e-13 reference)
        np.testing.assert_allclose(a.objective, c.objective, rtol=1e-9)
        np.testing.assert_allclose(a.u_sequence, c.u_sequence, rtol=0, atol=5e-5)
        n_compared += 1
    assert n_compared == 12


def _check_plan_limits(plan, opts, u_prev, tol=1e-6):
    # input box and rate limits hold for every plan, the fallback's included
    U = plan.u_sequence
    assert np.all(np.abs(U[:, 0]) <= opts.a_max + tol)
    assert np.all(np.abs(U[:, 1]) <= opts.alpha_max + tol)
    dU = np.diff(np.vstack([u_prev, U]), axis=0)
    assert np.all(np.abs(dU[:, 0]) <= opts.da_max + tol)
    assert np.all(np.abs(dU[:, 1]) <= opts.dalpha_max + tol)
    if plan.status.startswith("fallback:"):
        return  # the fallback does not guarantee the state constraints
    mu = plan.info["planned_mean"]
    assert np.all(mu[:, 0] >= opts.rho_min - tol)
    assert np.all(np.abs(mu[:, 2]) <= opts.v_rho_max + tol)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
def test_constraints_hold_in_closed_loop(backend, objective):
    sc = Scenario.paper_as_written()  # large initial transient: the limits bind
    planner = load_planner("efe-n10-limited", sc, backend=backend, objective=objective)
    opts = planner.options
    planner.reset()
    calls = []
    orig = planner.plan

    def spy(belief, step):
        u_prev = planner._u_prev.copy()
        plan = orig(belief, step)
        calls.append((plan, u_prev))
        return plan

    planner.plan = spy
    run = simulate(sc, planner, seed=0, steps=60)
    assert len(calls) == 60
    assert any(p.status.startswith("fallback:") for p, _ in calls) or objective == "efe"
    saturated = 0
    for plan, u_prev in calls:
        _check_plan_limits(plan, opts, u_prev)
        saturated += np.isclose(abs(plan.u[0]), opts.a_max, atol=1e-6)
    assert saturated >= 3  # the limit really binds
    np.testing.assert_array_equal(run.u, np.array([p.u for p, _ in calls]))
    assert sum(p.status == "optimal" for p, _ in calls) >= 40  # CE: ~12 truly infeasible


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_request_falls_back(paper, backend):
    # the UAV is at range ~100 and cannot reach 150 m in one second with |a_rho| <= 1
    planner = make(paper, horizon=10, backend=backend, a_max=1.0, rho_min=150.0)
    b = Belief(paper.desired(0), paper.W0)
    plan = planner.plan(b, 0)
    assert plan.status.startswith("fallback:") and "infeasible" in plan.status
    assert not plan.ok
    # documented fallback: the unconstrained optimum clipped to the input box
    U = dense_solution(paper, b.mean, b.cov, 0, 10)
    np.testing.assert_allclose(plan.u_sequence, np.clip(U, -1.0, 1.0), rtol=1e-6, atol=1e-8)
    run = simulate(paper, planner, seed=0, steps=5)  # the run goes on
    assert all(s.startswith("fallback:") for s in run.statuses)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"objective": "mpc"}, "objective"),
        ({"backend": "osqp"}, "backend"),
        ({"a_max": -1.0}, "a_max"),
        ({"rho_min": -5.0}, "rho_min"),
        ({"terminal_weight": "lqr"}, "terminal_weight"),
        ({"terminal_weight": [1, 1, 1, -1]}, "terminal_weight"),
        ({"tol": 0.0}, "tol"),
    ],
)
def test_option_validation(kw, field):
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        EFEOptions.parse(kw)


@pytest.mark.parametrize("name", ["efe-one-step", "efe-n5", "efe-n10", "ce-n10", "efe-n10-limited"])
def test_shipped_qp_planners_run(paper, name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. cvxpy's "not DPP" warning would fail here
        run = simulate(paper, load_planner(name, paper), seed=1, steps=20)
    assert run.status_counts() == {"optimal": 20}


@pytest.mark.parametrize(
    "name, backend",
    [("efe-n10-limited", "clarabel"), ("efe-n10-limited", "cvxpy"), ("coupled-n10", "clarabel")],
)
def test_a_run_does_not_depend_on_earlier_runs(name, backend):
    # the Clarabel solver is updated in place between steps; reset() must forget it so that
    # a run is the same on a fresh planner and on one that ran other seeds before
    sc = Scenario.paper_as_written()
    used = load_planner(name, sc, backend=backend)
    simulate(sc, used, seed=0, steps=25)
    a = simulate(sc, used, seed=1, steps=25)
    b = simulate(sc, load_planner(name, sc, backend=backend), seed=1, steps=25)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.k, b.k)
    assert a.total_cost == b.total_cost


@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
@pytest.mark.parametrize("scale", [1e-8, 1e-3, 1.0, 1e4])
def test_condensed_data_equals_dense_form(paper, objective, scale):
    """The per-step condensed H and f (LAPACK fast path, Woodbury term) against the dense
    form built with explicit inverses, over random beliefs of several scales."""
    rng = np.random.default_rng(7)
    planner = make(paper, horizon=6, objective=objective)
    cq = planner.control.exact.cq
    for step in (0, 3, 17):
        b = random_belief(rng, paper, step)
        W = scale * np.array(b.cov)
        H_ref, f_ref, _, _ = dense_qp(paper, b.mean, W, step, 6, objective)
        data = cq.fill(b.mean, W, planner.control.desired.window(step), np.zeros(2))
        np.testing.assert_allclose(data.H, H_ref, rtol=1e-9, atol=1e-9 * np.abs(H_ref).max())
        np.testing.assert_allclose(data.f, f_ref, rtol=1e-9, atol=1e-9 * np.abs(f_ref).max())
        assert np.array_equal(data.H, data.H.T)
        u_ref = np.linalg.solve(H_ref, -f_ref)
        u = planner.control.exact.solve(
            b.mean, W, planner.control.desired.window(step), np.zeros(2)
        ).u.ravel()
        np.testing.assert_allclose(u, u_ref, rtol=1e-8, atol=1e-10 * np.abs(u_ref).max())


def test_condensed_rows_are_the_constraints(paper):
    """A U <= b of the condensed QP equals the constraints written on u, du, the planned
    mean mu and mu - x_des row by row (values and limits), for random U and beliefs."""
    rng = np.random.default_rng(3)
    N = 5
    planner = make(
        paper, horizon=N, a_max=20.0, alpha_max=1.0, da_max=10.0, dalpha_max=0.5,
        rho_min=10.0, v_rho_max=25.0, rho_corridor=3.0,
    )  # fmt: skip
    cq = planner.control.exact.cq
    assert {k[0] for k in cq._kind} == {"u", "du", "x", "dx"}
    for step in (0, 9):
        b = random_belief(rng, paper, step)
        xd = planner.control.desired.window(step)
        u_prev = rng.normal(0, 1, 2)
        data = cq.fill(b.mean, b.cov, xd, u_prev)
        U = rng.normal(0, 5, (N, 2))
        mu = cq.Phi @ b.mean + cq.G @ U.ravel()
        mu = mu.reshape(N, 4)
        want = []
        for on, t, c, sgn in cq._kind:
            if on == "u":
                z = U[t]
            elif on == "du":
                z = U[t] - (U[t - 1] if t else u_prev)
            elif on == "x":
                z = mu[t]
            else:
                z = mu[t] - xd[t]
            want.append(sgn * (c @ z))
        want = np.array(want) - cq._b0  # value - limit (<= 0 when the row holds)
        got = data.A @ U.ravel() - data.b
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-10)


def test_kkt_certified_decides_as_kkt_residual(paper):
    """The short-cut decision equals ``kkt_residual <= tol`` for residuals around the
    tolerance, large and small scales, and non-finite points."""
    from scc_opt.planning.control.condensed import kkt_certified, kkt_residual

    rng = np.random.default_rng(5)
    planner = make(paper, horizon=4)
    cq = planner.control.exact.cq
    b = random_belief(rng, paper, 2)
    data = cq.fill(b.mean, b.cov, planner.control.desired.window(2), np.zeros(2))
    u0 = np.linalg.solve(data.H, -data.f)
    decided = set()
    for _ in range(400):
        scale = 10 ** rng.uniform(-14, -5)
        U = u0 + scale * rng.standard_normal(u0.size)
        if rng.uniform() < 0.3:
            U = U * 10 ** rng.uniform(2, 8)  # large |H U|: the denominator matters
        want = kkt_residual(data, U) <= 1e-9
        assert kkt_certified(data, U, tol=1e-9) == want
        assert kkt_certified(data, U, Hu=data.H @ U, tol=1e-9) == want
        decided.add(want)
    assert decided == {True, False}
    for bad in (np.nan, np.inf):
        U = u0.copy()
        U[0] = bad
        with np.errstate(all="ignore"):  # as in the control loop
            assert not kkt_certified(data, U) and not kkt_residual(data, U) <= 1e-9


@pytest.mark.parametrize("scale", [1e-12, 1e-3, 1.0, 1e6])
def test_unconstrained_woodbury_step_equals_the_dense_form(paper, scale):
    """The unconstrained efe step that never forms H: u, the residual it certifies with, the
    objective and the planned mean against the dense form in plain numpy. Each W is seen
    three times with different means: the first by Woodbury on H0, the later ones by the
    maps cached for that W."""
    rng = np.random.default_rng(11)
    N = 8
    planner = make(paper, horizon=N)
    cq = planner.control.exact.cq
    for step in (0, 5, 40):
        b = random_belief(rng, paper, step)
        W = scale * np.array(b.cov)
        xd = planner.control.desired.window(step)
        for rep in range(3):
            m = b.mean + (rep > 0) * rng.normal(0, 5, 4)
            H, f, Phi, G = dense_qp(paper, m, W, step, N)
            u_ref = np.linalg.solve(H, -f)
            u, res, obj, mean = cq.free_solution(m, W, xd)
            assert (cq._free_maps is not None) == (rep > 0)  # which path ran
            np.testing.assert_allclose(u, u_ref, rtol=1e-8, atol=1e-10 * np.abs(u_ref).max())
            np.testing.assert_allclose(res, np.linalg.norm(H @ u + f), atol=1e-9 * np.abs(f).max())
            assert res <= 1e-9 * max(1.0, np.abs(f).max())
            # objective 1/2 u'Hu + f'u + 1/2 r' Sigma^-1 r, Sigma = C0 + Phi W Phi'
            r = Phi @ m - paper.desired(np.arange(step + 1, step + N + 1)).ravel()
            Sigma = np.linalg.inv(cq.C0i) + Phi @ W @ Phi.T
            const = 0.5 * r @ np.linalg.solve(Sigma, r)
            obj_ref = 0.5 * u_ref @ H @ u_ref + f @ u_ref + const
            np.testing.assert_allclose(obj, obj_ref, rtol=1e-8, atol=1e-9 * abs(const))
            mu = Phi @ m + G @ u_ref
            np.testing.assert_allclose(mean.ravel(), mu, rtol=1e-9, atol=1e-9 * np.abs(mu).max())


@pytest.mark.parametrize("cond", [1e4, 1e8, 1e12])
def test_unconstrained_step_certifies_itself_on_ill_conditioned_covariances(paper, cond):
    """Covariances with a condition number up to 1e12 (and a near-rank-one one): the step's
    own residual certifies (<= 1e-9, as the control loop asks) on the first sighting of W
    and on the maps cached for it, and u equals the dense solve."""
    rng = np.random.default_rng(int(np.log10(cond)))
    N = 10
    planner = make(paper, horizon=N)
    cq = planner.control.backend.cq
    Ws = []
    for _ in range(8):
        V = np.linalg.qr(rng.standard_normal((4, 4)))[0]
        ev = 10 ** rng.uniform(-2, 6, 4)
        ev[0] = ev.max() / cond
        Ws.append(V @ np.diag(ev) @ V.T)
    Ws.append(1e16 * np.ones((4, 4)) + 1e4 * np.diag([0.0, 1.0, 1.0, 1.0]))
    for step, W in enumerate(Ws):
        W = 0.5 * (W + W.T)
        m = np.array(paper.x0) + rng.normal(0, 3, 4)
        xd = planner.control.desired.window(step)
        if step < 8:  # the dense form inverts Phi W Phi' + C_0: exact enough up to here
            H, f, _, _ = dense_qp(paper, m, W, step, N)
        else:  # entries of 1e16: the condensed data (another factorisation) instead
            d = cq.fill(m, W, xd, np.zeros(2))
            H, f = d.H, d.f
        u_ref = np.linalg.solve(H, -f)
        for _ in range(2):  # Woodbury, then the cached maps
            u, res, _, _ = cq.free_solution(m, W, xd)
            assert res <= 1e-9, (step, res)
            np.testing.assert_allclose(u, u_ref, rtol=1e-8, atol=1e-9 * np.abs(u_ref).max())


def test_unconstrained_ce_step_equals_the_dense_form(paper):
    """The ce step (maps built once with the QP, no W): u, residual, objective and planned
    mean against the dense form in plain numpy, over beliefs at W scales 1e-9 to 1e3."""
    rng = np.random.default_rng(12)
    N = 7
    planner = make(paper, horizon=N, objective="certainty_equivalent")
    cq = planner.control.backend.cq
    for step in (0, 9, 33):
        b = random_belief(rng, paper, step)
        W = 10 ** rng.uniform(-9, 3) * np.array(b.cov)
        H, f, Phi, G = dense_qp(paper, b.mean, W, step, N, objective="ce")
        u_ref = np.linalg.solve(H, -f)
        u, res, obj, mean = cq.free_solution(b.mean, W, planner.control.desired.window(step))
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-11 * np.abs(u_ref).max())
        assert res <= 1e-9 * max(1.0, np.abs(f).max())
        r = Phi @ b.mean - paper.desired(np.arange(step + 1, step + N + 1)).ravel()
        Qbig = np.kron(np.eye(N), paper.goal.Q_goal)
        obj_ref = 0.5 * u_ref @ H @ u_ref + f @ u_ref + 0.5 * r @ Qbig @ r
        np.testing.assert_allclose(obj, obj_ref, rtol=1e-9)
        mu = Phi @ b.mean + G @ u_ref
        np.testing.assert_allclose(mean.ravel(), mu, rtol=1e-9, atol=1e-9 * np.abs(mu).max())


@pytest.mark.parametrize("objective", ["efe", "certainty_equivalent"])
def test_the_unconstrained_backend_step_fills_every_solution_field(paper, objective):
    """The backend's unconstrained step builds its QPSolution positionally: every field
    holds what its name says (the order of the dataclass cannot drift unseen)."""
    planner = make(paper, horizon=5, objective=objective)
    be = planner.control.backend
    b = Belief(np.array(paper.x0), np.array(paper.W0))
    xd = planner.control.desired.window(0)
    sol = be.solve(b.mean, b.cov, xd, np.zeros(2))
    fs = be.cq.free_solution(b.mean, b.cov, xd)
    assert sol.u.shape == (5, 2) and sol.mean.shape == (5, 4) and sol.status == "optimal"
    np.testing.assert_allclose(sol.u.ravel(), fs.u, rtol=1e-12)
    np.testing.assert_allclose(sol.mean, fs.mean, rtol=1e-12)
    assert sol.objective == pytest.approx(fs.objective, rel=1e-12)
    assert sol.solve_time_s > 0 and sol.iterations == 0 and sol.update_time_s == 0.0
    assert np.isnan(sol.reported_time_s) and sol.violation == 0.0 and sol.k is None
    assert sol.duals.shape == (0,) and be.last_residual == pytest.approx(fs.residual, abs=1e-12)


def test_the_cached_maps_belong_to_the_last_w_alone(paper):
    """A new W (even one bit away) drops the maps; reset forgets them; a run from reset is
    bit for bit the same whatever ran before it."""
    planner = make(paper, horizon=6)
    cq = planner.control.backend.cq
    b = Belief(np.array(paper.x0), np.array(paper.W0))
    xd = planner.control.desired.window(0)
    W = np.array(paper.W0)
    cq.free_solution(b.mean, W, xd)
    cq.free_solution(b.mean, W, xd)
    assert cq._free_maps is not None
    W2 = W.copy()
    W2[0, 0] = np.nextafter(W2[0, 0], np.inf)
    u2 = cq.free_solution(b.mean, W2, xd).u
    assert cq._free_maps is None
    H, f, _, _ = dense_qp(paper, b.mean, W2, 0, 6)
    u_ref = np.linalg.solve(H, -f)
    np.testing.assert_allclose(u2, u_ref, rtol=1e-9, atol=1e-12 * np.abs(u_ref).max())
    cq.free_solution(b.mean, W2, xd)
    bad = np.diag([1.0, -0.5, 1.0, 1.0])  # not PD: refused on every sighting alike
    for _ in range(2):
        with pytest.raises(np.linalg.LinAlgError):
            cq.free_solution(b.mean, bad, xd)
    planner.reset()
    assert cq._free_maps is None and cq._free_key is None
    first = simulate(paper, planner, seed=3, steps=40)
    again = simulate(paper, planner, seed=3, steps=40)
    np.testing.assert_array_equal(first.u, again.u)
    np.testing.assert_array_equal(first.means, again.means)


def test_a_failed_fast_certificate_falls_back_to_the_formed_qp(paper, monkeypatch):
    """When the fast step's residual does not certify, the loop checks the formed QP: the
    plan is still optimal (the point is) and equals the dense solution."""
    planner = make(paper, horizon=6)
    backend = planner.control.backend
    real = backend.cq.free_solution

    def bad_residual(m, W, xd):
        return real(m, W, xd)._replace(residual=float("nan"))

    monkeypatch.setattr(backend.cq, "free_solution", bad_residual)
    b = Belief(np.array(paper.x0), np.array(paper.W0))
    plan = planner.plan(b, 0)
    assert plan.status == "optimal"
    ref = dense_solution(paper, b.mean, np.array(b.cov), 0, 6)
    np.testing.assert_allclose(plan.u_sequence, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
