"""The validation layer: bool is not a number, finiteness, ranges, matrices, limits."""

import numpy as np
import pytest

from scc_opt import ConfigError
from scc_opt.core.validation import (
    MAX_CONDITION,
    MAX_INT,
    MAX_MAGNITUDE,
    MIN_POSITIVE,
    SYMMETRY_RTOL,
    as_finite,
    as_int,
    as_name,
    as_path,
    as_pd_matrix,
    as_positive,
    as_vector,
    fmt_limit,
)


@pytest.mark.parametrize("value", [True, False, np.bool_(True)])
def test_bool_is_not_a_number(value):
    for fn in (as_finite, as_positive, as_int):
        with pytest.raises(ConfigError, match="field 'f'"):
            fn("f", value)


@pytest.mark.parametrize(
    "value",
    [
        [True, True, True, True],
        [1.0, 1.0, False, 1.0],
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, True, 0], [0, 0, 0, 1]],
        np.ones(4, dtype=bool),
        ["1", "1", "1", "1"],
        [1, 1, None, 1],
        [1, 1, {"a": 1}, 1],
        [[1, 0], [0, 1, 2]],
    ],
)
def test_matrices_and_vectors_refuse_non_numbers(value):
    with pytest.raises(ConfigError, match="field 'Q': expected") as exc:
        as_pd_matrix("Q", value, 4)
    if "True" in repr(value) or "False" in repr(value):
        assert "true/false is not a number" in str(exc.value)
    if np.asarray(value, dtype=object).size == 4:
        with pytest.raises(ConfigError, match="field 'x0'"):
            as_vector("x0", value, 4)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, 1e308, -2e50, 10**400])
def test_numbers_are_finite_and_bounded(value):
    with pytest.raises(ConfigError, match="field 'v'"):
        as_finite("v", value)


def test_bounds_are_inclusive():
    assert as_finite("v", MAX_MAGNITUDE) == MAX_MAGNITUDE
    assert as_finite("v", -MAX_MAGNITUDE) == -MAX_MAGNITUDE
    assert as_positive("v", MIN_POSITIVE) == MIN_POSITIVE
    with pytest.raises(ConfigError, match="underflow"):
        as_positive("v", MIN_POSITIVE / 2)
    with pytest.raises(ConfigError, match="underflow"):
        as_positive("v", 5e-324)
    assert as_positive("v", 0.0, allow_zero=True) == 0.0


@pytest.mark.parametrize(
    "value, kwargs, ok",
    [
        (3, {}, True),
        (3.0, {}, True),
        (3.5, {}, False),
        (float("nan"), {}, False),
        (float("inf"), {}, False),
        (MAX_INT, {}, True),
        (MAX_INT + 1, {}, False),
        (2**63, {}, False),
        (-MAX_INT - 1, {}, False),
        (10**6, {"maximum": 10**6}, True),
        (10**6 + 1, {"maximum": 10**6}, False),
        (0, {"minimum": 1}, False),
        ("3", {}, False),
    ],
)
def test_integers(value, kwargs, ok):
    if ok:
        assert as_int("n", value, **kwargs) == int(value)
    else:
        with pytest.raises(ConfigError, match="field 'n'"):
            as_int("n", value, **kwargs)


def test_limit_messages_read_like_the_readme():
    assert fmt_limit(10**6) == "10**6"
    assert fmt_limit(2**31 - 1) == "2**31 - 1"
    assert fmt_limit(2**16) == "2**16"
    assert fmt_limit(500) == "500"
    with pytest.raises(ConfigError, match=r"expected an integer <= 10\*\*6, got 1000000000000"):
        as_int("steps", 10**12, maximum=10**6)


def test_symmetry_tolerance_and_symmetrisation():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((4, 4))
    S = M @ M.T + 4 * np.eye(4)
    scale = np.abs(S).max()
    inside = S.copy()
    inside[0, 1] += 0.5 * SYMMETRY_RTOL * scale
    out = as_pd_matrix("W", inside, 4)
    np.testing.assert_array_equal(out, 0.5 * (inside + inside.T))
    np.testing.assert_array_equal(out, out.T)
    outside = S.copy()
    outside[0, 1] += 2 * SYMMETRY_RTOL * scale
    with pytest.raises(ConfigError, match="field 'W': expected a symmetric matrix"):
        as_pd_matrix("W", outside, 4)


@pytest.mark.parametrize(
    "diag, pattern",
    [
        ([1, 1, -1, 1], "positive-definite"),
        ([1, 1, 0, 1], "positive-definite"),
        ([1e-300] * 4, "underflow"),
        ([1, 1, 1, 1e308], r"\|x\| <= 1e\+50"),
        ([1, 1, 1, 2 * MAX_CONDITION], "condition number"),
    ],
)
def test_pd_matrix_limits(diag, pattern):
    with pytest.raises(ConfigError, match=pattern):
        as_pd_matrix("Q", diag, 4)


def test_condition_just_above_the_limit_is_shown_with_enough_digits():
    # cond = MAX_CONDITION (1 + 1e-13), which reads '1e+12' to 3 digits
    top = 1e40 * (1 + 1e-13)
    with pytest.raises(ConfigError, match=r"<= 1e\+12, got 1000000000000\.\d+ "):
        as_pd_matrix("Q_goal", [top, top, 1e28, 1e28], 4)
    with pytest.raises(ConfigError, match=r"<= 1e\+12, got 2e\+12 "):  # 3 digits suffice
        as_pd_matrix("Q_goal", [1, 1, 1, 2 * MAX_CONDITION], 4)


def test_condition_limit_is_inclusive():
    Q = as_pd_matrix("Q", [1, 1, 1, MAX_CONDITION], 4)
    assert Q[3, 3] == MAX_CONDITION
    with pytest.raises(ValueError):
        Q[0, 0] = 2.0  # read-only


@pytest.mark.parametrize("value", ["a\0b", "", 5, ["x"], "n" * 256])
def test_paths(value):
    with pytest.raises(ConfigError, match="field 'p'"):
        as_path("p", value)


@pytest.mark.parametrize("name", ["..", ".", "a/b", "../x", "a\\b", "tab\there", ""])
def test_plain_names(name):
    with pytest.raises(ConfigError, match="field 'name'"):
        as_name("name", name)
    assert as_name("name", "paper-table_2.x") == "paper-table_2.x"
