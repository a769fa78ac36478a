"""Every shipped experiment reproduces the numbers pinned before the planning redesign.

The snapshot (``tests/data/regression_snapshot.json``) was written by
``tests/data/make_regression_snapshot.py`` from the tree as it stood before the planning
package was split (2 seeds x 30 steps of each shipped experiment). The split itself kept
every cost to 1e-12 relative. Since then the control QP's default backend is the exact
condensed solve (DAQP / Cholesky) with a KKT certificate instead of Clarabel at tol 1e-8,
which moves the shipped (unconstrained) experiments by at most 7e-11 relative (measured):
costs must agree to 1e-9 relative, statuses exactly.

``tests/data/pre_channel_snapshot.json`` was written by the same generator from the tree
just before the position-dependent channel landed (commit f39627e): with the default
constant channel every shipped experiment must give the same numbers to 1e-12 relative.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"
SNAP = json.loads((DATA / "regression_snapshot.json").read_text())
PRE_CHANNEL = json.loads((DATA / "pre_channel_snapshot.json").read_text())


def _generator():
    spec = importlib.util.spec_from_file_location(
        "make_regression_snapshot", DATA / "make_regression_snapshot.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def current():
    # only the experiments the files pin (the others would run for nothing)
    return _generator().snapshot(set(SNAP["experiments"]) | set(PRE_CHANNEL["experiments"]))


def _assert_same_runs(got, want, rtol):
    assert [(r["row"], r["seed"]) for r in got] == [(r["row"], r["seed"]) for r in want]
    for g, w in zip(got, want, strict=True):
        for metric in ("control_cost", "sensing_cost", "total_cost", "mean_subcarriers"):
            np.testing.assert_allclose(
                g[metric], w[metric], rtol=rtol, atol=0, err_msg=f"{g['row']} seed {g['seed']}"
            )
        assert g["status_counts"] == w["status_counts"], g["row"]


@pytest.mark.parametrize("experiment", sorted(SNAP["experiments"]))
def test_experiment_matches_snapshot(current, experiment):
    _assert_same_runs(current["experiments"][experiment], SNAP["experiments"][experiment], 1e-9)


@pytest.mark.parametrize("experiment", sorted(PRE_CHANNEL["experiments"]))
def test_constant_channel_reproduces_the_numbers_from_before_the_channel(current, experiment):
    want = PRE_CHANNEL["experiments"][experiment]
    _assert_same_runs(current["experiments"][experiment], want, 1e-12)
