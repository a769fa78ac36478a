"""The fleet relaxation's curvature certificate (design.md, "Fleet"): the slope bound of
the trace part holds at sampled points of random boxes, the convexified relaxation in
``k`` is convex and below ``f`` on its box, and every node bound is below the brute-force
optimum of its node."""

import itertools

import numpy as np
import pytest

from scc_opt.model.fleet import load_fleet
from scc_opt.planning.fleet.program import FleetSensing

from .conftest import random_spd


def _program(M, N, K, b, allow_skip=False, **kw):
    fl = load_fleet("fleet-4", K=K, slot_budget=b, uavs=M, allow_skip=allow_skip)
    kw.setdefault("time_limit_s", 600)  # never the limit: the outcome must not depend on speed
    return fl, FleetSensing(fl.uavs, N, b, allow_skip=allow_skip, integer="exact", **kw)


def _box(rng, M, N, K, k_min=1):
    a = rng.integers(k_min, K + 1, size=(M, N))
    c = rng.integers(k_min, K + 1, size=(M, N))
    return np.minimum(a, c).astype(float), np.maximum(a, c).astype(float)


def _trace_slope(obj, Ws, k):
    """``-dT/ds`` (M, N) at real ``k`` (M, N) >= 1: the gradient of ``f`` minus ``J'``."""
    s = k**2
    _, g = obj.fg(Ws, s[:, None, :])
    return -(g[:, 0] - (obj.alpha[:, None] - obj.beta[:, None] / s))


@pytest.mark.parametrize("N", [3, 10])
def test_trace_slope_bound_holds_on_random_boxes(N):
    rng = np.random.default_rng(3)
    fl, prog = _program(4, N, 64, 64)
    obj = prog.obj
    worst = np.inf
    for _ in range(6):
        Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(4)]
        prog.set_info_coeffs(list(rng.uniform(0.5, 2.0, size=4) * obj.a[:, 0]))
        kl, kh = _box(rng, 4, N, 64)
        ap, D = obj.trace_slope_bound(Ws, kl, kh)
        for k in [kl, kh, rng.uniform(kl, kh), np.rint(rng.uniform(kl, kh))]:
            slope = _trace_slope(obj, Ws, k)
            bound = np.minimum(ap, 1.0 / k**2) * D
            assert np.all(slope >= -1e-12)
            assert np.all(bound >= slope * (1 - 1e-9) - 1e-15)
            worst = min(worst, float((bound / np.maximum(slope, 1e-300)).min()))
    assert worst < 10.0  # and not vacuous: somewhere it is within a factor 10


def test_convexified_relaxation_is_convex_and_below_f():
    rng = np.random.default_rng(7)
    M, N = 3, 6
    fl, prog = _program(M, N, 64, 64)
    obj = prog.obj
    checked = 0
    for _ in range(8):
        Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(M)]
        lo = rng.integers(1, 40, size=(M, N)).astype(float)
        kl, kh = lo, np.minimum(lo + rng.integers(2, 12, size=(M, N)), 64.0)
        gam = obj.curvature_gap(Ws, kl, kh)
        exact = np.ones((M, N), dtype=bool)
        checked += int((gam > 0).sum())
        for _ in range(4):
            k = rng.uniform(kl, kh)
            f, g, H = obj.k_relaxed_h(Ws, k, kl, kh, exact=exact, gam=gam)
            for i in range(M):
                ev = np.linalg.eigvalsh(H[i])
                assert ev.min() >= -1e-9 * max(1.0, np.abs(ev).max())
            ki = np.rint(k)
            fi = obj.f_int(Ws, ki[:, None, :])[:, 0]
            fr, _ = obj.k_relaxed(Ws, ki, kl, kh, exact=exact, gam=gam)
            assert np.all(fr <= fi + 1e-10 * np.maximum(1.0, np.abs(fi)))
    assert checked > 0  # some boxes do need the convexifying term


def _node_optimum(prog, Ws, kl, kh):
    M, N, b = prog.M, prog.N, prog.budget
    ranges = [range(int(lo), int(hi) + 1) for lo, hi in zip(kl, kh, strict=True)]
    best = np.inf
    cands = np.array(list(itertools.product(*ranges)))
    if cands.size == 0:
        return best
    ok = (cands.reshape(-1, M, N).sum(axis=1) <= b).all(axis=1)
    if ok.any():
        f = prog._evaluator(Ws)(cands[ok])
        best = float(f.min())
    return best


@pytest.mark.parametrize("curvature", ["auto", "all", "certified"])
@pytest.mark.parametrize("allow_skip", [False, True])
def test_every_node_bound_is_below_the_node_optimum(curvature, allow_skip):
    rng = np.random.default_rng(19)
    K = 7
    for N in (2, 3):
        fl, prog = _program(2, N, K, 9 if not allow_skip else 5, allow_skip=allow_skip)
        prog.curvature = curvature
        for _ in range(10):
            Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(2)]
            kl, kh = _box(rng, 2, N, K, prog.k_min)
            kl, kh = kl.reshape(-1), kh.reshape(-1)
            _, lb, _, _ = prog.relax(Ws, kl, kh)
            best = _node_optimum(prog, Ws, kl, kh)
            assert lb <= best + 1e-9 * max(1.0, abs(best)), (kl, kh, lb, best)


@pytest.mark.parametrize(
    "curvature, branching", [("auto", "error"), ("all", "error"), ("auto", "fractional")]
)
def test_exact_with_the_certificate_equals_brute_force(curvature, branching):
    rng = np.random.default_rng(23)
    K, N = 6, 2
    for _ in range(4):
        fl, prog = _program(2, N, K, 8, tol=1e-10, node_limit=10**5)
        prog.curvature, prog.branching = curvature, branching
        Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(2)]
        best = _node_optimum(prog, Ws, np.ones(2 * N), np.full(2 * N, float(K)))
        res = prog.solve(Ws)
        assert res.status == "optimal"
        assert res.objective == pytest.approx(best, rel=1e-9, abs=1e-9)
        assert res.bound <= best + 1e-9 * max(1.0, abs(best))


def test_priced_sensing_cost_is_convex_and_below_phi():
    rng = np.random.default_rng(29)
    fl, prog = _program(4, 10, 64, 64)
    obj = prog.obj
    for _ in range(20):
        kl, kh = _box(rng, 4, 10, 64)
        mu = rng.uniform(0.0, 0.5, size=10)
        MU = np.broadcast_to(mu, kl.shape)
        lo, hi = kl**2, kh**2
        ch = (kh - kl) == 1
        t = obj.price_terms(MU, lo, hi, ch)
        grid = np.linspace(0.0, 1.0, 41)
        S = lo[None] + grid[:, None, None] * (hi - lo)[None]
        vals = np.stack([obj.price_eval(MU, s, t, lo, hi, ch)[0] for s in S])
        phi = MU * np.sqrt(S)  # phi - J
        # below phi at every integer square of the box, and everywhere off the chords
        ks = np.arange(1, 65, dtype=float)
        for k in ks:
            inb = (k >= kl) & (k <= kh)
            s = np.where(inb, k * k, lo)
            e = obj.price_eval(MU, s, t, lo, hi, ch)[0]
            assert np.all(e[inb] <= (MU * k)[inb] + 1e-9)
        assert np.all((vals <= phi + 1e-9)[:, ~ch])
        # convex along s: second differences of psi (= e + J) on the uniform grid
        J = obj.J(S.transpose(1, 0, 2))[:, :, :].transpose(1, 0, 2)
        psi = vals + J
        d2 = psi[2:] - 2 * psi[1:-1] + psi[:-2]
        scale = 1e-9 * (1.0 + np.abs(psi).max())
        assert np.all(d2 >= -scale)


@pytest.mark.parametrize("allow_skip", [False, True])
def test_price_relaxation_is_below_the_node_optimum(allow_skip):
    rng = np.random.default_rng(31)
    K = 7
    for N in (2, 3):
        fl, prog = _program(2, N, K, 9 if not allow_skip else 5, allow_skip=allow_skip)
        hits = 0
        for _ in range(12):
            Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(2)]
            kl, kh = _box(rng, 2, N, K, prog.k_min)
            kl, kh = kl.reshape(-1), kh.reshape(-1)
            mu = rng.uniform(0.0, 1.0, size=N)
            for iters in (0, 2):
                _, lb, _, _, _ = prog._relax_price(Ws, kl, kh, None, mu, iters)
                best = _node_optimum(prog, Ws, kl, kh)
                hits += int(np.isfinite(lb))
                assert lb <= best + 1e-9 * max(1.0, abs(best)), (kl, kh, lb, best)
        assert hits > 0


@pytest.mark.parametrize("budget", [12, 7])
def test_exact_matches_brute_force_with_and_without_budget_to_spare(budget):
    # 12: every UAV's own optimum fits (the split path); 7: the slot rows bind
    rng = np.random.default_rng(37)
    K, N = 6, 2
    for _ in range(3):
        fl, prog = _program(2, N, K, budget, tol=1e-10, node_limit=10**5)
        Ws = [random_spd(rng, 4, scale=rng.uniform(1e-2, 1.0)) for _ in range(2)]
        best = _node_optimum(prog, Ws, np.ones(2 * N), np.full(2 * N, float(K)))
        calls = []
        split = prog._solve_separately
        prog._solve_separately = lambda *a, c=calls, f=split: c.append(1) or f(*a)
        res = prog.solve(Ws)
        assert bool(calls) == (budget == 12)
        assert res.status == "optimal"
        assert res.objective == pytest.approx(best, rel=1e-9, abs=1e-9)
        assert res.bound <= best + 1e-9 * max(1.0, abs(best))
        assert np.all(res.k.sum(axis=0) <= budget)
