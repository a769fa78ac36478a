r"""Filter consistency statistics of finished runs: NEES and NIS (design.md, "Inference").

:func:`nees_nis` re-runs the closed loop's Kalman filter offline over a batch of runs of one
scenario (the same inputs, subcarriers and measurements, the filter's ``R(k, m^-)`` at its
predicted mean, optionally scaled by ``r_scale``) and returns, per run and step,

- the normalised estimation error squared of the posterior mean against the true state,
  ``(x_{t+1} - m_{t+1})' W_{t+1}^{-1} (x_{t+1} - m_{t+1})`` (chi-square, 4 dof, for a
  consistent filter), and
- the normalised innovation squared ``r' S^{-1} r`` of the measurement ``y_{t+1}`` (2 dof).

With ``r_scale = 1`` the posterior means are the runs' own (to rounding: the batch is
evaluated in another order). A scaled ``R`` is the mis-specified filter a consistency test
must reject. :func:`consistency_bounds` gives Bar-Shalom's two-sided chi-square bounds.
Lost or gated steps (no update) are not supported here: it is a check of the fault-free
filter.
"""

from __future__ import annotations

import numpy as np

from ..model import Scenario
from .single import Run

__all__ = ["nees_nis", "consistency_bounds"]


def nees_nis(
    scenario: Scenario, runs: list[Run], r_scale: float = 1.0, r_at_true_state: bool = False
):
    """``(nees, nis, means)``: NEES and NIS, each (n_runs, T), and the re-filtered posterior
    means (n_runs, T + 1, 4), of ``runs`` (equal length, all of ``scenario``, no dropped or
    gated step) with the filter's ``R`` times ``r_scale``. ``r_at_true_state`` evaluates a
    varying channel's ``R`` at the true state instead of the predicted mean (the filter that
    knows the SNR each measurement met: the reference against which the closed loop's
    mismatch is measured)."""
    if any(r.dropped.any() or r.gated.any() for r in runs):
        raise ValueError("nees_nis checks the fault-free filter: a run has a lost or gated step")
    dyn, sens = scenario.dynamics, scenario.sensing
    A, B, C, Q = dyn.A, dyn.B, dyn.C, dyn.Q
    x = np.stack([r.x for r in runs])  # (n, T+1, 4)
    u = np.stack([r.u for r in runs])
    k = np.stack([r.k for r in runs])
    y = np.stack([r.y for r in runs])
    n, T = k.shape
    m = np.empty((n, T + 1, 4))
    m[:, 0] = np.stack([r.means[0] for r in runs])
    W = np.stack([r.covs[0] for r in runs])
    nees, nis = np.empty((n, T)), np.empty((n, T))
    for t in range(T):
        mp = m[:, t] @ A.T + u[:, t] @ B.T
        Wp = A @ W @ A.T + Q
        Wp = 0.5 * (Wp + np.swapaxes(Wp, 1, 2))
        at = (x[:, t + 1] if r_at_true_state else mp) if sens.varying else None
        sr2, st2 = sens.variances(k[:, t], at)
        Rv = np.empty((n, 2))
        Rv[:, 0], Rv[:, 1] = sr2, st2
        Rv *= r_scale
        WC = Wp @ C.T  # (n, 4, 2)
        S = C @ WC
        S[:, 0, 0] += Rv[:, 0]
        S[:, 1, 1] += Rv[:, 1]
        r = y[:, t] - mp @ C.T
        Si = np.linalg.inv(S)
        nis[:, t] = np.einsum("ni,nij,nj->n", r, Si, r)
        K = WC @ Si
        m[:, t + 1] = mp + np.einsum("nij,nj->ni", K, r)
        IKC = np.eye(4) - K @ C
        W = IKC @ Wp @ np.swapaxes(IKC, 1, 2) + (K * Rv[:, None, :]) @ np.swapaxes(K, 1, 2)
        W = 0.5 * (W + np.swapaxes(W, 1, 2))
        e = x[:, t + 1] - m[:, t + 1]
        nees[:, t] = np.einsum("ni,ni->n", e, np.linalg.solve(W, e[..., None])[..., 0])
    return nees, nis, m


def consistency_bounds(dof: int, n: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` bounds of the mean of ``n`` independent chi-square(``dof``) values:
    ``chi2.ppf((1 -+ prob) / 2, n dof) / n`` (Bar-Shalom et al., "Estimation with
    Applications to Tracking and Navigation", sec. 5.4)."""
    from scipy.stats import chi2

    lo, hi = chi2.ppf([(1 - prob) / 2, (1 + prob) / 2], n * dof) / n
    return float(lo), float(hi)
