"""The ``joint`` planner: trajectory and schedule planned together by SCP (design.md, "Joint
planning (SCP)")."""

import dataclasses
import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from scc_opt import Belief, load_planner, load_scenario
from scc_opt.core.errors import ConfigError
from scc_opt.planning.efe import EFEOptions, EFEPlanner
from scc_opt.planning.joint import JointOptions, JointPlanner
from scc_opt.simulation.single import simulate

from .conftest import random_belief


def _gammas(sc, N):
    """LQG weights by the backward Riccati recursion, plain numpy (terminal weight Q_goal)."""
    d, g = sc.dynamics, sc.goal
    A, B, Qg, Rg = (np.array(v) for v in (d.A, d.B, g.Q_goal, g.R_goal))
    S, out = Qg.copy(), [None] * N
    for t in range(N - 1, -1, -1):
        H = Rg + B.T @ S @ B
        L = np.linalg.solve(H, B.T @ S @ A)
        out[t] = L.T @ H @ L
        S = Qg + A.T @ S @ (A - B @ L)
    return out


def joint_cost(sc, m, W, xd, Ub, k, gam):
    """The joint objective, batched over ``Ub`` (M, 2N), plain numpy: sum_tau J_c(mu, u) +
    tr(Gamma_tau P_tau) + J_s(k_tau, mu_tau), P from the Kalman recursion with R(k, mu)."""
    d, g, sens = sc.dynamics, sc.goal, sc.sensing
    A, B, Q = np.array(d.A), np.array(d.B), np.array(d.Q)
    Ub = np.atleast_2d(Ub)
    M, N = Ub.shape[0], len(k)
    U = Ub.reshape(M, N, 2)
    mu, P, F = np.repeat(m[None], M, 0), np.repeat(W[None], M, 0), np.zeros(M)
    for t in range(N):
        mu = mu @ A.T + U[:, t] @ B.T
        e = mu - xd[t]
        F += np.einsum("mi,ij,mj->m", e, g.Q_goal, e)
        F += np.einsum("mi,ij,mj->m", U[:, t], g.R_goal, U[:, t])
        Mm = A @ P @ A.T + Q
        r1 = 1.0 / (sens.info_coeff(mu) * k[t] ** 2)  # sigma_r^2(k, mu)
        r2 = sens.aoa_variance(mu)
        s11, s22, s12 = Mm[:, 0, 0] + r1, Mm[:, 1, 1] + r2, Mm[:, 0, 1]
        det = s11 * s22 - s12 * s12
        Si = (
            np.stack([np.stack([s22, -s12], -1), np.stack([-s12, s11], -1)], -2)
            / det[:, None, None]
        )
        MC = Mm[:, :, :2]
        P = Mm - MC @ Si @ MC.transpose(0, 2, 1)
        F += np.einsum("ij,mji->m", gam[t], P)
        F += g.alpha * k[t] ** 2 + g.beta * np.log(r1 * r2)
    return F


def brute_force(sc, m, W, xd, N, rng, starts=20):
    """Every k schedule in 1..K, each with a 20-start BFGS over U (preconditioned by the
    certainty-equivalent Hessian, built here from the prediction maps)."""
    A, B, g = np.array(sc.dynamics.A), np.array(sc.dynamics.B), sc.goal
    G = np.zeros((4 * N, 2 * N))
    for t in range(N):
        for j in range(t + 1):
            G[4 * t : 4 * t + 4, 2 * j : 2 * j + 2] = np.linalg.matrix_power(A, t - j) @ B
    free = np.concatenate([np.linalg.matrix_power(A, t + 1) @ m for t in range(N)])
    Qb, Rb = np.kron(np.eye(N), g.Q_goal), np.kron(np.eye(N), g.R_goal)
    H = 2 * (G.T @ Qb @ G + Rb)
    u_ce = np.linalg.solve(H, -2 * G.T @ Qb @ (free - xd.ravel()))
    T = np.linalg.inv(np.linalg.cholesky(H).T)  # U = u_ce + T z
    gam, n, h = _gammas(sc, N), 2 * N, 1e-6
    best = (np.inf, None, None)
    for ks in itertools.product(range(1, sc.sensing.K + 1), repeat=N):
        k = np.array(ks)

        def fun(z, k=k):
            Z = np.vstack([z, z + h * np.eye(n), z - h * np.eye(n)])
            F = joint_cost(sc, m, W, xd, u_ce + Z @ T.T, k, gam)
            return F[0], (F[1 : 1 + n] - F[1 + n :]) / (2 * h)

        for _ in range(starts):
            r = minimize(fun, rng.normal(0.0, 10.0, n), jac=True, method="BFGS")
            if r.fun < best[0]:
                best = (float(r.fun), u_ce + T @ r.x, k)
    return best


def _varying(**kw):
    base = dict(channel="path-loss", path_loss_exponent=4, rho_offset=30.0)
    return load_scenario("paper", **{**base, **kw})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_at_n2_k8(seed):
    """Within 1e-4 relative of the best of 64 schedules x 20 BFGS starts over U (measured:
    1e-13); the channel-blind coupled plan (CE control + coupled k) is measurably worse."""
    sc = _varying(K=8, bandwidth_hz=2e6, alpha=0.02, Q_goal=[0.1, 1, 0.1, 0.1], R_goal=[1e-3] * 2)
    N, step = 2, 5 + seed
    rng = np.random.default_rng(seed)
    m = sc.desired(step) + rng.normal(0, [3.0, 0.1, 1.0, 0.05])
    W = np.diag(rng.uniform(0.05, 2.0, 4))
    planner = JointPlanner(sc, JointOptions(horizon=N, scp_tol=1e-12, scp_max_iter=100))
    plan = planner.plan(Belief(m, W), step)
    xd = sc.desired(np.arange(step + 1, step + N + 1))
    F = joint_cost(sc, m, W, xd, plan.u_sequence.ravel(), plan.k_sequence, _gammas(sc, N))[0]
    np.testing.assert_allclose(plan.objective, F, rtol=1e-10)
    best, _, k_best = brute_force(sc, m, W, xd, N, rng)
    assert abs(F - best) <= 1e-4 * abs(best)
    assert F <= best + 1e-9 * abs(best)  # not worse than the search, to its accuracy
    blind = EFEPlanner(
        sc, EFEOptions(horizon=N, objective="certainty_equivalent", sensing="coupled")
    ).plan(Belief(m, W), step)
    F_blind = joint_cost(sc, m, W, xd, blind.u_sequence.ravel(), blind.k_sequence, _gammas(sc, N))
    assert F_blind[0] - best > 1e-6 * abs(best)


@pytest.mark.parametrize("n", [2, 4])
def test_objective_never_increases(n):
    """From the default start and from a poor one (U = 0, k = k_min): the exact objective
    recorded at every iteration never increases, it equals an independent evaluation, and
    both starts reach the same plan."""
    sc = _varying(path_loss_exponent=n)
    N = 10
    planner = JointPlanner(sc, JointOptions(horizon=N, scp_tol=1e-10, scp_max_iter=30))
    gam = _gammas(sc, N)
    rng = np.random.default_rng(n)
    for step in (3, 17):
        b = random_belief(rng, sc, step)
        plan = planner.plan(b, step)
        hist = np.array(plan.info["scp_objective"])
        assert plan.status == "optimal" and len(hist) == plan.info["scp_iterations"] + 1
        assert np.all(np.isfinite(hist)) and np.all(np.diff(hist) <= 0)
        xd = sc.desired(np.arange(step + 1, step + N + 1))
        data = planner.cq.fill(b.mean, b.cov, xd, np.zeros(2))
        r = planner.scp(b.mean, b.cov, data, np.zeros((N, 2)), np.ones(N, dtype=int))
        h = np.array(r.history)
        assert np.all(np.diff(h) <= 0) and h[-1] < h[0] - 1.0 and r.iterations == len(h) - 1
        ref = joint_cost(sc, b.mean, b.cov, xd, r.U.ravel(), r.k, gam)[0]
        np.testing.assert_allclose(r.objective, ref, rtol=1e-10)
        assert r.k.min() >= 1 and r.k.max() <= sc.sensing.K
        # both starts end at the same plan (measured: objectives equal to 1e-14)
        np.testing.assert_allclose(r.objective, plan.objective, rtol=1e-9)
        np.testing.assert_array_equal(r.k, plan.k_sequence)
        np.testing.assert_allclose(r.U, plan.u_sequence, rtol=0, atol=1e-5)


def test_linear_term_is_the_gradient_of_the_sensing_part():
    """c = d/dU of f(s, a(mu(U))) against central differences of the plain-numpy objective
    minus its control part."""
    sc = _varying()
    N = 6
    planner = JointPlanner(sc, JointOptions(horizon=N))
    rng = np.random.default_rng(5)
    b = random_belief(rng, sc, 4)
    xd = sc.desired(np.arange(5, 5 + N))
    U = rng.normal(0, [2.0, 0.05], (N, 2))
    k = rng.integers(1, 65, N)
    c = planner.linear_term(b.mean, b.cov, U, k)
    gam = _gammas(sc, N)
    data = planner.cq.fill(b.mean, b.cov, xd, np.zeros(2))

    def sens_part(u):
        return joint_cost(sc, b.mean, b.cov, xd, u, k, gam)[0] - 2 * planner.cq.objective(data, u)

    h = 1e-4
    fd = np.array([(sens_part(U.ravel() + h * e) - sens_part(U.ravel() - h * e)) / (2 * h)
                   for e in np.eye(2 * N)])  # fmt: skip
    np.testing.assert_allclose(c, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    assert np.abs(c).max() > 0


def test_constant_channel_is_the_coupled_planner(paper):
    """With a fixed channel a(mu) is constant: the plan is CE control + the coupled schedule."""
    joint = JointPlanner(paper, JointOptions(horizon=10))
    coupled = EFEPlanner(
        paper, EFEOptions(horizon=10, objective="certainty_equivalent", sensing="coupled")
    )
    rng = np.random.default_rng(8)
    for step in (2, 30):
        b = random_belief(rng, paper, step)
        p, q = joint.plan(b, step), coupled.plan(b, step)
        np.testing.assert_allclose(p.u_sequence, q.u_sequence, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(p.k_sequence, q.k_sequence)


def test_shipped_joint_planner_runs_closed_loop():
    sc = _varying(path_loss_exponent=2)
    planner = load_planner("joint-n10", sc)
    run = simulate(sc, planner, seed=0, steps=8)
    assert np.all(np.isfinite(run.control_costs))
    assert set(run.statuses) == {"optimal"}


def test_failures_return_the_start(monkeypatch):
    sc = _varying()
    planner = JointPlanner(sc, JointOptions(horizon=5))
    b = random_belief(np.random.default_rng(1), sc, 3)
    start = EFEPlanner(sc, EFEOptions(horizon=5, objective="risk-ambiguity", sensing="coupled"))
    ref = start.plan(b, 3)

    def broken(*args, **kw):
        raise FloatingPointError("overflow")

    monkeypatch.setattr(planner, "exact_objective", broken)
    plan = planner.plan(b, 3)
    assert plan.info["scp_status"] == "fallback:FloatingPointError"
    np.testing.assert_array_equal(plan.u_sequence, ref.u_sequence)
    np.testing.assert_array_equal(plan.k_sequence, ref.k_sequence)
    monkeypatch.undo()
    # a sensing block that returns an out-of-range schedule is never accepted
    planner = JointPlanner(sc, JointOptions(horizon=5, k_max=40))
    decide = planner.rule.decide
    calls = []

    def bad_decide(W, mean=None):
        calls.append(1)
        dec = decide(W, mean)
        if len(calls) > 1:
            object.__setattr__(dec, "k", np.full(5, 99))
        return dec

    monkeypatch.setattr(planner.rule, "decide", bad_decide)
    plan = planner.plan(b, 3)
    assert plan.k_sequence.max() <= 40 and np.all(np.isfinite(plan.u_sequence))


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"objective": "efe"}, "objective"),
        ({"sensing": "coupled"}, "sensing"),
        ({"channel_aware": False}, "channel_aware"),
        ({"scp_max_iter": -1}, "scp_max_iter"),
        ({"scp_tol": -1.0}, "scp_tol"),
        ({"trust_region": 0.0}, "trust_region"),
    ],
)
def test_option_validation(kw, field):
    with pytest.raises(ConfigError) as exc:
        JointOptions(**kw)
    assert exc.value.field == field


def test_refusals():
    with pytest.raises(ConfigError, match="type = 'joint'"):
        EFEOptions(sensing="joint")
    sc = load_scenario("paper", channel="path-loss", aoa_scales_with_snr=True)
    with pytest.raises(ConfigError) as exc:
        JointPlanner(sc, JointOptions())
    assert exc.value.field == "aoa_scales_with_snr"


def test_constraints_hold_through_the_iterations():
    """Input box and rate limits enter every control block: the plan keeps them."""
    sc = _varying(path_loss_exponent=4)
    opts = JointOptions(horizon=10, a_max=1.0, alpha_max=0.05, da_max=0.5, scp_tol=1e-10)
    planner = JointPlanner(sc, opts)
    b = Belief(sc.desired(0) + np.array([6.0, 0.05, 1.0, 0.0]), np.eye(4) * 0.2)
    u_prev = np.zeros(2)
    for step in range(3):
        plan = planner.plan(b, step)
        U = plan.u_sequence
        assert plan.status == "optimal"
        assert np.abs(U[:, 0]).max() <= 1.0 + 1e-9 and np.abs(U[:, 1]).max() <= 0.05 + 1e-9
        dU = np.diff(np.vstack([u_prev, U]), axis=0)[:, 0]
        assert np.abs(dU).max() <= 0.5 + 1e-9
        assert np.all(np.diff(plan.info["scp_objective"]) <= 0)
        u_prev = U[0]
        b = Belief(sc.dynamics.A @ b.mean + sc.dynamics.B @ U[0], b.cov)


# corridors the unconstrained plan leaves by a margin (Newton's moves less: 0.2 rad there)
@pytest.mark.parametrize(
    ("c", "model"), [(0.05, "linear"), (0.2, "linear"), (0.05, "newton"), (0.1, "newton")]
)
def test_azimuth_corridor_holds_where_the_ambiguity_would_leave_it(c, model):
    """On ckm-zones at the blockage's edge the linearised ambiguity moves the planned azimuth
    by radians; with psi_corridor the joint plan keeps |psi(mu_tau) - psi_des(tau)| <= c at
    every tau (measured from the unshifted x_des), its objective still monotone, with the
    linear and the Newton control model."""
    sc = load_scenario("ckm-zones")
    step = 150
    b = Belief(sc.desired(step), np.eye(4) * 1e-3)
    opts = {"horizon": 10, "scp_max_iter": 8, "scp_model": model}
    free = JointPlanner(sc, JointOptions(**opts)).plan(b, step)
    planner = JointPlanner(sc, JointOptions(**opts, psi_corridor=c))
    xd = planner.control.desired.window(step)
    assert np.abs(free.info["planned_mean"][:, 1] - xd[:, 1]).max() > 1.25 * c
    plan = planner.plan(b, step)
    assert plan.status == "optimal"
    gap = np.abs(plan.info["planned_mean"][:, 1] - xd[:, 1])
    assert gap.max() <= c + 1e-8
    assert np.all(np.diff(plan.info["scp_objective"]) <= 0)
    assert np.all(np.isfinite(plan.u_sequence)) and 1 <= plan.k_next <= 64


def test_newton_corridor_holds_in_the_closed_loop():
    """joint-n10-corridor (the Newton SCP) on ckm-zones at alpha = 1e-2, seed 0: every plan
    keeps the planned azimuth within psi_corridor to 1e-9 (with the Newton QP's eigenvalues
    clipped at 1e-10 of the largest and DAQP's default primal tolerance, steps 13-23
    exceeded it by up to 1.7e-6)."""
    sc = load_scenario("ckm-zones", alpha=1e-2)
    planner = load_planner("joint-n10-corridor", sc)
    c = planner.options.control_options().psi_corridor
    excess = []
    plan = planner.plan

    def recording(belief, step):
        p = plan(belief, step)
        xd = planner.control.desired.window(step)
        excess.append(np.abs(p.info["planned_mean"][:, 1] - xd[:, 1]).max() - c)
        return p

    planner.plan = recording
    simulate(sc, planner, seed=0, steps=25)
    assert len(excess) == 25 and max(excess) <= 1e-9


# -- second-order control blocks (design.md, "Joint planning (SCP)") ---------------------------


def _curvature_point():
    sc = load_scenario("ckm-zones")
    step = 150  # the blockage's edge: the channel's curvature is large
    planner = JointPlanner(sc, JointOptions(horizon=10, scp_max_iter=0))
    b = Belief(sc.desired(step) + np.array([0.4, 0.01, 0.1, 0.0]), np.eye(4) * 0.05)
    plan = planner.plan(b, step)
    xd = planner.control.desired.window(step)
    return sc, planner, b, xd, plan.u_sequence, np.asarray(plan.k_sequence)


def test_gauss_newton_curvature_against_differences():
    """M_GN = B' H_s B, with H_s and B = diag(s/a) da/dU by central differences (the
    objective's gradient in s, the channel along the planned means), not the planner's."""
    sc, p, b, xd, U, k = _curvature_point()
    m, W = b.mean, b.cov
    s = k.astype(float) ** 2
    mu, a = p._channel(m, U)
    model = p.program.objective_model.with_channel(a).with_epistemic(None)
    n, h = s.size, 1e-4
    Hs = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h * s[j]
        gp = model.fg(W, (s + e)[None, :])[1][0]
        gm = model.fg(W, (s - e)[None, :])[1][0]
        Hs[:, j] = (gp - gm) / (2 * e[j])
    Hs = 0.5 * (Hs + Hs.T)
    u0, hu = U.ravel(), 1e-5
    Ja = np.zeros((n, u0.size))
    for j in range(u0.size):
        e = np.zeros(u0.size)
        e[j] = hu
        ap = p._channel(m, (u0 + e).reshape(U.shape))[1]
        am = p._channel(m, (u0 - e).reshape(U.shape))[1]
        Ja[:, j] = (ap - am) / (2 * hu)
    B = (s / a)[:, None] * Ja
    want = B.T @ Hs @ B
    got = p.curvature(m, W, U, k)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())
    assert np.linalg.eigvalsh(got).min() >= -1e-9 * np.abs(want).max()  # PSD


def test_newton_model_is_the_hessian_of_the_exact_objective():
    """2 H_ce + second_order(U) equals the Hessian of the plain-numpy joint objective in U
    (k fixed) by second differences; the newton model is its PSD projection."""
    sc, p, b, xd, U, k = _curvature_point()
    m, W = b.mean, b.cov
    gam = _gammas(sc, len(k))
    u0, n, h = U.ravel(), U.size, 1e-3
    E = h * np.eye(n)
    Z = np.array(
        [[u0 + E[i] + E[j], u0 + E[i] - E[j], u0 - E[i] + E[j], u0 - E[i] - E[j]]
         for i in range(n) for j in range(n)]
    ).reshape(-1, n)  # fmt: skip
    F = joint_cost(sc, m, W, xd, Z, k, gam).reshape(n, n, 4)
    H_fd = (F[..., 0] - F[..., 1] - F[..., 2] + F[..., 3]) / (4 * h * h)
    H_fd = 0.5 * (H_fd + H_fd.T)
    data = p.cq.fill(m, W, xd, np.zeros(2))
    H2 = 2.0 * data.H
    full = H2 + p.second_order(m, W, U, k)
    scale = np.abs(H_fd).max()
    np.testing.assert_allclose(full, H_fd, rtol=0, atol=2e-4 * scale)
    Mc = p.newton_curvature(m, W, U, k, H2)
    w = np.linalg.eigvalsh(H2 + Mc)
    assert w.min() > 0  # the QP stays convex
    assert w[-1] / w[0] <= 1e8 * (1 + 1e-6)  # and conditioned for DAQP
    w_full, V = np.linalg.eigh(full)
    assert w_full[0] < 1e-8 * w_full[-1]  # the floor is active at this point
    np.testing.assert_allclose(H2 + Mc, (V * np.maximum(w_full, 1e-8 * w_full[-1])) @ V.T,
                               rtol=0, atol=1e-9 * scale)  # fmt: skip


@pytest.mark.parametrize("model", ["gauss-newton", "newton"])
@pytest.mark.parametrize("warm", [False, True])
def test_second_order_scp_is_monotone_and_at_least_as_good(model, warm):
    """On ckm-zones near the blockage, 40 iterations: the objective never increases, and the
    second-order SCP ends at least as low as the linear one (capped at 8, as shipped)."""
    sc = load_scenario("ckm-zones")
    lin = JointPlanner(sc, JointOptions(horizon=10, scp_max_iter=8))
    p = JointPlanner(
        sc, JointOptions(horizon=10, scp_max_iter=40, scp_model=model, scp_warm_start=warm)
    )
    b = Belief(sc.desired(0), np.eye(4) * 1e-2)
    for step in (148, 149, 150):  # consecutive plans: the warm start has a previous plan
        b = Belief(sc.desired(step) + np.array([0.3, 0.01, 0.0, 0.0]), np.eye(4) * 1e-2)
        ref, plan = lin.plan(b, step), p.plan(b, step)
        hist = np.array(plan.info["scp_objective"])
        assert np.all(np.diff(hist) <= 0)
        assert plan.objective <= ref.objective + 1e-9 * abs(ref.objective)
        assert np.all(np.isfinite(plan.u_sequence)) and plan.status == "optimal"
        assert 1 <= plan.k_sequence.min() and plan.k_sequence.max() <= 64
    if warm:
        assert plan.info["scp_start"] in ("shifted", "coupled")
    if model == "newton":
        assert plan.info["scp_status"] == "converged"


def test_warm_start_forgets_the_previous_plan_on_reset():
    sc = load_scenario("ckm-zones")
    opts = JointOptions(horizon=10, scp_max_iter=20, scp_model="newton")
    fresh = JointPlanner(sc, dataclasses.replace(opts, scp_warm_start=True))
    warm = JointPlanner(sc, dataclasses.replace(opts, scp_warm_start=True))
    b = Belief(sc.desired(150), np.eye(4) * 1e-2)
    warm.plan(Belief(sc.desired(149), np.eye(4) * 1e-2), 149)
    warm.reset()
    a, c = warm.plan(b, 150), fresh.plan(b, 150)
    assert a.info["scp_start"] == "coupled"  # nothing to shift after a reset
    np.testing.assert_array_equal(a.u_sequence, c.u_sequence)  # the same arithmetic
    assert a.objective == c.objective


@pytest.mark.parametrize(
    "kw,field", [({"scp_model": "quasi"}, "scp_model"), ({"scp_warm_start": 1}, "scp_warm_start")]
)
def test_second_order_option_validation(kw, field):
    with pytest.raises(ConfigError) as exc:
        JointOptions(**kw)
    assert exc.value.field == field
