"""Dynamics, goal prior and desired trajectory of the paper's model (design.md, "Model")."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..core.errors import ConfigError
from ..core.validation import (
    as_finite,
    as_pd_matrix,
    as_positive,
    frozen_array,
)
from ..core.validation import set_field as _set
from .dims import NU, NX


@dataclass(frozen=True, eq=False)
class Dynamics:
    r"""Constant-acceleration polar dynamics.

    Parameters
    ----------
    dt : float
        Sampling interval in seconds (> 0).
    Q : array_like, shape (4, 4) or (4,)
        Process-noise covariance (PD); a length-4 list is the diagonal.

    Notes
    -----
    .. math::

        A = \begin{bmatrix} I_2 & \Delta t I_2 \\ 0 & I_2 \end{bmatrix},\quad
        B = \begin{bmatrix} \tfrac12 \Delta t^2 I_2 \\ \Delta t I_2 \end{bmatrix},\quad
        C = [I_2\; 0].
    """

    dt: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: np.diag([1e-2, 1e-3, 1e-2, 1e-3]))

    def __post_init__(self):
        _set(self, "dt", as_positive("dt", self.dt))
        if self.dt > 1e6:
            raise ConfigError(f"expected a sampling interval <= 1e6 s, got {self.dt:g}", "dt")
        _set(self, "Q", as_pd_matrix("Q", self.Q, NX))

    @cached_property
    def A(self) -> np.ndarray:
        dt = self.dt
        return frozen_array(np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]]))

    @cached_property
    def B(self) -> np.ndarray:
        dt = self.dt
        return frozen_array(np.vstack([0.5 * dt**2 * np.eye(2), dt * np.eye(2)]))

    @cached_property
    def C(self) -> np.ndarray:
        return frozen_array(np.hstack([np.eye(2), np.zeros((2, 2))]))


@dataclass(frozen=True, eq=False)
class GoalPrior:
    r"""Preferences of the agent (the paper's goal prior).

    .. math::

        J_c(x, u) = (x - x^{des})^\top Q_{goal} (x - x^{des}) + u^\top R_{goal} u, \qquad
        J_s(k) = \alpha k^2 + \beta \log\det R(k).
    """

    Q_goal: np.ndarray = field(default_factory=lambda: np.diag([10.0, 1.0, 0.1, 0.1]))
    R_goal: np.ndarray = field(default_factory=lambda: np.diag([0.01, 0.01]))
    alpha: float = 1e-3
    beta: float = 1.0

    def __post_init__(self):
        _set(self, "Q_goal", as_pd_matrix("Q_goal", self.Q_goal, NX))
        _set(self, "R_goal", as_pd_matrix("R_goal", self.R_goal, NU))
        _set(self, "alpha", as_positive("alpha", self.alpha))
        _set(self, "beta", as_positive("beta", self.beta))


@dataclass(frozen=True, eq=False)
class Trajectory:
    r"""Desired trajectory around the base station.

    .. math::

        \rho(t) = A_\rho \sin(f t) + \rho_0, \quad \psi(t) = \omega^{des} t + \psi_0, \quad
        v_\rho(t) = A_v \cos(f t), \quad \omega(t) = \omega^{des}, \qquad t = \text{step}\,\Delta t.

    ``phase`` is the azimuth at ``t = 0``, ``psi_0`` in rad (default 0, the paper's; a
    fleet's UAVs may start at different azimuths). ``v_rho`` is kept as the paper writes
    it (``5 cos(0.5 t)``), which is not the derivative of ``rho`` (``2.5 cos(0.5 t)``).
    """

    rho_offset: float = 100.0
    rho_amplitude: float = 5.0
    rho_freq: float = 0.5
    v_rho_amplitude: float = 5.0
    omega_des: float = 0.1
    phase: float = 0.0

    def __post_init__(self):
        names = ("rho_offset", "rho_amplitude", "rho_freq", "v_rho_amplitude", "omega_des")
        for name in (*names, "phase"):
            _set(self, name, as_finite(name, getattr(self, name)))

    def desired(self, steps, dt: float) -> np.ndarray:
        """Desired states at integer ``steps``: shape (4,) for a scalar, (n, 4) for an array."""
        t = np.asarray(steps, dtype=float) * dt
        out = np.stack(
            [
                self.rho_amplitude * np.sin(self.rho_freq * t) + self.rho_offset,
                self.omega_des * t + self.phase if self.phase else self.omega_des * t,
                self.v_rho_amplitude * np.cos(self.rho_freq * t),
                np.full_like(t, self.omega_des),
            ],
            axis=-1,
        )
        return out
