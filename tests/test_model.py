import math

import numpy as np
import pytest

from scc_opt import ConfigError, Dynamics, GoalPrior, Scenario, SensingModel, load_scenario


@pytest.mark.parametrize("alpha, k_expected", [(1e-4, 64), (1e-3, 32), (1e-2, 10), (1e-1, 3)])
def test_k_star_matches_paper_fig3(alpha, k_expected):
    sc = load_scenario("paper", alpha=alpha)
    assert sc.k_star() == k_expected
    # continuous minimiser of alpha k^2 - 2 beta log k is sqrt(beta/alpha); k* is next to it
    kc = math.sqrt(sc.goal.beta / alpha)
    assert abs(k_expected - min(kc, sc.sensing.K)) <= 1.0


def test_crlb_variance_and_sensing_cost_from_the_formula(paper):
    c, B, K, gamma = 3e8, 200e6, 64, 10.0
    for k in (1, 7, 32, 64):
        sr2 = c**2 / (8 * math.pi**2 * gamma * (k / K) ** 2 * B**2)
        np.testing.assert_allclose(paper.sensing.sigma_r2(k), sr2, rtol=1e-12)
        R = np.diag([sr2, math.radians(5.0) ** 2])
        js = 1e-3 * k**2 + math.log(np.linalg.det(R))
        np.testing.assert_allclose(paper.sensing_cost(k), js, rtol=1e-12)
    # the paper's AIF sensing cost over 628 steps is -5.23e3
    assert abs(628 * paper.sensing_cost(32) / -5.23e3 - 1) < 1e-3


def test_info_coeff_is_inverse_variance_per_k_squared(paper):
    s = paper.sensing
    for k in (1.0, 3.5, 64.0):
        np.testing.assert_allclose(1.0 / s.sigma_r2(k), s.info_coeff() * k**2, rtol=1e-12)


def test_dynamics_matrices():
    d = Dynamics(dt=0.1)
    x = np.array([1.0, 2.0, 3.0, 4.0])
    u = np.array([0.5, -1.0])
    # constant acceleration: p + v dt + a dt^2/2, v + a dt
    expect = np.array([1 + 0.3 + 0.5 * 0.01 * 0.5, 2 + 0.4 - 0.5 * 0.01, 3 + 0.05, 4 - 0.1])
    np.testing.assert_allclose(d.A @ x + d.B @ u, expect, rtol=1e-12)
    np.testing.assert_array_equal(d.C @ x, x[:2])


def test_paper_scenarios_differ_only_in_offset():
    a, b = Scenario.paper(), Scenario.paper_as_written()
    assert a.trajectory.rho_offset == 100.0 and b.trajectory.rho_offset == 50.0
    np.testing.assert_allclose(a.desired(0), [100, 0, 5, 0.1])
    np.testing.assert_allclose(
        a.desired(10), [5 * math.sin(0.5) + 100, 0.1, 5 * math.cos(0.5), 0.1]
    )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"Q": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "Q"),
        ({"Q": [1, 1, 1]}, "Q"),
        ({"Q_goal": [1, 1, 0, 1]}, "Q_goal"),
        ({"R_goal": [[1, 2], [0, 1]]}, "R_goal"),
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": -1e-3}, "alpha"),
        ({"beta": float("nan")}, "beta"),
        ({"K": 0}, "K"),
        ({"K": 2.5}, "K"),
        ({"dt": 0}, "dt"),
        ({"steps": 0}, "steps"),
        ({"snr": "high"}, "snr"),
        ({"x0": [1, 2, 3]}, "x0"),
    ],
)
def test_invalid_scenario_values_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=f"field '{field}'") as exc:
        load_scenario("paper", **kwargs)
    assert exc.value.field == field


def test_unknown_override_and_scenario_name():
    with pytest.raises(ConfigError, match="unknown scenario key"):
        load_scenario("paper", alpah=1e-3)
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("papr")


def test_k_outside_range_is_rejected(paper):
    for k in (0, 65, -3, float("nan")):
        with pytest.raises(ConfigError, match="1..64"):
            paper.sensing.R(k)


def test_scenario_toml(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('base = "paper-as-written"\nalpha = 0.01\nQ = [0.02, 0.001, 0.02, 0.001]\n')
    sc = load_scenario(p)
    assert sc.name == "s" and sc.goal.alpha == 0.01 and sc.trajectory.rho_offset == 50
    np.testing.assert_allclose(np.diag(sc.dynamics.Q), [0.02, 0.001, 0.02, 0.001])
    np.testing.assert_allclose(sc.W0, sc.dynamics.Q)  # documented default W0 = Q follows Q
    p.write_text("alpha = 0.01\nsnrr = 3\n")
    with pytest.raises(ConfigError, match="field 'snrr'"):
        load_scenario(p)
    p.write_text("alpha = = 1\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_scenario(p)


def test_arrays_are_read_only(paper):
    with pytest.raises(ValueError):
        paper.dynamics.Q[0, 0] = 5.0
    with pytest.raises(AttributeError):
        paper.goal.alpha = 3.0


def test_direct_construction_validates():
    with pytest.raises(ConfigError, match="field 'K'"):
        SensingModel(K=-1)
    with pytest.raises(ConfigError, match="field 'alpha'"):
        GoalPrior(alpha=0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"alpha": 1e308}, "alpha"),
        ({"snr": 1e308}, "snr"),
        ({"snr": 5e-324}, "snr"),
        ({"bandwidth_hz": 1e308}, "bandwidth_hz"),
        ({"sigma_theta_deg": 1e308}, "sigma_theta_deg"),
        ({"sigma_theta_deg": 5e-324}, "sigma_theta_deg"),
        ({"Q": [1e308, 1, 1, 1]}, "Q"),
        ({"Q": [1e-300] * 4}, "Q"),
        ({"W0": [1e200] * 4}, "W0"),
        ({"K": 2**63}, "K"),
        ({"K": 1e9}, "K"),
        ({"steps": 10**12}, "steps"),
        # in range one by one, but the ranging variance underflows: caught when built
        ({"snr": 1e40, "bandwidth_hz": 1e30}, "snr"),
        # in range one by one, but the sensing cost alpha k^2 overflows
        ({"alpha": 1e48, "K": 60000}, "alpha"),
        # a control cost beyond 1e50 at the initial state
        ({"x0": [1e40, 0, 0, 0], "Q_goal": [1e30] * 4}, "x0"),
    ],
)
def test_numerical_overflow_is_an_input_error_when_built(kwargs, field):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way to the error
        with pytest.raises(ConfigError, match=f"field '{field}'"):
            load_scenario("paper", **kwargs)


def test_scenario_limits_are_inclusive():
    from scc_opt.core.validation import MAX_K, MAX_STEPS

    sc = load_scenario("paper", K=MAX_K, steps=MAX_STEPS, alpha=1e-12)
    assert sc.sensing.K == MAX_K and sc.steps == MAX_STEPS
    assert sc.k_star() == MAX_K  # sqrt(beta / alpha) = 1e6 > K: all of them


@pytest.mark.parametrize("base", [[1], 1, True, {"a": 1}, "papr"])
def test_scenario_file_base_must_be_a_name(tmp_path, base):
    import json

    p = tmp_path / "s.toml"
    p.write_text(f"base = {json.dumps(base)}\n".replace("True", "true").replace(": ", " = "))
    if isinstance(base, dict):
        p.write_text("base = { a = 1 }\n")
    with pytest.raises(ConfigError, match="field 'base'"):
        load_scenario(p)
