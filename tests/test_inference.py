import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from scc_opt import Belief, ConfigError, Scenario, free_energy, gaussian_vfe, predict, update
from scc_opt.inference import measurement_update, posterior_covariance, selected_rows

from .conftest import random_spd


@pytest.mark.parametrize("k", [1, 10, 32, 64])
def test_covariance_converges_to_dare(paper, k):
    d, s = paper.dynamics, paper.sensing
    A, C, Q, R = d.A, d.C, d.Q, s.R(k)
    W = np.eye(4)
    m = np.zeros(4)
    for _ in range(3000):
        mp, Wp = predict(m, W, A, d.B, np.zeros(2), Q)
        m, W, _ = update(mp, Wp, C, R, C @ mp)
    P_prior = solve_discrete_are(A.T, C.T, Q, R)  # steady-state prior covariance
    P_post = P_prior - P_prior @ C.T @ np.linalg.solve(C @ P_prior @ C.T + R, C @ P_prior)
    np.testing.assert_allclose(W, P_post, rtol=1e-8, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(W) > 0)


def test_joseph_update_equals_information_form(paper):
    rng = np.random.default_rng(1)
    d, s = paper.dynamics, paper.sensing
    for _ in range(20):
        Wp = random_spd(rng, 4)
        mp = rng.standard_normal(4)
        y = rng.standard_normal(2)
        R = s.R(int(rng.integers(1, 65)))
        m, W, _ = update(mp, Wp, d.C, R, y)
        W_info = posterior_covariance(Wp, d.C, R)
        m_info = W_info @ (d.C.T @ np.linalg.solve(R, y) + np.linalg.solve(Wp, mp))
        np.testing.assert_allclose(W, W_info, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(m, m_info, rtol=1e-8, atol=1e-10)
        np.testing.assert_array_equal(W, W.T)


def test_vfe_is_minimised_by_the_posterior(paper):
    rng = np.random.default_rng(2)
    d, s = paper.dynamics, paper.sensing
    for _ in range(10):
        Wp = random_spd(rng, 4)
        mp = rng.standard_normal(4)
        y = d.C @ mp + rng.standard_normal(2)
        R = s.R(16)
        m, W, F = update(mp, Wp, d.C, R, y)
        np.testing.assert_allclose(F, gaussian_vfe(mp, Wp, d.C, R, y), rtol=1e-10)
        np.testing.assert_allclose(free_energy(m, W, mp, Wp, d.C, R, y), F, rtol=1e-9)
        for _ in range(10):
            dm = 0.1 * rng.standard_normal(4)
            L = np.eye(4) + 0.1 * rng.standard_normal((4, 4))
            assert free_energy(m + dm, W, mp, Wp, d.C, R, y) > F
            assert free_energy(m, L @ W @ L.T, mp, Wp, d.C, R, y) > F - 1e-12


def test_belief_validates_shapes():
    with pytest.raises(ConfigError, match="belief"):
        Belief(np.zeros(4), np.eye(3))
    with pytest.raises(ConfigError, match="finite"):
        Belief(np.array([0, 0, np.nan, 0]), np.eye(4))


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(1, 64),
    scale=st.floats(1e-4, 1e2),
)
def test_update_keeps_covariance_spd_and_lowers_uncertainty(seed, k, scale):
    paper = Scenario.paper()
    rng = np.random.default_rng(seed)
    d = paper.dynamics
    Wp = random_spd(rng, 4, scale=scale, cond=1e6)
    mp = rng.standard_normal(4) * 10
    y = d.C @ mp + rng.standard_normal(2)
    m, W, F = update(mp, Wp, d.C, paper.sensing.R(k), y)
    np.testing.assert_array_equal(W, W.T)
    assert np.linalg.eigvalsh(W).min() > 0
    # conditioning never increases uncertainty: W <= W- in the Loewner order
    assert np.linalg.eigvalsh(Wp - W).min() > -1e-9 * scale
    assert np.isfinite(F)


@pytest.mark.parametrize(
    "mean, cov, pattern",
    [
        (np.zeros(3), np.eye(3), r"mean \(4,\) and cov \(4, 4\)"),
        (np.zeros(5), np.eye(5), r"mean \(4,\)"),
        (np.zeros((4, 1)), np.eye(4), r"mean \(4,\)"),
        (np.zeros(4), np.eye(4)[:, :3], r"cov \(4, 4\)"),
        (np.zeros(4), np.diag([1.0, 1.0, np.inf, 1.0]), "finite"),
        (np.full(4, 1e308), np.eye(4), r"\|x\| <= 1e\+50"),
        (np.zeros(4), 1e300 * np.eye(4), r"\|x\| <= 1e\+50"),
        (np.zeros(4), -np.eye(4), "positive-definite"),
        (np.zeros(4), np.zeros((4, 4)), "positive-definite"),
        (np.zeros(4), np.diag([1.0, 1.0, 1.0, -1e-9]), "positive-definite"),
        (np.zeros(4), np.eye(4) + np.triu(np.full((4, 4), 0.1), 1), "symmetric"),
        (np.zeros(4, dtype=bool), np.eye(4), "numbers"),
        (np.array(["0"] * 4), np.eye(4), "numbers"),
    ],
)
def test_belief_is_validated(mean, cov, pattern):
    with pytest.raises(ConfigError, match=f"field 'belief'.*{pattern}"):
        Belief(mean, cov)


def test_belief_symmetrises_within_tolerance_exactly_as_before():
    rng = np.random.default_rng(4)
    cov = random_spd(rng, 4)
    bumped = cov.copy()
    bumped[1, 2] += 1e-12 * np.abs(cov).max()  # inside SYMMETRY_RTOL = 1e-10
    b = Belief(rng.standard_normal(4), bumped)
    np.testing.assert_array_equal(b.cov, 0.5 * (bumped + bumped.T))
    assert not b.cov.flags.writeable and not b.mean.flags.writeable
    tiny = 1e-30 * cov  # scale does not matter: the tolerance is relative
    np.testing.assert_array_equal(Belief(np.zeros(4), tiny).cov, tiny)


@pytest.mark.parametrize("rows", [(0, 1), (1, 3), (2, 0)])
def test_structured_update_equals_the_general_update(paper, rows):
    """update_selected (C a row selection, R diagonal) against update with C and R as
    matrices, on random beliefs: the same Joseph form, so equal to rounding."""
    from scc_opt.inference import selected_rows, update_selected

    rng = np.random.default_rng(7)
    C = np.zeros((2, 4))
    C[0, rows[0]] = C[1, rows[1]] = 1.0
    assert selected_rows(C) == rows
    for _ in range(25):
        Wp = random_spd(rng, 4) * 10.0 ** rng.uniform(-4, 4)
        mp = rng.standard_normal(4) * 100
        y = C @ mp + rng.standard_normal(2)
        r_var = 10.0 ** rng.uniform(-4, 2, size=2)
        m, W, F = update_selected(mp, Wp, rows, r_var, y)
        m0, W0, F0 = update(mp, Wp, C, np.diag(r_var), y)
        scale = np.abs(W0).max()
        np.testing.assert_allclose(m, m0, rtol=1e-12, atol=1e-12 * np.abs(m0).max())
        np.testing.assert_allclose(W, W0, rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(F, F0, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(W, W.T)
        assert np.all(np.linalg.eigvalsh(W) > 0)


def test_selected_rows_refuses_a_general_measurement_matrix():
    from scc_opt.inference import selected_rows

    assert selected_rows(np.array([[1.0, 0, 0, 0], [0, 0.5, 0, 0]])) is None
    assert selected_rows(np.array([[1.0, 1.0, 0, 0], [0, 1.0, 0, 0]])) is None
    assert selected_rows(np.eye(4)[[3, 1]]) == (3, 1)


def test_structured_update_raises_on_a_non_pd_innovation():
    from scc_opt.inference import update_selected

    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        update_selected(np.zeros(4), -np.eye(4), (0, 1), np.array([1e-3, 1e-3]), np.zeros(2))


def test_measurement_update_with_other_than_two_selected_states_is_the_general_update():
    """C reading three states (unit rows): the structured update is for two, so the
    general one runs, and the result equals update() with R = diag(r_var)."""
    rng = np.random.default_rng(5)
    C = np.eye(4)[[0, 1, 3]]
    A = rng.standard_normal((4, 4))
    W = A @ A.T + np.eye(4)
    m, y, r_var = rng.standard_normal(4), rng.standard_normal(3), np.array([0.5, 2.0, 1.5])
    rows = selected_rows(C)
    assert rows == (0, 1, 3)
    got = measurement_update(m, W, C, rows, r_var, y)
    want = update(m, W, C, np.diag(r_var), y)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-13)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-13)
    assert got[2] == pytest.approx(want[2], rel=1e-13)
