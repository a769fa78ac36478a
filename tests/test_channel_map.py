"""The channel-map belief (scc_opt.inference.channel_map; design.md, "Channel-map learning").

Every reference here is computed independently of the module, in plain numpy: the kernel
from the node coordinates, the bilinear rows by a direct cell search, the posterior by the
batch Gaussian-process formulas, the information gain from the posterior covariance.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scc_opt.core.errors import ConfigError
from scc_opt.inference import MapBelief, update_map
from scc_opt.inference.channel_map import (
    DEFAULT_READING_STD_DB,
    expected_inverse_gain,
    information_gain,
    information_gain_grad,
    map_grid,
    position_xy,
    reading_variance,
    update,
)
from scc_opt.model.channel import ChannelMap

X_NODES = np.array([0.0, 8.0, 20.0, 27.0, 40.0, 50.0])  # uneven spacing on purpose
Y_NODES = np.array([-20.0, -10.0, 0.0, 12.0, 20.0])
STD, ELL = 3.0, 12.0


# -- independent references ----------------------------------------------------------------
def ref_kernel(x, y, std, ell):
    """``std^2 exp(-|p_a - p_b|^2 / (2 l^2))`` over the nodes, node ``j nx + i``."""
    P = np.array([(xi, yj) for yj in y for xi in x])
    d2 = ((P[:, None, :] - P[None, :, :]) ** 2).sum(-1)
    return std**2 * np.exp(-d2 / (2 * ell**2))


def ref_row(x, y, p):
    """The bilinear row ``h(p)`` (n,) by a direct search for the cell."""
    i = max(a for a in range(len(x) - 1) if x[a] <= p[0])
    j = max(b for b in range(len(y) - 1) if y[b] <= p[1])
    tx = (p[0] - x[i]) / (x[i + 1] - x[i])
    ty = (p[1] - y[j]) / (y[j + 1] - y[j])
    h = np.zeros(len(x) * len(y))
    for di, dj, wv in ((0, 0, (1 - tx) * (1 - ty)), (1, 0, tx * (1 - ty))):
        h[(j + dj) * len(x) + i + di] += wv
    for di, dj, wv in ((0, 1, (1 - tx) * ty), (1, 1, tx * ty)):
        h[(j + dj) * len(x) + i + di] += wv
    return h


def ref_gp(mu0, S0, H, z, r):
    """Batch GP regression of the node values on readings ``z = H o + e``, ``e ~ N(0, r)``."""
    Sz = H @ S0 @ H.T + np.diag(r)
    K = np.linalg.solve(Sz, H @ S0).T
    mean = mu0 + K @ (z - H @ mu0)
    cov = S0 - K @ H @ S0
    return mean, 0.5 * (cov + cov.T)


def interior_points(rng, x, y, count, lo=0.2, hi=0.8):
    """Points whose local cell coordinates are in ``[lo, hi]`` (away from cell edges)."""
    i = rng.integers(0, len(x) - 1, count)
    j = rng.integers(0, len(y) - 1, count)
    tx, ty = rng.uniform(lo, hi, count), rng.uniform(lo, hi, count)
    return np.column_stack([x[i] + tx * (x[i + 1] - x[i]), y[j] + ty * (y[j + 1] - y[j])])


def random_readings(rng, count, with_position_noise=True):
    p = np.column_stack([rng.uniform(0, 50, count), rng.uniform(-20, 20, count)])
    z = rng.normal(0.0, 3.0, count)
    k = rng.integers(1, 65, count).astype(float)
    P = []
    for _ in range(count):
        if with_position_noise:
            A = rng.standard_normal((2, 2))
            P.append(A @ A.T * rng.uniform(0.1, 4.0))
        else:
            P.append(np.zeros((2, 2)))
    return p, np.array(P), z, k


def absorb(b, p, P, z, k, s=DEFAULT_READING_STD_DB):
    """Sequential updates; returns the belief and the variance each reading was given."""
    r = []
    for t in range(len(z)):
        r.append(reading_variance(b, p[t], P[t], k[t], s))
        b = update(b, p[t], P[t], z[t], k[t], s)
    return b, np.array(r)


@pytest.fixture
def prior():
    return MapBelief.prior(X_NODES, Y_NODES, STD, ELL)


# -- the posterior is GP regression --------------------------------------------------------
@pytest.mark.parametrize("fold_every", [None, 3, 7])
@pytest.mark.parametrize("prior_mean", ["zero", "map"])
def test_posterior_equals_batch_gp_regression(fold_every, prior_mean):
    rng = np.random.default_rng(1)
    mu0 = np.zeros(30) if prior_mean == "zero" else rng.normal(0, 4, (5, 6))
    b = MapBelief.prior(X_NODES, Y_NODES, STD, ELL, mu0, fold_every=fold_every)
    p, P, z, k = random_readings(rng, 25)
    b, r = absorb(b, p, P, z, k, s=1.5)
    assert b.readings == 25
    H = np.array([ref_row(X_NODES, Y_NODES, q) for q in p])
    mean, cov = ref_gp(np.ravel(mu0), ref_kernel(X_NODES, Y_NODES, STD, ELL), H, z, r)
    # tolerance 1e-8 (dB, dB^2): sequential rank-1 vs one batch solve, O(1) values
    np.testing.assert_allclose(b.mean, mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.node_std, np.sqrt(np.diag(cov)), rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.cov, cov, rtol=0, atol=1e-8)


def test_reading_variance_is_first_order_attribution(prior):
    """``r = s^2/k + g' P g`` with ``g`` the gradient of the posterior-mean offset, here
    taken by central differences of the reference interpolant of the reference mean."""
    rng = np.random.default_rng(2)
    p, P, z, k = random_readings(rng, 6)
    b, _ = absorb(prior, p[:5], P[:5], z[:5], k[:5])
    H = np.array([ref_row(X_NODES, Y_NODES, q) for q in p[:5]])
    q = interior_points(rng, X_NODES, Y_NODES, 1)[0]
    e = 1e-4
    g = np.array(
        [
            (ref_row(X_NODES, Y_NODES, q + d) - ref_row(X_NODES, Y_NODES, q - d)) @ b.mean / (2 * e)
            for d in (np.array([e, 0.0]), np.array([0.0, e]))
        ]
    )
    assert H.shape == (5, 30)
    want = 2.0**2 / 9.0 + g @ P[5] @ g
    np.testing.assert_allclose(reading_variance(b, q, P[5], 9, 2.0), want, rtol=1e-9)
    np.testing.assert_allclose(b.offset_mean_grad(q[None])[0], g, rtol=1e-7, atol=1e-10)


@settings(max_examples=15)
@given(seed=st.integers(0, 2**16), count=st.integers(2, 8))
def test_order_of_readings_does_not_matter_without_position_noise(seed, count):
    """With ``P_pos = 0`` the variances do not depend on the order, so neither does the
    posterior (GP regression is permutation invariant)."""
    rng = np.random.default_rng(seed)
    b0 = MapBelief.prior(X_NODES, Y_NODES, STD, ELL, fold_every=3)
    p, P, z, k = random_readings(rng, count, with_position_noise=False)
    a, _ = absorb(b0, p, P, z, k)
    perm = rng.permutation(count)
    c, _ = absorb(b0, p[perm], P[perm], z[perm], k[perm])
    np.testing.assert_allclose(a.mean, c.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.cov, c.cov, rtol=0, atol=1e-9)


def test_beliefs_are_immutable_when_branching(prior):
    """Updating an old belief twice (a branch) leaves it and its first child unchanged."""
    rng = np.random.default_rng(3)
    p, P, z, k = random_readings(rng, 4)
    b1 = update(prior, p[0], P[0], z[0], k[0])
    b2 = update(b1, p[1], P[1], z[1], k[1])
    mean2, cov2 = b2.mean.copy(), b2.cov
    b2x = update(b1, p[2], P[2], z[2], k[2])  # branch from b1
    b3 = update(b2, p[3], P[3], z[3], k[3])
    np.testing.assert_array_equal(b2.mean, mean2)
    np.testing.assert_array_equal(b2.cov, cov2)
    assert b1.readings == 1 and b2.readings == b2x.readings == 2 and b3.readings == 3
    assert update_map is update
    assert not b3.mean.flags.writeable and prior.readings == 0
    with pytest.raises(AttributeError):
        b3.readings = 0


def test_weights_sum_to_one_and_reproduce_bilinear_functions(prior):
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(0, 50, 50), rng.uniform(-20, 20, 50)])
    pts = np.vstack([pts, [[0, -20], [50, 20], [8, 0], [50, -20]]])  # corners, a node
    idx, w = prior.weights(pts)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=0, atol=1e-14)
    H = prior.observation_matrix(pts)
    Href = np.array([ref_row(X_NODES, Y_NODES, q) for q in pts[:-4]])
    np.testing.assert_allclose(H[:-4], Href, rtol=0, atol=1e-14)
    assert np.count_nonzero(idx >= 0) == 4 * len(pts)
    f = lambda X, Y: 1.5 - 0.2 * X + 0.05 * Y + 0.003 * X * Y  # noqa: E731
    nodes = prior.nodes
    np.testing.assert_allclose(H @ f(nodes[:, 0], nodes[:, 1]), f(pts[:, 0], pts[:, 1]), atol=1e-12)


# -- the information gain -------------------------------------------------------------------
def test_information_gain_equals_the_entropy_reduction():
    rng = np.random.default_rng(5)
    b = MapBelief.prior(X_NODES, Y_NODES, STD, ELL, fold_every=4)
    p, P, z, k = random_readings(rng, 6)
    b, r = absorb(b, p, P, z, k)
    H0 = np.array([ref_row(X_NODES, Y_NODES, q) for q in p])
    _, S = ref_gp(np.zeros(30), ref_kernel(X_NODES, Y_NODES, STD, ELL), H0, z, r)
    mu = interior_points(rng, X_NODES, Y_NODES, 10, 0.0, 1.0)
    kp = rng.uniform(1, 64, 10)
    s = 1.3
    H = np.array([ref_row(X_NODES, Y_NODES, q) for q in mu])
    _, S_post = ref_gp(np.zeros(30), S, H, np.zeros(10), s**2 / kp)
    want = 0.5 * (np.linalg.slogdet(S)[1] - np.linalg.slogdet(S_post)[1])
    got = information_gain(b, mu, kp, s)
    # 1e-8 relative: the reference subtracts two log-determinants of ~30 nodes
    np.testing.assert_allclose(got, want, rtol=1e-8)
    # the same from the readings' side: 1/2 log det(I + D^-1 H S H')
    alt = 0.5 * np.linalg.slogdet(np.eye(10) + (H @ S @ H.T) * kp[:, None] / s**2)[1]
    np.testing.assert_allclose(got, alt, rtol=1e-10)
    g_info, _, _ = information_gain_grad(b, mu, kp, s)
    assert g_info == pytest.approx(got, rel=1e-12)


@pytest.mark.parametrize("readings", [0, 5])
def test_information_gain_gradients_match_central_differences(readings):
    rng = np.random.default_rng(6 + readings)
    b = MapBelief.prior(X_NODES, Y_NODES, STD, ELL)
    p, P, z, k = random_readings(rng, readings)
    b, _ = absorb(b, p, P, z, k)
    mu = interior_points(rng, X_NODES, Y_NODES, 10)
    kp = rng.uniform(1, 64, 10)
    info, g_pos, g_k = information_gain_grad(b, mu, kp)
    e = 1e-5  # m; the points are >= 0.2 of a cell (>= 1.4 m) from any cell edge
    fd_pos = np.zeros((10, 2))
    for t in range(10):
        for c in range(2):
            dp = np.zeros((10, 2))
            dp[t, c] = e
            fd_pos[t, c] = (information_gain(b, mu + dp, kp) - information_gain(b, mu - dp, kp)) / (
                2 * e
            )
    fd_k = np.zeros(10)
    for t in range(10):
        dk = np.zeros(10)
        dk[t] = 1e-4 * kp[t]
        fd_k[t] = (information_gain(b, mu, kp + dk) - information_gain(b, mu, kp - dk)) / (
            2 * dk[t]
        )
    # relative 1e-6 of the gradient's scale (central differences: O(e^2) truncation)
    np.testing.assert_allclose(g_pos, fd_pos, rtol=1e-6, atol=1e-6 * np.abs(fd_pos).max())
    np.testing.assert_allclose(g_k, fd_k, rtol=1e-6, atol=1e-6 * np.abs(fd_k).max())
    assert info > 0 and np.all(g_k > 0)


def test_more_readings_never_lose_information(prior):
    rng = np.random.default_rng(7)
    mu = interior_points(rng, X_NODES, Y_NODES, 6)
    i_few = information_gain(prior, mu[:3], 8.0)
    i_all = information_gain(prior, mu, 8.0)
    i_more_k = information_gain(prior, mu, 32.0)
    assert 0 < i_few < i_all < i_more_k


# -- an exact belief ---------------------------------------------------------------------------
def test_exact_belief_predicts_the_true_map_and_gains_nothing():
    x, y = np.linspace(-100, 100, 11), np.linspace(0, 150, 7)
    X, Y = np.meshgrid(x, y)
    # a bilinear field: the map's bicubic spline and the belief's bilinear rows agree on it
    f = lambda X, Y: 2.0 - 0.03 * X + 0.02 * Y + 4e-4 * X * Y  # noqa: E731
    cmap = ChannelMap(x, y, f(X, Y))
    b = MapBelief.from_channel_map(cmap, 1e-9, 30.0)
    rng = np.random.default_rng(8)
    pts = np.column_stack([rng.uniform(-100, 100, 200), rng.uniform(0, 150, 200)])
    np.testing.assert_allclose(b.offset_mean(pts), cmap.offset(pts[:, 0], pts[:, 1]), atol=1e-9)
    np.testing.assert_allclose(b.offset_std(pts), 0.0, atol=1e-9)
    mu = pts[:10]
    info, g_pos, g_k = information_gain_grad(b, mu, np.full(10, 16.0))
    assert 0 <= info < 1e-15 and np.abs(g_pos).max() < 1e-15 and np.abs(g_k).max() < 1e-15
    # a reading of the true offset leaves it exact
    b2 = update(b, pts[0], np.eye(2), float(cmap.offset(*pts[0])), 16)
    np.testing.assert_allclose(b2.offset_mean(pts), cmap.offset(pts[:, 0], pts[:, 1]), atol=1e-9)
    # any map is exact at its nodes
    o = rng.normal(0, 5, (7, 11))
    bo = MapBelief.from_channel_map(ChannelMap(x, y, o), 1e-9, 30.0)
    np.testing.assert_allclose(bo.offset_mean(bo.nodes), o.ravel(), atol=1e-12)


def test_expected_inverse_gain_is_the_lognormal_mean():
    rng = np.random.default_rng(9)
    b = MapBelief.prior(X_NODES, Y_NODES, STD, ELL, rng.normal(0, 4, 30))
    b, _ = absorb(b, *random_readings(rng, 5))
    pts = interior_points(rng, X_NODES, Y_NODES, 4, 0.0, 1.0)
    mu, sd = b.offset_mean(pts), b.offset_std(pts)
    t, wq = np.polynomial.hermite_e.hermegauss(80)  # E f(N(mu, sd^2)) by Gauss-Hermite
    want = [
        (wq * 10 ** (-(m + s * t) / 10)).sum() / math.sqrt(2 * math.pi)
        for m, s in zip(mu, sd, strict=True)
    ]
    np.testing.assert_allclose(expected_inverse_gain(b, pts), want, rtol=1e-12)


def test_position_xy_is_the_first_order_map_of_the_polar_covariance():
    rng = np.random.default_rng(10)
    m = np.array([120.0, 0.7, 1.0, 0.01])
    W = np.diag([4.0, 1e-3, 1.0, 1e-4])
    W[0, 1] = W[1, 0] = 0.01
    p, P = position_xy(m, W)
    np.testing.assert_allclose(p, [120 * math.cos(0.7), 120 * math.sin(0.7)], rtol=1e-15)
    e = 1e-6
    f = lambda r, a: np.array([r * math.cos(a), r * math.sin(a)])  # noqa: E731
    J = np.column_stack([(f(m[0] + e, m[1]) - f(m[0] - e, m[1])) / (2 * e),
                         (f(m[0], m[1] + e) - f(m[0], m[1] - e)) / (2 * e)])  # fmt: skip
    np.testing.assert_allclose(P, J @ W[:2, :2] @ J.T, rtol=1e-7)
    # Monte Carlo at small noise: the linearisation is the sample covariance to O(sigma)
    s = rng.multivariate_normal(m[:2], W[:2, :2] * 1e-4, 200_000)
    Pmc = np.cov(np.column_stack([s[:, 0] * np.cos(s[:, 1]), s[:, 0] * np.sin(s[:, 1])]).T)
    np.testing.assert_allclose(Pmc / 1e-4, P, rtol=0.02, atol=0.02 * np.abs(P).max())


def test_grids():
    x, y = map_grid((0, 95, -10, 10), 10.0)
    np.testing.assert_allclose(x, np.arange(0, 101, 10.0))
    np.testing.assert_allclose(y, [-10, 0, 10])
    cmap = ChannelMap([0, 50, 100], [-10, 10], [[0, 1, 2], [3, 4, 5]])
    b = MapBelief.on_grid((0, 100, -10, 10), 25.0, 2.0, 20.0, prior_map=cmap)
    assert b.shape == (2, 5) and b.n == 10
    np.testing.assert_allclose(b.mean.reshape(b.shape)[0, ::2], [0, 1, 2], atol=1e-12)
    z = MapBelief.on_grid((0, 100, -10, 10), 25.0, 2.0, 20.0)
    np.testing.assert_array_equal(z.mean, 0.0)
    np.testing.assert_allclose(z.node_std, 2.0)


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"map_prior_std_db": 0.0}, "map_prior_std_db"),
        ({"map_prior_std_db": -1.0}, "map_prior_std_db"),
        ({"map_length_scale": 0.0}, "map_length_scale"),
        ({"map_length_scale": -3.0}, "map_length_scale"),
        ({"map_length_scale": float("nan")}, "map_length_scale"),
        ({"x": [0.0, 0.0, 1.0]}, "x"),
        ({"y": [1.0]}, "y"),
        ({"prior_mean": np.zeros(7)}, "prior_mean"),
        ({"fold_every": 0}, "fold_every"),
    ],
)
def test_bad_prior_is_a_config_error_naming_the_field(kwargs, field):
    args = {"x": X_NODES, "y": Y_NODES, "map_prior_std_db": STD, "map_length_scale": ELL}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        MapBelief.prior(**args)


@pytest.mark.parametrize("spacing", [0.0, -5.0, float("inf")])
def test_bad_grid_spacing(spacing):
    with pytest.raises(ConfigError, match="field 'map_grid'"):
        map_grid((0, 100, 0, 100), spacing)
    with pytest.raises(ConfigError, match="field 'map_grid'"):
        MapBelief.on_grid((0, 100, 0, 100), spacing, 1.0, 10.0)


def test_bad_readings_and_points(prior):
    with pytest.raises(ConfigError, match="field 'snr_reading_std_db'"):
        update(prior, (10, 0), np.eye(2), 1.0, 4, 0.0)
    with pytest.raises(ConfigError, match="field 'snr_reading_std_db'"):
        information_gain(prior, [[10, 0]], 4, -1.0)
    with pytest.raises(ConfigError, match="field 'k'"):
        update(prior, (10, 0), np.eye(2), 1.0, 0)
    with pytest.raises(ConfigError, match="field 'p_hat'.*outside the map grid"):
        update(prior, (51.0, 0), np.eye(2), 1.0, 4)
    with pytest.raises(ConfigError, match="field 'positions'.*outside the map grid"):
        information_gain_grad(prior, [[10, 0], [10, -21]], [4, 4])
    with pytest.raises(ConfigError, match="field 'points'.*outside"):
        prior.offset_mean([[float("nan"), 0.0]])
    with pytest.raises(ConfigError, match="field 'P_pos'"):
        update(prior, (10, 0), np.eye(3), 1.0, 4)
    with pytest.raises(ConfigError, match="field 'z'"):
        update(prior, (10, 0), np.eye(2), float("inf"), 4)
    # a point outside by rounding only is clamped onto the edge
    assert prior.offset_mean([[50.0 + 1e-13, 20.0]])[0] == 0.0


def test_direct_construction_is_refused():
    with pytest.raises(ConfigError, match="field 'MapBelief'"):
        MapBelief(X_NODES, Y_NODES, 1.0, 1.0, np.zeros(30), np.zeros(30))
