"""Options of the N-step control QP (design.md, sections "The N-step control QP" and
"Constraints"). TOML keys; units in brackets.

horizon : int, default 10
objective : ``"efe"`` | ``"certainty_equivalent"`` | ``"risk-ambiguity"`` (design.md, "Risk +
    ambiguity")
terminal_weight : ``"none"`` | ``"dare"`` | 4 diagonal entries | 4x4 matrix
    Weight on the last planned state instead of ``Q_goal``; ``"dare"`` is the solution of
    the discrete algebraic Riccati equation for ``(A, B, Q_goal, R_goal)``.
backend : a key of :data:`~scc_opt.planning.control.backends.BACKENDS`
    (``"daqp"``, the condensed QP by DAQP or one Cholesky solve, default; ``"clarabel"``, the
    sparse QP; ``"cvxpy"``)
a_max [m/s^2], alpha_max [rad/s^2] : input box
da_max [m/s^2 per step], dalpha_max [rad/s^2 per step] : input-rate limits
rho_min [m] : minimum planned range; v_rho_max [m/s] : maximum planned ``|v_rho|``
omega_max [rad/s] : maximum planned ``|omega|``
rho_corridor [m] : tracking corridor ``|rho(mu_tau) - rho_des(tau)| <= rho_corridor``
psi_corridor [rad] : azimuth corridor ``|psi(mu_tau) - psi_des(tau)| <= psi_corridor`` (a
    mission limit: the planned mean keeps within it of the reference's azimuth)
tol : Clarabel's ``tol_gap_abs = tol_gap_rel = tol_feas`` (default 1e-8)
max_iter : Clarabel's iteration limit (default 100)
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ...core.validation import MAX_HORIZON, as_choice, as_int, as_pd_matrix, as_positive
from ...model import NX
from .backends import BACKENDS
from .constraints import CONSTRAINT_BUILDERS, ConstraintSet, build_constraints

__all__ = ["ControlOptions", "OBJECTIVES", "MAX_HORIZON"]

OBJECTIVES = ("efe", "certainty_equivalent", "risk-ambiguity")


def _opt_positive(name, v, allow_zero=False):
    return None if v is None else as_positive(name, v, allow_zero=allow_zero)


@dataclass(frozen=True)
class ControlOptions:
    """Validated options of the control QP (see the module docstring for the keys)."""

    horizon: int = 10
    objective: str = "efe"
    terminal_weight: object = "none"
    backend: str = "daqp"
    a_max: float | None = None
    alpha_max: float | None = None
    da_max: float | None = None
    dalpha_max: float | None = None
    rho_min: float | None = None
    v_rho_max: float | None = None
    omega_max: float | None = None
    rho_corridor: float | None = None
    psi_corridor: float | None = None
    tol: float = 1e-8
    max_iter: int = 100

    def __post_init__(self):
        s = object.__setattr__
        s(self, "horizon", as_int("horizon", self.horizon, minimum=1, maximum=MAX_HORIZON))
        s(self, "objective", as_choice("objective", self.objective, OBJECTIVES))
        s(self, "backend", as_choice("backend", self.backend, tuple(BACKENDS)))
        tw = self.terminal_weight
        if isinstance(tw, str):
            as_choice("terminal_weight", tw, ("none", "dare"))
        else:
            s(self, "terminal_weight", tuple(map(tuple, as_pd_matrix("terminal_weight", tw, NX))))
        for name in CONSTRAINT_BUILDERS:
            s(self, name, _opt_positive(name, getattr(self, name), allow_zero=name == "rho_min"))
        s(self, "tol", as_positive("tol", self.tol))
        s(self, "max_iter", as_int("max_iter", self.max_iter, minimum=1, maximum=10**6))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(ControlOptions))

    def control_options(self) -> ControlOptions:
        """The control part alone (for subclasses that add other options)."""
        return ControlOptions(**{n: getattr(self, n) for n in ControlOptions.field_names()})

    @property
    def constraints(self) -> ConstraintSet:
        """The constraints set by these options, as solver-neutral data."""
        return build_constraints({name: getattr(self, name) for name in CONSTRAINT_BUILDERS})

    @property
    def input_box(self) -> np.ndarray | None:
        """``[a_max, alpha_max]`` with ``inf`` for an unset side, or None if neither is set."""
        return self.constraints.input_box

    @property
    def rate_box(self) -> np.ndarray | None:
        return self.constraints.rate_box
