"""Tests of the coupled N-step sensing program (design.md, "Coupled sensing").

Reference quantities (Kalman covariances, LQR weights, brute-force optima) are computed here
independently of the module: covariance form of the Kalman update with the Joseph form, and
the sensing cost from ``Scenario.sensing_cost``.
"""

import itertools
import warnings

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from scc_opt import ConfigError, Scenario, load_planner, load_scenario
from scc_opt.planning.sensing import CoupledSensing, SensingResult

ALPHAS = (1e-3, 1e-2, 1e-1, 1.0)


def exact_sensing(sc, N, **kw):
    """The exact program with a time limit that never binds: an outcome must not depend on
    the machine's speed (Clarabel 0.9 takes 10-40 s now and then under load)."""
    return CoupledSensing(sc, N, integer="exact", time_limit_s=600, **kw)


# ----------------------------------------------------------------------------- references
def spd(rng, lo=1e-3, hi=1.0):
    """Random SPD 4x4 with eigenvalues log-uniform in [lo, hi]."""
    Qm, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    M = Qm @ np.diag(np.exp(rng.uniform(np.log(lo), np.log(hi), 4))) @ Qm.T
    return 0.5 * (M + M.T)


def ref_gammas(sc, N, Qs=None, Rs=None, Qf=None):
    """Gamma_1..Gamma_N from a plain backward LQR recursion."""
    A, B = np.array(sc.dynamics.A), np.array(sc.dynamics.B)
    Qs = np.array(sc.goal.Q_goal) if Qs is None else Qs
    Rs = np.array(sc.goal.R_goal) if Rs is None else Rs
    S = Qs.copy() if Qf is None else Qf
    out = []
    for _ in range(N):
        H = Rs + B.T @ S @ B
        L = np.linalg.solve(H, B.T @ S @ A)
        out.append(L.T @ H @ L)
        S = Qs + A.T @ S @ A - A.T @ S @ B @ L
    return np.array(out[::-1])


def ref_covariances(sc, W, ks):
    """Kalman posterior covariances for integer/real schedule ``ks`` (Joseph form)."""
    A, C, Q = np.array(sc.dynamics.A), np.array(sc.dynamics.C), np.array(sc.dynamics.Q)
    P, out = np.array(W), []
    for k in ks:
        R = sc.sensing.R(k)
        M = A @ P @ A.T + Q
        Kg = M @ C.T @ np.linalg.inv(C @ M @ C.T + R)
        IKC = np.eye(4) - Kg @ C
        P = IKC @ M @ IKC.T + Kg @ R @ Kg.T
        out.append(P)
    return np.array(out)


def ref_cost(sc, W, ks, gammas):
    Ps = ref_covariances(sc, W, ks)
    return float(sum(np.trace(G @ P) for G, P in zip(gammas, Ps, strict=True))) + float(
        np.sum(sc.sensing_cost(np.asarray(ks, float)))
    )


def brute_force(sc, W, N, budget=None):
    gammas = ref_gammas(sc, N)
    best, best_k = np.inf, None
    for ks in itertools.product(range(1, sc.sensing.K + 1), repeat=N):
        if budget is not None and sum(ks) > budget:
            continue
        c = ref_cost(sc, W, ks, gammas)
        if c < best:
            best, best_k = c, np.array(ks)
    return best_k, best


# ----------------------------------------------------------------------------- structure
def test_problem_is_dpp():
    sc = Scenario.paper()
    assert exact_sensing(sc, 4).problem.is_dpp()
    assert exact_sensing(sc, 3, budget=90, relaxation="clarabel").problem.is_dpp()


def test_sensing_cost_constant_matches_scenario():
    sc = load_scenario("paper", alpha=1e-2)
    cs = exact_sensing(sc, 1)
    k = np.arange(1, sc.sensing.K + 1, dtype=float)
    # the program's separable term in s = k^2 equals the model's J_s(k)
    mine = cs.objective_model.sep_terms(k[None, :] ** 2)[0]
    np.testing.assert_allclose(mine, sc.sensing_cost(k), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sc.sensing_cost_s(k**2), sc.sensing_cost(k), rtol=1e-13, atol=1e-13)


def test_gammas_match_reference_and_factor():
    rng = np.random.default_rng(3)
    sc = Scenario.paper()
    Qs, Rs, Qf = spd(rng, 0.1, 10), np.diag([0.02, 0.05]), spd(rng, 0.1, 1)
    cs = exact_sensing(sc, 7, stage_Q=Qs, stage_R=Rs, terminal_Q=Qf)
    np.testing.assert_allclose(cs.gammas, ref_gammas(sc, 7, Qs, Rs, Qf), rtol=1e-10, atol=1e-12)
    GtG = np.einsum("nij,nik->njk", cs.gamma_factors, cs.gamma_factors)
    np.testing.assert_allclose(GtG, cs.gammas, rtol=1e-10, atol=1e-12)
    assert cs.gammas.shape == (7, 4, 4) and cs.gamma_factors.shape == (7, 2, 4)


def test_gamma_long_horizon_approaches_dare():
    sc = Scenario.paper()
    A, B = np.array(sc.dynamics.A), np.array(sc.dynamics.B)
    Qs, Rs = np.array(sc.goal.Q_goal), np.array(sc.goal.R_goal)
    P = solve_discrete_are(A, B, Qs, Rs)
    H = B.T @ P @ B + Rs
    L = np.linalg.solve(H, B.T @ P @ A)
    cs = exact_sensing(sc, 200)
    np.testing.assert_allclose(cs.gammas[0], L.T @ H @ L, rtol=1e-6, atol=1e-9)


def test_covariances_and_objective_match_reference():
    rng = np.random.default_rng(11)
    sc = load_scenario("paper", alpha=1e-2)
    cs = exact_sensing(sc, 6)
    for _ in range(5):
        W = spd(rng)
        k = rng.uniform(1, sc.sensing.K, 6)
        Ps = cs.covariances(W, k**2)
        np.testing.assert_allclose(Ps, ref_covariances(sc, W, k), rtol=1e-9, atol=1e-13)
        ref = ref_cost(sc, W, k, ref_gammas(sc, 6))
        np.testing.assert_allclose(cs.objective(W, k**2), ref, rtol=1e-11, atol=1e-11)


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(5)
    for alpha in (1e-3, 1e-1):
        sc = load_scenario("paper", alpha=alpha)
        cs = exact_sensing(sc, 5)
        for _ in range(4):
            W = spd(rng)
            s = rng.uniform(1, sc.sensing.K, 5) ** 2
            g = cs.gradient(W, s)
            fd = np.empty(5)
            for i in range(5):
                h = 1e-5 * s[i]
                e = np.zeros(5)
                e[i] = h
                fd[i] = (cs.objective(W, s + e) - cs.objective(W, s - e)) / (2 * h)
            np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-10)


# ----------------------------------------------------------------------------- relaxations
@pytest.mark.parametrize("N", [1, 3, 10])
def test_clarabel_relaxation_is_tight(N):
    rng = np.random.default_rng(100 + N)
    sc = Scenario.paper()
    cs = exact_sensing(sc, N, relaxation="clarabel")
    for W in (np.array(sc.dynamics.Q), spd(rng), spd(rng, 1e-3, 1e-2)):
        s, value, status, _ = cs.relax_conic(W)
        assert status == "optimal"
        f = cs.objective(W, s)
        np.testing.assert_allclose(value, f, rtol=1e-6)
        # and it agrees with the riccati backend's certified bound
        _, lb_r, st_r, _ = cs.relax(W, backend="riccati")
        _, lb_c, st_c, _ = cs.relax(W, backend="clarabel")
        assert st_r == st_c == "optimal"
        np.testing.assert_allclose(lb_c, lb_r, rtol=1e-6)
        assert lb_r <= f + 1e-9 * abs(f)
        assert lb_c <= f + 1e-12 * abs(f)  # below the true objective at a feasible point


def test_root_bounds_agree_with_budget_and_node_box():
    rng = np.random.default_rng(7)
    sc = load_scenario("paper", alpha=1e-3)
    cs = exact_sensing(sc, 4, budget=100)
    for _ in range(3):
        W = spd(rng)
        s_r, lb_r, _, _ = cs.relax(W, backend="riccati")
        s_c, lb_c, _, _ = cs.relax(W, backend="clarabel")
        np.testing.assert_allclose(lb_c, lb_r, rtol=1e-6)
        f_r = cs.objective(W, s_r)  # s_r is feasible: f there bounds the minimum above
        assert max(lb_r, lb_c) <= f_r + 1e-12 * abs(f_r)
        kl, kh = np.array([1, 20, 1, 30]), np.array([10, 64, 64, 31])
        _, nr, _, _ = cs.relax(W, kl, kh, backend="riccati")
        _, nc, _, _ = cs.relax(W, kl, kh, backend="clarabel")
        np.testing.assert_allclose(nc, nr, rtol=1e-6)
        assert nr >= lb_r - 1e-9 * abs(lb_r)  # a sub-box cannot lower the bound


# ----------------------------------------------------------------------------- integer modes
@pytest.mark.parametrize(
    ("bound", "chords", "envelope"),
    [
        ("riccati", True, True),
        ("riccati", True, False),
        ("riccati", False, True),
        ("riccati", False, False),
        ("clarabel", True, True),
    ],
)
@pytest.mark.parametrize("N", [1, 2])
def test_exact_matches_brute_force(N, bound, chords, envelope):
    rng = np.random.default_rng(20 + N)
    for alpha in ALPHAS:
        sc = load_scenario("paper", K=8, alpha=alpha)
        cs = exact_sensing(
            sc,
            N,
            relaxation=bound,
            sensing_tol=1e-11,
            chords=chords,
            envelope=envelope,
        )
        for W in (spd(rng), spd(rng), spd(rng, 1e-3, 1e-2)):
            k_ref, f_ref = brute_force(sc, W, N)
            res = cs.solve(W)
            assert res.status == "optimal"
            assert res.k.dtype.kind == "i"
            np.testing.assert_allclose(res.objective, f_ref, rtol=1e-9, atol=1e-12)
            if not np.array_equal(res.k, k_ref):  # a tie
                gammas = ref_gammas(sc, N)
                np.testing.assert_allclose(
                    ref_cost(sc, W, res.k, gammas), f_ref, rtol=1e-9, atol=1e-12
                )
            assert res.bound <= res.objective + 1e-9 * abs(res.objective)


@pytest.mark.parametrize(
    ("bound", "envelope"), [("riccati", True), ("riccati", False), ("clarabel", True)]
)
@pytest.mark.parametrize(("N", "budget"), [(2, 9), (3, 10)])
def test_exact_with_budget_matches_brute_force(N, budget, bound, envelope):
    rng = np.random.default_rng(40 + N)
    for alpha in (1e-3, 1e-2, 1e-1):
        sc = load_scenario("paper", K=8, alpha=alpha)
        cs = exact_sensing(
            sc,
            N,
            budget=budget,
            relaxation=bound,
            sensing_tol=1e-11,
            envelope=envelope,
        )
        for W in (spd(rng), spd(rng, 1e-3, 1e-2)):
            k_ref, f_ref = brute_force(sc, W, N, budget=budget)
            res = cs.solve(W)
            assert res.status == "optimal"
            assert res.k.sum() <= budget
            np.testing.assert_allclose(res.objective, f_ref, rtol=1e-9, atol=1e-12)
            assert res.bound <= res.objective + 1e-9 * abs(res.objective)


def test_bound_below_objective_and_round_not_better_than_exact():
    rng = np.random.default_rng(9)
    for alpha in (1e-3, 1e-1):
        sc = load_scenario("paper", alpha=alpha)
        exact = CoupledSensing(sc, 4, node_limit=2000, time_limit_s=20, integer="exact")
        rnd = CoupledSensing(sc, 4, integer="round")
        relaxed = CoupledSensing(sc, 4, integer="relaxed")
        for _ in range(3):
            W = spd(rng)
            e, r, x = exact.solve(W), rnd.solve(W), relaxed.solve(W)
            tol = 1e-7 * max(1.0, abs(e.objective))
            assert e.status == "optimal"
            assert e.bound <= e.objective + tol and e.gap >= -tol and e.gap <= tol
            assert r.gap >= -tol and r.objective >= e.objective - tol
            assert r.bound <= e.objective + tol
            assert x.k.dtype.kind == "f"
            np.testing.assert_allclose(x.s, x.k**2, rtol=1e-12)
            np.testing.assert_allclose(x.objective, x.bound, rtol=1e-8)  # relaxation is tight
            assert x.bound <= e.objective + tol
            np.testing.assert_allclose(e.relaxed_s, x.s, rtol=1e-6)
            assert isinstance(e, SensingResult)


def test_node_limit_reports_incumbent_and_gap():
    sc = load_scenario("paper", alpha=1e-3)
    cs = exact_sensing(sc, 10, node_limit=3)
    res = cs.solve(np.array(sc.dynamics.Q))
    assert res.status == "node_limit"
    assert res.nodes <= 3 + 2
    assert res.gap >= 0 and res.bound <= res.objective
    assert res.k.shape == (10,) and np.all((res.k >= 1) & (res.k <= sc.sensing.K))


def test_clarabel_failure_falls_back_to_riccati(monkeypatch):
    sc = load_scenario("paper", K=8, alpha=1e-2)
    cs = exact_sensing(sc, 2, relaxation="clarabel", sensing_tol=1e-11)
    monkeypatch.setattr(cs, "relax_conic", lambda W, kl, kh: (None, np.nan, "solver_error", 0.0))
    W = np.array(sc.dynamics.Q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = cs.solve(W)
    assert res.fallbacks >= 1 and cs.fallbacks == res.fallbacks
    _, f_ref = brute_force(sc, W, 2)
    np.testing.assert_allclose(res.objective, f_ref, rtol=1e-9)
    _, _, status, _ = cs.relax(W)
    assert status == "solver_error_riccati_fallback"


# ----------------------------------------------------------------------------- errors
def test_argument_errors():
    sc = Scenario.paper()
    with pytest.raises(ConfigError, match="horizon"):
        exact_sensing(sc, 0)
    with pytest.raises(ConfigError, match="k_min"):
        exact_sensing(sc, 2, k_min=0)
    with pytest.raises(ConfigError, match="k_max"):
        exact_sensing(sc, 2, k_max=65)
    with pytest.raises(ConfigError, match="k_max.*k_min"):
        exact_sensing(sc, 2, k_min=10, k_max=5)
    with pytest.raises(ConfigError, match="budget.*infeasible budget"):
        exact_sensing(sc, 3, k_min=4, budget=11)
    with pytest.raises(ConfigError, match="integer"):
        CoupledSensing(sc, 2, integer="heuristic")
    with pytest.raises(ConfigError, match="relaxation"):
        exact_sensing(sc, 2, relaxation="gurobi")
    with pytest.warns(FutureWarning, match="bound"):  # the old name still works (one place)
        assert exact_sensing(sc, 2, bound="clarabel").relaxation == "clarabel"
    # a planner file giving both names, differently: refused, not one silently dropped
    with pytest.raises(ConfigError, match=r"field 'bound': give 'relaxation' only"):
        load_planner("coupled-n10", sc, bound="riccati", relaxation="clarabel")
    cs = exact_sensing(sc, 2)
    with pytest.raises(ConfigError, match="W"):
        cs.solve(-np.eye(4))
    with pytest.raises(ConfigError, match="'s'"):
        cs.objective(np.eye(4), [1.0, -2.0])
    with pytest.raises(ConfigError, match="k_hi"):
        cs.relax(np.eye(4), k_lo=[5, 5], k_hi=[4, 6])
    with pytest.raises(ConfigError, match="backend"):
        cs.relax(np.eye(4), backend="mosek")


@pytest.mark.parametrize("alpha", [1e-3, 1e-1])
def test_chord_bound_is_valid_and_tighter(alpha):
    # on a node of one-step intervals the chord relaxation stays below every admissible
    # schedule (brute force over the 2^N vertices) and above the plain relaxation
    sc = load_scenario("paper", alpha=alpha)
    N = 4
    rng = np.random.default_rng(5)
    on = exact_sensing(sc, N, chords=True)
    off = exact_sensing(sc, N, chords=False)
    gammas = ref_gammas(sc, N)
    for _ in range(3):
        W = spd(rng)
        # one-step intervals around the unrestricted relaxed optimum, so that the plain
        # relaxation's minimiser on the node is interior
        s_root = off.relax(W)[0]
        kl = np.floor(np.sqrt(s_root))
        kh = kl + 1
        _, lb_on, st_on, _ = on.relax(W, kl, kh)
        _, lb_off, st_off, _ = off.relax(W, kl, kh)
        assert st_on == st_off == "optimal"
        best = min(
            ref_cost(sc, W, np.array(ks), gammas)
            for ks in itertools.product(*[(int(a), int(a) + 1) for a in kl])
        )
        tol = 1e-9 * abs(best)
        assert lb_off <= lb_on + tol
        assert lb_on <= best + tol
        assert lb_on > lb_off  # strictly tighter: the separable curvature is gone


# ----------------------------------------------------------------------------- integer envelope
@pytest.mark.parametrize("alpha", [1e-3, 1e-1, 1.0])
def test_integer_envelope_bound_is_valid_and_above_the_box_certificate(alpha):
    # B(s) at random points and nodes: below every integer schedule of the node (brute force
    # over the node's schedules, reference covariances) and never below the continuous
    # relaxation's certificate at the same point
    from scc_opt.planning.sensing.certificate import linear_lower_bound
    from scc_opt.planning.sensing.envelope import integer_bound

    sc = load_scenario("paper", K=6, alpha=alpha)
    N = 3
    cs = exact_sensing(sc, N)
    obj = cs.objective_model
    gammas = ref_gammas(sc, N)
    rng = np.random.default_rng(int(7 / alpha))
    for _ in range(6):
        W = spd(rng)
        kl = rng.integers(1, 4, N).astype(float)
        kh = np.minimum(kl + rng.integers(0, 4, N), 6).astype(float)
        s = rng.uniform(kl**2, kh**2)
        b, kstar = integer_bound(obj, W, s, kl, kh)
        boxes = [range(int(a), int(c) + 1) for a, c in zip(kl, kh, strict=True)]
        best = min(ref_cost(sc, W, np.array(ks), gammas) for ks in itertools.product(*boxes))
        tol = 1e-10 * max(1.0, abs(best))
        assert b <= best + tol
        f, g = obj.fg(W, s[None, :])
        assert b >= linear_lower_bound(f[0], g[0], s, kl**2, kh**2) - tol
        assert np.all((kstar >= kl) & (kstar <= kh)) and np.all(kstar == np.round(kstar))


def test_a_fixed_point_of_the_envelope_certifies_its_schedule():
    # where the slot-wise integer minimisers reproduce themselves, the bound equals the
    # objective of that schedule, which is then the optimum (brute force)
    from scc_opt.planning.sensing.envelope import envelope_bound

    sc = load_scenario("paper", K=8, alpha=1e-1)
    N = 3
    cs = exact_sensing(sc, N)
    gammas = ref_gammas(sc, N)
    rng = np.random.default_rng(11)
    kl, kh = np.ones(N), np.full(N, 8.0)
    fixed = 0
    for W in [np.array(sc.W0)] + [spd(rng, 1e-3, 1e-1) for _ in range(5)]:
        s = cs.relax(W)[0]
        env = envelope_bound(cs.objective_model, W, s, kl, kh, 1e-12)
        k_ref, f_ref = brute_force(sc, W, N)
        tol = 1e-9 * max(1.0, abs(f_ref))
        assert env.bound <= f_ref + tol
        if env.found == "fixed-point":
            fixed += 1
            k = np.sqrt(env.s)
            np.testing.assert_allclose(env.bound, ref_cost(sc, W, k, gammas), rtol=1e-10)
            np.testing.assert_allclose(env.bound, f_ref, rtol=1e-9)
    assert fixed >= 1


def test_the_envelope_stops_at_the_cutoff_and_reports_its_start_otherwise():
    from scc_opt.planning.sensing.envelope import envelope_bound, integer_bound

    sc = load_scenario("paper", K=8, alpha=1e-2)
    N = 3
    cs = exact_sensing(sc, N)
    obj = cs.objective_model
    W = spd(np.random.default_rng(3))
    kl, kh = np.ones(N), np.full(N, 8.0)
    s = np.full(N, 10.3)
    b0, _ = integer_bound(obj, W, s, kl, kh)
    env = envelope_bound(obj, W, s, kl, kh, 1e-12, cutoff=b0 - 1.0)
    assert env.found == "cutoff" and env.bound == b0
    np.testing.assert_array_equal(env.s, s)
    one = envelope_bound(obj, W, s, kl, kh, 1e-12, iters=1)
    assert one.found in ("start", "fixed-point") and one.bound == b0


@pytest.mark.parametrize("bad", [-np.inf, np.nan])
def test_an_envelope_without_a_finite_bound_leaves_the_search_to_the_relaxation(monkeypatch, bad):
    # a node whose envelope gives no finite bound is neither dropped (an infinite bound
    # marks an infeasible node) nor bounded by it: the continuous relaxation decides
    from scc_opt.planning.sensing import program
    from scc_opt.planning.sensing.envelope import EnvelopeBound

    def broken(obj, W, s, kl, kh, rtol, **kw):
        return EnvelopeBound(bad, np.clip(np.asarray(s, float), kl**2, kh**2), "fixed-point")

    monkeypatch.setattr(program, "envelope_bound", broken)
    rng = np.random.default_rng(17)
    sc = load_scenario("paper", K=8, alpha=1e-1)
    cs = exact_sensing(sc, 2, sensing_tol=1e-11)
    W = spd(rng)
    kl, kh = np.array([1.0, 2.0]), np.array([5.0, 8.0])
    node = cs._relax(W, kl, kh, "riccati", np.array([4.0, 9.0]), cutoff=np.inf)
    plain = cs.relax(W, kl, kh)
    assert np.isfinite(node.bound)
    np.testing.assert_allclose(node.bound, plain.bound, rtol=1e-12)
    for W in (spd(rng), spd(rng, 1e-3, 1e-2)):
        _, f_ref = brute_force(sc, W, 2)
        res = cs.solve(W)
        assert res.status == "optimal" and np.isfinite(res.bound)
        np.testing.assert_allclose(res.objective, f_ref, rtol=1e-9, atol=1e-12)
        assert res.bound <= res.objective + 1e-9 * abs(res.objective)
