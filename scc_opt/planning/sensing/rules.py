r"""Sensing rules: what a planner does to choose ``k_{t+1..t+N}`` (design.md, "Sensing
rules"). A planner composes one control program with one rule; the rule's answer shares no
variable with the control QP.

* :class:`GoalPriorRule` -- the paper's rule, ``k* = argmin J_s(k)`` within
  ``[k_min, k_max]``, every step.
* :class:`CoupledRule` -- the coupled sensing program
  (:class:`~scc_opt.planning.sensing.program.CoupledSensing`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...core import clock
from ...inference import clamp_to_grid, planned_cov
from ...model import Scenario
from ...model.channel import polar_to_xy
from .information import MapInformation
from .program import CoupledSensing

__all__ = ["SensingDecision", "GoalPriorRule", "CoupledRule", "make_rule"]


@dataclass(eq=False, slots=True)
class SensingDecision:
    """A rule's planned ``k`` (N,) int with its diagnostics (NaN/0 where not applicable).
    Built every step: slotted, read-only by convention."""

    k: np.ndarray
    status: str = "optimal"
    objective: float = math.nan
    bound: float = math.nan
    gap: float = math.nan
    nodes: int = 0
    solve_time_s: float = 0.0
    info: dict = field(default_factory=dict)


class GoalPriorRule:
    """``k* = argmin_{k in [k_min, k_max]} J_s(k)`` for every planned step."""

    def __init__(self, scenario: Scenario, horizon: int, k_min: int, k_max: int):
        self.k_star = scenario.k_star(k_min, k_max)
        self._k = np.full(horizon, self.k_star)

    def use_map(self, scenario, belief=None) -> None:
        """``k*`` does not depend on the channel: nothing to update."""

    def decide(self, W, mean=None, deadline=None) -> SensingDecision:
        """The same ``k*`` whatever the belief and trajectory (``log det R(k, x)`` separates
        into a ``log k`` and a ``log gamma(x)`` part, so the argmin does not move)."""
        return SensingDecision(self._k.copy())


class CoupledRule:
    """The coupled program; ``relaxed`` schedules are applied at the nearest integer.

    With ``channel_aware`` (and a channel that varies) each plan's information
    coefficients are taken along the planned mean trajectory, ``a_tau = a(mu_tau)``
    (design.md, "Channel models"); otherwise the program plans with the nominal SNR (the
    blind baseline). A schedule that is not finite or leaves ``[k_min, k_max]`` (a
    numerically broken program, e.g. from a covariance of 1e300) is replaced by the
    goal-prior ``k*`` with status ``fallback:<program status>``. So is a plan whose
    ``deadline`` has passed before the program starts (status ``fallback:deadline``: the
    search has nothing yet); a deadline reached inside the search returns its incumbent
    (status ``deadline``, with its certified bound and gap).
    """

    def __init__(
        self,
        program: CoupledSensing,
        channel_aware: bool = True,
        epistemic: bool = False,
        epistemic_weight: float = 1.0,
    ):
        self.program = program
        sens = program.scenario.sensing
        self.channel_aware = bool(channel_aware) and sens.varying
        self.epistemic = bool(epistemic)
        self.epistemic_weight = float(epistemic_weight)
        self.map_belief = None
        self._fallback = GoalPriorRule(program.scenario, program.N, program.k_min, program.k_max)

    def use_map(self, scenario, belief=None) -> None:
        """Plan over ``scenario`` (the base station's current view of a learned map) and,
        with ``epistemic``, for what the readings will teach about ``belief`` (a
        :class:`~scc_opt.inference.MapBelief`; design.md, "Channel-map learning")."""
        self.program.scenario = scenario
        self.map_belief = belief if self.epistemic else None

    def map_information(self, mean) -> MapInformation | None:
        """The epistemic term along the planned means ``mean`` (N, 4) (positions off the
        grid read its edge), or None (not epistemic, no belief yet, or ``mean`` not
        finite)."""
        b = self.map_belief
        if b is None or mean is None or not np.all(np.isfinite(mean)):
            return None
        xy = clamp_to_grid(b, np.column_stack(polar_to_xy(mean)))
        s = self.program.scenario.sensing.snr_reading_std_db
        return MapInformation(planned_cov(b, xy), s * s, self.epistemic_weight)

    def channel_along(self, mean) -> tuple:
        """``(a_tau, aoa variance_tau)`` along the planned means ``mean`` (N, 4), or
        ``(None, None)`` (the nominal channel) when blind or ``mean`` is not finite."""
        if not self.channel_aware or mean is None or not np.all(np.isfinite(mean)):
            return None, None
        sens = self.program.scenario.sensing
        a = sens.info_coeff(mean)
        f2 = sens.aoa_variance(mean) if sens.aoa_scales_with_snr else None
        return a, f2

    def decide(self, W, mean=None, deadline=None) -> SensingDecision:
        """Plan from the posterior covariance ``W`` (4, 4) and the control program's
        planned means ``mu_1..mu_N`` (N, 4), by the absolute ``deadline`` if given."""
        if clock.passed(deadline):
            return SensingDecision(self._fallback.decide(W).k, status="fallback:deadline")
        a, f2 = self.channel_along(mean)
        self.program.set_channel(a, f2, self.map_information(mean))
        res = self.program.solve(W, deadline=deadline)
        k = np.asarray(res.k, dtype=float)
        p = self.program
        if not (np.all(np.isfinite(k)) and k.min() >= p.k_min - 0.5 and k.max() <= p.k_max + 0.5):
            return SensingDecision(
                self._fallback.decide(W).k, status=f"fallback:{res.status}", nodes=res.nodes
            )
        return SensingDecision(
            k=np.rint(k).astype(int),
            status=res.status,
            objective=res.objective,
            bound=res.bound,
            gap=res.gap,
            nodes=res.nodes,
            solve_time_s=res.solve_time_s,
            info={
                "sensing_objective": res.objective,
                "sensing_status": res.status,
                "relaxed_k": np.sqrt(res.relaxed_s),
                "sensing_fallbacks": res.fallbacks,
            },
        )


def make_rule(scenario: Scenario, opts, horizon: int, k_max: int, terminal_Q):
    """The rule named by ``opts.sensing`` (a :class:`~.options.SensingOptions`). ``k_max`` is
    the resolved ``opts.k_max`` (default ``K``), which the coupled program resolves from
    ``opts`` itself in the same way (:func:`~.options.resolve_k_bounds`)."""
    if opts.sensing == "goal-prior":
        return GoalPriorRule(scenario, horizon, opts.k_min, k_max)
    return CoupledRule(
        CoupledSensing(
            scenario,
            horizon,
            opts,
            stage_Q=scenario.goal.Q_goal,
            stage_R=scenario.goal.R_goal,
            terminal_Q=terminal_Q,
        ),
        channel_aware=opts.channel_aware is not False,
        epistemic=opts.epistemic,
        epistemic_weight=opts.epistemic_weight,
    )
