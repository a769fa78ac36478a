r"""The paper's one-step planner in closed form, and the baselines (design.md, "The paper's one-step
planner" and "Baselines").

One-step AIF control (paper Sec. 4.2.1, the mode of the control belief):

.. math::

    S_u = A W A^\top + Q + Q_{goal}^{-1}, \qquad
    u^* = (B^\top S_u^{-1} B + R_{goal})^{-1} B^\top S_u^{-1} (x^{des}_{t+1} - A m),

which minimises the quadratic
:math:`\tfrac12 \|x^{des}_{t+1} - A m - B u\|^2_{S_u^{-1}} + \tfrac12 u^\top R_{goal} u`
(reported as the plan's objective).

Sensing by the goal prior alone (paper Sec. 4.2.2):
:math:`k^*_{t+1} = \arg\min_{k \in 1..K} \alpha k^2 + \beta \log\det R(k)`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..core.validation import as_int
from ..inference import Belief
from ..model import Scenario
from .base import Plan, Planner, PlannerOptions
from .registry import register

__all__ = [
    "aif_control",
    "greedy_control",
    "random_k",
    "AIFPlanner",
    "GreedyPlanner",
    "RandomSensingPlanner",
    "FixedKPlanner",
]


def aif_control(scenario: Scenario, m: np.ndarray, W: np.ndarray, step: int):
    """Paper's one-step control ``u*`` and its quadratic objective.

    Parameters
    ----------
    m : ndarray, shape (4,)
        Posterior mean at ``step``.
    W : ndarray, shape (4, 4)
        Posterior covariance at ``step``.

    Returns
    -------
    u : ndarray, shape (2,)
    objective : float
    """
    dyn, goal = scenario.dynamics, scenario.goal
    return _aif(
        dyn.A, dyn.B, dyn.Q + np.linalg.inv(goal.Q_goal), goal.R_goal,
        scenario.desired(step + 1), m, W,
    )  # fmt: skip


def _aif(A, B, Q_plus, Rg, x_next, m, W):
    """The closed form with ``Q_plus = Q + Q_goal^-1`` given: ``S_u`` is SPD and at least
    ``Q_goal^-1``, so its explicit 4x4 inverse is well conditioned."""
    Si = np.linalg.inv(A @ W @ A.T + Q_plus)  # S_u^-1
    Si = 0.5 * (Si + Si.T)
    r = x_next - A @ m
    SiB = Si @ B
    H = B.T @ SiB + Rg
    u = np.linalg.solve(H, SiB.T @ r)
    e = r - B @ u
    obj = 0.5 * e @ Si @ e + 0.5 * u @ Rg @ u
    return u, float(obj)


def greedy_control(scenario: Scenario, m: np.ndarray, step: int) -> np.ndarray:
    """Greedy baseline: ``u = pinv(B) (x_des(t+1) - A m)``, shape (2,)."""
    A, B = scenario.dynamics.A, scenario.dynamics.B
    return np.linalg.pinv(B) @ (scenario.desired(step + 1) - A @ m)


def random_k(scenario: Scenario, rng: np.random.Generator) -> int:
    """Random-sensing baseline: ``clip(round(|N(0, 1/alpha)|), 1, K)``."""
    draw = abs(rng.normal(0.0, np.sqrt(1.0 / scenario.goal.alpha)))
    return int(np.clip(np.round(draw), 1, scenario.sensing.K))


@dataclass(frozen=True)
class _NoOptions(PlannerOptions):
    pass


@dataclass(frozen=True)
class FixedKOptions(PlannerOptions):
    """Options of ``fixed-k``: ``k`` (subcarriers every step, 1..K)."""

    k: int = 32

    def __post_init__(self):
        object.__setattr__(self, "k", as_int("k", self.k, minimum=1))


class _OneStep(Planner):
    """Shared body: a control law plus a sensing rule, one step ahead."""

    Options = _NoOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        dyn, goal = scenario.dynamics, scenario.goal
        # built once: the model's matrices and the desired states of a run
        self._A, self._B, self._Rg = np.array(dyn.A), np.array(dyn.B), np.array(goal.R_goal)
        self._Q_plus = dyn.Q + np.linalg.inv(goal.Q_goal)
        self._xd = scenario.desired(np.arange(scenario.steps + 2))

    def _x_next(self, step: int) -> np.ndarray:
        """``x_des(step + 1)`` from the table (computed alone beyond it)."""
        if step + 1 < self._xd.shape[0]:
            return self._xd[step + 1]
        return self.scenario.desired(step + 1)

    def _control(self, belief: Belief, step: int) -> tuple[np.ndarray, float]:
        return _aif(
            self._A, self._B, self._Q_plus, self._Rg, self._x_next(step), belief.mean, belief.cov
        )

    def _k_next(self) -> int:
        return self.scenario.k_star()

    def plan(self, belief: Belief, step: int) -> Plan:
        step = self.check_inputs(belief, step)
        t0 = time.perf_counter()
        status = "closed_form"
        with np.errstate(all="ignore"):  # overflow is caught by `checked`, not warned
            try:
                u, obj = self._control(belief, step)
            except np.linalg.LinAlgError:  # S_u singular in floats (a huge W): refused by `checked`
                u, obj, status = np.full(2, np.nan), float("nan"), "numerical_error"
        k = self._k_next()
        dt = time.perf_counter() - t0
        plan = Plan(
            u=u,
            k_next=k,
            u_sequence=u[None, :],
            k_sequence=np.array([k]),
            status=status,
            objective=obj,
            solver="closed-form",
            solve_time_s=dt,
        )
        return self.checked(plan, step)


@register
class AIFPlanner(_OneStep):
    """The paper's one-step AIF: closed-form ``u*`` and ``k*`` from the goal prior."""

    type_name = "aif"

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        self._k_star = scenario.k_star()

    def _k_next(self) -> int:
        return self._k_star


@register
class GreedyPlanner(AIFPlanner):
    """Greedy control toward ``x_des(t+1)`` (pseudo-inverse of B), AIF sensing."""

    type_name = "greedy"

    def _control(self, belief, step):
        return self._pinvB @ (self._x_next(step) - self._A @ belief.mean), float("nan")

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        self._pinvB = np.linalg.pinv(self._B)


@register
class RandomSensingPlanner(_OneStep):
    """AIF control, ``k`` drawn from the sensing prior ``|N(0, 1/alpha)|`` (rounded, clipped)."""

    type_name = "random-sensing"

    def _k_next(self) -> int:
        return random_k(self.scenario, self._rng)


@register
class FixedKPlanner(_OneStep):
    """AIF control with a fixed number of subcarriers."""

    type_name = "fixed-k"
    Options = FixedKOptions

    def __init__(self, scenario, options=None, name=None):
        super().__init__(scenario, options, name)
        scenario = self.scenario  # the base station's view (design.md, "Channel-map learning")
        scenario.sensing.check_k(self.options.k, "k")

    def _k_next(self) -> int:
        return self.options.k
