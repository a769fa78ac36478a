"""The record of a finished closed-loop run, shared by the single-UAV and the fleet loops.

design.md, section "Simulation". :class:`RunRecord` holds what every run has (per-step
arrays indexed by step ``t = 0 .. T-1``, states by ``t = 0 .. T``) and the numbers an
experiment reads from it; :class:`~scc_opt.simulation.single.Run` adds the SNR met,
:class:`~scc_opt.simulation.fleet.FleetRun` the UAVs' names, the slot budget and the
bounds. A fleet's arrays carry a UAV axis after the step axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RunRecord", "batch_control_costs", "tracking_errors", "TRACKING_METRICS"]


@dataclass(frozen=True, eq=False)
class RunRecord:
    """What every finished run records. Arrays are indexed by step; ``T`` = steps.

    Attributes
    ----------
    planner : str
    seed : int
    x, means : (T+1, [M,] 4) true states and belief means; ``covs`` (T+1, [M,] 4, 4).
    y : (T, [M,] 2) measurements ``y_1..y_T`` (NaN where a fleet skipped one).
    u : (T, [M,] 2) applied inputs; ``k`` (T, [M]) subcarriers of ``y_1..y_T``.
    control_costs, sensing_costs, vfe : (T, [M]) per-step costs and free energy.
    plan_times, solve_times : (T,) wall time of ``plan()`` and of its solver calls (s).
    statuses : (T,) plan statuses; ``gaps`` (T,), ``nodes`` (T,) of integer planners.
    """

    planner: str
    seed: int
    x: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    y: np.ndarray
    u: np.ndarray
    k: np.ndarray
    control_costs: np.ndarray
    sensing_costs: np.ndarray
    vfe: np.ndarray
    plan_times: np.ndarray
    solve_times: np.ndarray
    statuses: np.ndarray
    gaps: np.ndarray
    nodes: np.ndarray

    @property
    def steps(self) -> int:
        """``T``, the number of closed-loop steps."""
        return int(self.k.shape[0])

    @property
    def control_cost(self) -> float:
        """``sum_t J_c`` (over the UAVs too, for a fleet)."""
        return float(self.control_costs.sum())

    @property
    def sensing_cost(self) -> float:
        """``sum_t J_s`` (over the UAVs too, for a fleet)."""
        return float(self.sensing_costs.sum())

    @property
    def total_cost(self) -> float:
        """``J = sum_t (J_c + J_s)``."""
        return self.control_cost + self.sensing_cost

    @property
    def mean_subcarriers(self) -> float:
        """Mean ``k`` per measurement (per UAV and slot, skips counting 0, for a fleet)."""
        return float(self.k.mean())

    def status_counts(self) -> dict[str, int]:
        """``{status: steps}`` of the plans."""
        vals, counts = np.unique(self.statuses, return_counts=True)
        return {str(v): int(c) for v, c in zip(vals, counts, strict=True)}

    def numbers(self) -> dict:
        """The numbers an experiment keeps of every run: the three costs,
        ``mean_subcarriers``, ``plan_times``, ``solve_times``, ``status_counts``,
        ``gap_max`` (NaN where no plan had a gap) and ``nodes_mean``."""
        return {
            "control_cost": self.control_cost,
            "sensing_cost": self.sensing_cost,
            "total_cost": self.total_cost,
            "mean_subcarriers": self.mean_subcarriers,
            "plan_times": self.plan_times,
            "solve_times": self.solve_times,
            "status_counts": self.status_counts(),
            "gap_max": float(np.nanmax(self.gaps)) if np.any(np.isfinite(self.gaps)) else math.nan,
            "nodes_mean": float(self.nodes.mean()),
        }


def batch_control_costs(err: np.ndarray, u: np.ndarray, Qg, Rg) -> np.ndarray:
    """``J_c = err' Q_goal err + u' R_goal u`` per row of ``err`` (T, 4) and ``u`` (T, 2)
    (shared by the single-UAV and the fleet loops, so their numbers agree bit for bit)."""
    return np.einsum("ti,ij,tj->t", err, Qg, err) + np.einsum("ti,ij,tj->t", u, Rg, u)


#: The tracking user's metrics of a run (:func:`tracking_errors`), RMS over steps 1..T.
TRACKING_METRICS = ("rms_estimation_m", "rms_range_m", "rms_azimuth_rad", "rms_arc_m")


def tracking_errors(x: np.ndarray, means: np.ndarray, x_des: np.ndarray) -> dict[str, float]:
    r"""The estimation and tracking errors of a run, RMS over the steps ``t = 1..T``.

    Parameters
    ----------
    x, means, x_des : ndarray, shape (T+1, [M,] 4)
        True states, belief means (the posterior after ``y_t``) and the desired trajectory
        (a fleet's carry a UAV axis; the RMS is then over UAVs and steps).

    Returns
    -------
    dict
        ``rms_estimation_m``: the distance between the positions of the mean and of the true
        state, :math:`|p(m_t) - p(x_t)|` with :math:`p = (\rho\cos\psi, \rho\sin\psi)`;
        ``rms_range_m``: :math:`\rho_t - \rho^{des}_t`; ``rms_azimuth_rad``:
        :math:`\psi_t - \psi^{des}_t` (not wrapped: a UAV a lap behind is :math:`2\pi` off);
        ``rms_arc_m``: the same in metres of arc, :math:`\rho^{des}_t (\psi_t -
        \psi^{des}_t)`; ``max_azimuth_rad``: the largest :math:`|\psi_t - \psi^{des}_t|`.
    """
    xt, mt, dt = x[1:], means[1:], x_des[1:]
    dx = mt[..., 0] * np.cos(mt[..., 1]) - xt[..., 0] * np.cos(xt[..., 1])
    dy = mt[..., 0] * np.sin(mt[..., 1]) - xt[..., 0] * np.sin(xt[..., 1])
    d_rho = xt[..., 0] - dt[..., 0]
    d_psi = xt[..., 1] - dt[..., 1]

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))

    return {
        "rms_estimation_m": rms(np.hypot(dx, dy)),
        "rms_range_m": rms(d_rho),
        "rms_azimuth_rad": rms(d_psi),
        "rms_arc_m": rms(dt[..., 0] * d_psi),
        "max_azimuth_rad": float(np.max(np.abs(d_psi))),
    }
