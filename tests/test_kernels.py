"""The compiled covariance recursion (``planning.sensing.kernels``; design.md, "Compiled
recursions") against the batched numpy recursion it replaced, written out here in plain numpy,
on random inputs: dense (coupled) covariances and noise, real and complex schedules, the
fleet's per-UAV rows and skipped slots. And the gradient against central differences."""

import numpy as np
import pytest

import scc_opt as so
from scc_opt.planning.fleet.objective import FleetObjective
from scc_opt.planning.sensing.information import CovarianceObjective
from scc_opt.planning.sensing.kernels import covariance_forward, covariance_gradient
from scc_opt.planning.sensing.program import CoupledSensing


def _spd(rng, n=4, scale=1.0):
    X = rng.normal(size=(n, n))
    return scale * (X @ X.T / n + 0.1 * np.eye(n))


def reference(W, S, A, Q, gammas, a, f2, ik, jf, skip=None):
    """Plain numpy, one schedule at a time: the trace part, the P_tau and the gradient."""
    M, N = S.shape
    trace = np.zeros(M, dtype=S.dtype)
    Ps = np.zeros((N, M, 4, 4), dtype=S.dtype)
    grad = np.zeros((M, N), dtype=S.dtype)
    C = np.zeros((2, 4))
    C[0, ik] = C[1, jf] = 1.0
    for m in range(M):
        P = W[m].astype(S.dtype)
        for t in range(N):
            Mm = A @ P @ A.T + Q[m]
            if skip is not None and skip[m, t]:
                P = Mm
            else:
                R = np.diag([1.0 / (a[m, t] * S[m, t]), f2[m, t]])
                Sinv = np.linalg.inv(C @ Mm @ C.T + R)
                P = Mm - Mm @ C.T @ Sinv @ C @ Mm
            P = 0.5 * (P + P.T)
            Ps[t, m] = P
            trace[m] += np.sum(gammas[m, t] * P)
        Pbar = np.zeros((4, 4), dtype=S.dtype)
        for t in range(N - 1, -1, -1):
            Pbar = Pbar + gammas[m, t]
            p = Ps[t, m][:, ik]
            grad[m, t] = -a[m, t] * (p @ Pbar @ p)
            if t == 0:
                break
            T = np.eye(4, dtype=S.dtype)
            if skip is None or not skip[m, t]:
                T[:, ik] -= p * a[m, t] * S[m, t]
                T[:, jf] -= Ps[t, m][:, jf] / f2[m, t]
            Pbar = A.T @ T.T @ Pbar @ T @ A
    return trace, Ps, grad


def _inputs(rng, M, N, U=1, dtype=float):
    A = np.eye(4) + 0.1 * rng.normal(size=(4, 4))
    Q = np.stack([_spd(rng, scale=0.01) for _ in range(U)])
    gammas = np.stack([np.stack([_spd(rng) for _ in range(N)]) for _ in range(U)])
    a = rng.uniform(0.01, 2.0, (U, N))
    f2 = rng.uniform(1e-4, 1e-2, (U, N))
    Ws = np.stack([_spd(rng, scale=0.3) for _ in range(U)]).astype(dtype)
    S = rng.uniform(1.0, 64.0, (M, N)) ** 2
    if dtype is complex:
        S = S.astype(complex) + 1j * rng.uniform(-1e-3, 1e-3, (M, N))
    uav = rng.integers(0, U, M).astype(np.int64)
    return Ws, S, uav, A, Q, gammas, a, f2


@pytest.mark.parametrize("dtype", [float, complex])
@pytest.mark.parametrize(("M", "N", "U"), [(1, 1, 1), (3, 10, 1), (7, 6, 3), (20, 25, 2)])
@pytest.mark.parametrize("skips", [False, True])
def test_the_kernels_equal_the_numpy_recursion(dtype, M, N, U, skips):
    rng = np.random.default_rng(1000 * M + 10 * N + U + (5 if skips else 0))
    Ws, S, uav, A, Q, gammas, a, f2 = _inputs(rng, M, N, U, dtype)
    skip = rng.random((M, N)) < 0.3 if skips else np.zeros((M, N), dtype=bool)
    for ik, jf in [(0, 1), (2, 3), (3, 0)]:
        tr, Ps = covariance_forward(Ws, S, uav, A, Q, gammas, a, f2, skip, ik, jf, True)
        g = covariance_gradient(Ps, S, uav, A, gammas, a, f2, skip, ik, jf)
        want_tr, want_Ps, want_g = reference(
            Ws[uav], S, A, Q[uav], gammas[uav], a[uav], f2[uav], ik, jf, skip
        )
        # tolerance: rounding of a few hundred operations on well-scaled numbers
        np.testing.assert_allclose(tr, want_tr, rtol=1e-12, atol=0)
        np.testing.assert_allclose(Ps, want_Ps, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(g, want_g, rtol=1e-10, atol=1e-13)
        tr_only, none = covariance_forward(Ws, S, uav, A, Q, gammas, a, f2, skip, ik, jf, False)
        assert none.shape == (0, M, 4, 4)
        np.testing.assert_array_equal(tr_only, tr)


def test_the_gradient_matches_central_differences():
    rng = np.random.default_rng(7)
    M, N = 1, 8
    Ws, S, uav, A, Q, gammas, a, f2 = _inputs(rng, M, N)
    skip = np.zeros((M, N), dtype=bool)
    _, Ps = covariance_forward(Ws, S, uav, A, Q, gammas, a, f2, skip, 0, 1, True)
    g = covariance_gradient(Ps, S, uav, A, gammas, a, f2, skip, 0, 1)[0]
    for t in range(N):
        h = 1e-4 * S[0, t]
        Sp, Sm = S.copy(), S.copy()
        Sp[0, t] += h
        Sm[0, t] -= h
        fp = covariance_forward(Ws, Sp, uav, A, Q, gammas, a, f2, skip, 0, 1, False)[0][0]
        fm = covariance_forward(Ws, Sm, uav, A, Q, gammas, a, f2, skip, 0, 1, False)[0][0]
        np.testing.assert_allclose(g[t], (fp - fm) / (2 * h), rtol=1e-6, atol=1e-12)


def test_the_objectives_sum_the_kernels_and_the_sensing_costs():
    """``CovarianceObjective`` and ``FleetObjective`` on the paper scenario: the recursion
    part from the reference, plus ``J``; the fleet's UAV ``i`` row equals the single-UAV
    objective of that UAV."""
    sc = so.load_scenario("paper", alpha=1e-2)
    N = 10
    gam = CoupledSensing(sc, N).objective_model.gammas  # the program's LQG weights
    obj = CovarianceObjective(sc, gam)
    rng = np.random.default_rng(3)
    W = _spd(rng, scale=0.3)
    S = rng.uniform(1.0, 64.0, (5, N)) ** 2
    f, g = obj.fg(W, S)
    a = np.full((5, N), obj.a)
    f2 = np.full((5, N), obj.sigma_f2)
    want_tr, _, want_g = reference(
        np.repeat(W[None], 5, 0), S, obj.A, np.repeat(obj.Q[None], 5, 0),
        np.repeat(gam[None], 5, 0), a, f2, obj.ik, obj.jf,
    )  # fmt: skip
    J = sc.goal.alpha * S - sc.goal.beta * np.log(S) + obj.const
    np.testing.assert_allclose(f, want_tr + J.sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(g, want_g + sc.goal.alpha - sc.goal.beta / S, rtol=1e-10)
    fleet = FleetObjective([sc, sc], np.stack([gam, gam]))
    Ws = np.stack([W, _spd(rng, scale=0.3)])
    ff, fgr = fleet.fg(Ws, np.stack([S, S]))
    np.testing.assert_allclose(ff[0], f, rtol=1e-12)
    np.testing.assert_allclose(fgr[0], g, rtol=1e-10)
    np.testing.assert_allclose(ff[1], obj.fg(Ws[1], S)[0], rtol=1e-12)


def test_a_broken_row_or_uav_stays_in_its_rows():
    """A NaN covariance of one UAV or an infinite schedule in one row leaves every other row
    as it is without them (each row is its own recursion)."""
    rng = np.random.default_rng(11)
    Ws, S, uav, A, Q, gammas, a, f2 = _inputs(rng, 6, 5, 3)
    uav = np.array([0, 1, 2, 0, 1, 2], dtype=np.int64)
    skip = np.zeros(S.shape, dtype=bool)
    tr, Ps = covariance_forward(Ws, S, uav, A, Q, gammas, a, f2, skip, 0, 1, True)
    g = covariance_gradient(Ps, S, uav, A, gammas, a, f2, skip, 0, 1)
    Wb, Sb = Ws.copy(), S.copy()
    Wb[0, 0, 0] = np.nan  # UAV 0: rows 0 and 3
    Sb[1, 2] = np.inf  # row 1
    trb, Psb = covariance_forward(Wb, Sb, uav, A, Q, gammas, a, f2, skip, 0, 1, True)
    gb = covariance_gradient(Psb, Sb, uav, A, gammas, a, f2, skip, 0, 1)
    ok = [2, 4, 5]
    np.testing.assert_array_equal(trb[ok], tr[ok])
    np.testing.assert_array_equal(gb[ok], g[ok])
    assert np.isnan(trb[[0, 3]]).all()
