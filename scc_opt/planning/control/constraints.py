r"""Constraints of the control QP as solver-neutral data (design.md, section "Constraints").

Every constraint is a family of stage rows, one per planned step ``tau``:

.. math::

    \ell \le c^\top z_\tau \le h, \qquad
    z_\tau \in \{u_\tau,\ u_\tau - u_{\tau-1},\ \mu_{\tau+1},\ \mu_{\tau+1} - x^{des}_{\tau+1}\},

selected by ``on`` = ``"u"`` (inputs), ``"du"`` (input rates, ``u_{-1}`` = the input applied
last), ``"x"`` (the planned mean) or ``"dx"`` (the planned mean's deviation from the desired
trajectory). ``c`` is a row over the input (2,) or the state (4,); a side at ``+-inf`` is
absent. Every backend reads the same :class:`ConstraintSet`; adding a constraint means one
option field in :class:`~scc_opt.planning.control.options.ControlOptions` and one entry in
:data:`CONSTRAINT_BUILDERS`.

The input box and the rate limits are also what the fallback respects: :func:`clip_inputs`
clips a sequence into them step by step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...model import NU, NX

__all__ = [
    "StageConstraint",
    "ConstraintSet",
    "CONSTRAINT_BUILDERS",
    "clip_inputs",
]

_ON = {"u": NU, "du": NU, "x": NX, "dx": NX}


@dataclass(frozen=True, eq=False)
class StageConstraint:
    """``lower <= coeff @ z_tau <= upper`` for every planned step (see module docstring).

    Attributes
    ----------
    name : str
        The option that set it (used in messages and reports).
    on : {"u", "du", "x", "dx"}
    coeff : ndarray, shape (2,) for ``u``/``du``, (4,) for ``x``/``dx``
    lower, upper : float
        Bounds (``-inf``/``inf`` for an absent side).
    """

    name: str
    on: str
    coeff: np.ndarray
    lower: float
    upper: float

    def __post_init__(self):
        if self.on not in _ON:
            raise ValueError(f"unknown constraint target {self.on!r}")
        c = np.asarray(self.coeff, dtype=float).reshape(_ON[self.on])
        c.setflags(write=False)
        object.__setattr__(self, "coeff", c)

    @property
    def sides(self) -> tuple[float, ...]:
        """Row signs in emission order: ``+1`` (upper side) then ``-1`` (lower side)."""
        out = ()
        if np.isfinite(self.upper):
            out += (1.0,)
        if np.isfinite(self.lower):
            out += (-1.0,)
        return out

    def limit(self, sgn: float) -> float:
        """Right-hand side of the row ``sgn * coeff @ z <= limit``."""
        return self.upper if sgn > 0 else -self.lower


@dataclass(frozen=True, eq=False)
class ConstraintSet:
    """An ordered tuple of :class:`StageConstraint` (the order fixes the row order)."""

    rows: tuple[StageConstraint, ...] = ()

    def __iter__(self):
        return iter(self.rows)

    def __len__(self) -> int:
        return len(self.rows)

    def on(self, *targets: str) -> tuple[StageConstraint, ...]:
        return tuple(r for r in self.rows if r.on in targets)

    def _box(self, target: str) -> np.ndarray | None:
        """Per-component symmetric limits of single-component rows on ``target``."""
        rows = [r for r in self.rows if r.on == target]
        if not rows:
            return None
        lim = np.full(NU, np.inf)
        for r in rows:
            (idx,) = np.flatnonzero(r.coeff)
            lim[idx] = min(lim[idx], r.upper / r.coeff[idx])
        return lim

    @property
    def input_box(self) -> np.ndarray | None:
        """``|u_tau| <= input_box`` (2,), ``inf`` for an unset component; None if no row."""
        return self._box("u")

    @property
    def rate_box(self) -> np.ndarray | None:
        """``|u_tau - u_{tau-1}| <= rate_box`` (2,); None if no rate row."""
        return self._box("du")


def _sym(name: str, on: str, coeff, lim) -> StageConstraint:
    return StageConstraint(name, on, coeff, -lim, lim)


#: option name -> builder of its constraint from the option's value. The order of this
#: table is the row order every backend uses.
CONSTRAINT_BUILDERS: dict[str, Callable[[float], StageConstraint]] = {
    "a_max": lambda v: _sym("a_max", "u", [1.0, 0.0], v),
    "alpha_max": lambda v: _sym("alpha_max", "u", [0.0, 1.0], v),
    "da_max": lambda v: _sym("da_max", "du", [1.0, 0.0], v),
    "dalpha_max": lambda v: _sym("dalpha_max", "du", [0.0, 1.0], v),
    "rho_min": lambda v: StageConstraint("rho_min", "x", [1, 0, 0, 0], v, np.inf),
    "v_rho_max": lambda v: _sym("v_rho_max", "x", [0, 0, 1, 0], v),
    "omega_max": lambda v: _sym("omega_max", "x", [0, 0, 0, 1], v),
    "rho_corridor": lambda v: _sym("rho_corridor", "dx", [1, 0, 0, 0], v),
    "psi_corridor": lambda v: _sym("psi_corridor", "dx", [0, 1, 0, 0], v),
}


def build_constraints(values: dict[str, float | None]) -> ConstraintSet:
    """The :class:`ConstraintSet` of the options set in ``values`` (None = unset)."""
    rows = tuple(
        build(values[name])
        for name, build in CONSTRAINT_BUILDERS.items()
        if values.get(name) is not None
    )
    return ConstraintSet(rows)


def clip_inputs(U: np.ndarray, box, rate, u_prev: np.ndarray) -> np.ndarray:
    """Clip a sequence (N, 2) to the input box and, step by step, to ``u_{t-1} +- rate``.

    The set is never empty when ``u_prev`` is inside the box, so the fallback input always
    respects the actuator and rate limits (not the state constraints).
    """
    out = np.array(U, dtype=float)
    prev = np.asarray(u_prev, dtype=float)
    for t in range(out.shape[0]):
        lo = np.full(NU, -np.inf) if box is None else -box
        hi = np.full(NU, np.inf) if box is None else box
        if rate is not None:
            lo, hi = np.maximum(lo, prev - rate), np.minimum(hi, prev + rate)
        out[t] = np.clip(out[t], lo, np.maximum(lo, hi))
        prev = out[t]
    return out
