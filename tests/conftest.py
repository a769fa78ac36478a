import numpy as np
import pytest

from scc_opt import Scenario


@pytest.fixture
def paper():
    return Scenario.paper()


def default_sigint():
    """``preexec_fn`` for a child sent Ctrl-C: it starts with SIGINT's default action, as from
    a terminal, even where the test runner ignores SIGINT (a background job of a shell
    without job control), which Python would keep, never raising KeyboardInterrupt."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0, cond: float = 1e3):
    """A random SPD matrix with eigenvalues in [scale/cond, scale]."""
    Qm, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = scale * np.exp(rng.uniform(np.log(1.0 / cond), 0.0, n))
    M = Qm @ np.diag(lam) @ Qm.T
    return 0.5 * (M + M.T)


def random_belief(rng: np.random.Generator, scenario: Scenario, step: int):
    """A random belief near the desired trajectory at ``step``."""
    from scc_opt import Belief

    m = scenario.desired(step) + rng.normal(0, [3.0, 0.1, 1.0, 0.05])
    return Belief(m, random_spd(rng, 4, scale=rng.uniform(1e-3, 1.0)))


# -- hypothesis profiles ---------------------------------------------------------------------
# "ci" (default): derandomized, so that every run draws the same examples; "dev": a longer,
# randomized search, selected with HYPOTHESIS_PROFILE=dev (see README, "Tests").
import os  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

_SLOW_OK = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large]
settings.register_profile(
    "ci", derandomize=True, database=None, deadline=None, suppress_health_check=_SLOW_OK
)
settings.register_profile("dev", deadline=None, suppress_health_check=_SLOW_OK)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
