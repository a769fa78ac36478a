"""Acceptance: the paper's Table 1 and Fig. 3 through the shipped experiment files."""

import numpy as np
import pytest

from scc_opt import load_experiment, run_experiment, summarize


@pytest.fixture(scope="module")
def table():
    exp = load_experiment("paper-table")
    assert len(exp.seeds) == 20 and exp.steps == 628
    s = summarize(exp, run_experiment(exp, workers=2))
    return {r["planner"]: r for r in s["rows"]}


def test_aif_sensing_cost_within_1_percent(table):
    assert abs(table["aif-one-step"]["sensing_cost"]["mean"] / -5.23e3 - 1) < 0.01


def test_aif_control_cost_within_factor_1_5(table):
    c = table["aif-one-step"]["control_cost"]["mean"]
    assert 3.74e3 / 1.5 <= c <= 3.74e3 * 1.5


def test_greedy_at_least_10x_aif(table):
    assert (
        table["greedy"]["control_cost"]["mean"]
        >= 10 * table["aif-one-step"]["control_cost"]["mean"]
    )


def test_aif_uses_32_subcarriers(table):
    assert table["aif-one-step"]["mean_subcarriers"] == 32


def test_alpha_sweep_matches_fig3():
    exp = load_experiment("paper-alpha-sweep")
    rows = summarize(exp, run_experiment(exp, workers=2))["rows"]
    rows.sort(key=lambda r: r["params"]["alpha"])
    assert [r["mean_subcarriers"] for r in rows] == [64, 32, 10, 3]
    cc = np.array([r["control_cost"]["mean"] for r in rows])
    assert np.all(np.diff(cc) > 0)
