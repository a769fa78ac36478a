r"""The control QP's problem data, apart from any solver (design.md, "The N-step control QP").

Objective ``efe`` (planning as inference). With the current belief ``x_t ~ N(m, W)``,
dynamics noise ``w ~ N(0, Q)``, goal priors ``x_tau ~ N(x_des(tau), Q_goal^-1)`` and control
priors ``u ~ N(0, R_goal^-1)``, the MAP control sequence solves

.. math::

    \min_{x_0..x_N,\,u}\; \tfrac12\|x_0 - m\|^2_{W^{-1}}
      + \sum_{\tau=0}^{N-1} \tfrac12\|x_{\tau+1} - A x_\tau - B u_\tau\|^2_{Q^{-1}}
      + \sum_{\tau=1}^{N} \tfrac12\|x_\tau - x^{des}_\tau\|^2_{Q_\tau}
      + \sum_{\tau=0}^{N-1} \tfrac12 u_\tau^\top R_{goal} u_\tau

(``Q_tau = Q_goal``, the terminal weight at ``tau = N``). Objective ``certainty_equivalent``
is tracking MPC on the predicted mean ``mu_{tau+1} = A mu_tau + B u_tau``, ``mu_0 = m``.
Constraints are a :class:`~scc_opt.planning.control.constraints.ConstraintSet`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...model import Scenario
from ..riccati import dare_terminal
from .constraints import ConstraintSet
from .prediction import PredictionMaps, prediction_maps

# ``options`` below is a :class:`~.options.ControlOptions`; it is not imported here because
# the options validate ``backend`` against the backend table, which imports this module.

__all__ = ["ControlProblem", "terminal_matrix"]


def terminal_matrix(scenario: Scenario, opts: Any) -> np.ndarray:
    """The weight of the last planned state (4, 4) for ``opts.terminal_weight``."""
    tw, g, d = opts.terminal_weight, scenario.goal, scenario.dynamics
    if isinstance(tw, str):
        if tw == "none":
            return np.asarray(g.Q_goal)
        return dare_terminal(d.A, d.B, g.Q_goal, g.R_goal)
    return np.asarray(tw, dtype=float)


@dataclass(frozen=True, eq=False)
class ControlProblem:
    """Everything of the control QP that does not change between steps.

    Attributes
    ----------
    N : int
        Horizon.
    efe : bool
        True for the ``efe`` objective, False for ``certainty_equivalent``.
    A, B, Q, Qi : ndarray
        Dynamics (4, 4), (4, 2), process noise (4, 4) and its inverse.
    Rg : ndarray, shape (2, 2)
        Input weight ``R_goal``.
    Qs : tuple of ndarray (4, 4)
        Weights of ``x_1..x_N`` (the last one is the terminal weight).
    maps : PredictionMaps
        ``Phi`` (N, 4, 4), ``G`` (N, 4, 2N).
    constraints : ConstraintSet
    options : ControlOptions
    """

    N: int
    efe: bool
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    Qi: np.ndarray
    Rg: np.ndarray
    Qs: tuple
    maps: PredictionMaps
    constraints: ConstraintSet
    options: Any

    @classmethod
    def build(cls, scenario: Scenario, opts: Any) -> ControlProblem:
        d, g = scenario.dynamics, scenario.goal
        N = opts.horizon
        A, B = np.asarray(d.A), np.asarray(d.B)
        Qf = terminal_matrix(scenario, opts)
        return cls(
            N=N,
            efe=opts.objective == "efe",
            A=A,
            B=B,
            Q=np.asarray(d.Q),
            Qi=np.linalg.inv(d.Q),
            Rg=np.asarray(g.R_goal),
            Qs=tuple([np.asarray(g.Q_goal)] * (N - 1) + [Qf]),
            maps=prediction_maps(A, B, N),
            constraints=opts.constraints,
            options=opts,
        )

    @property
    def Phi(self) -> np.ndarray:
        return self.maps.Phi

    @property
    def Gm(self) -> np.ndarray:
        return self.maps.G
