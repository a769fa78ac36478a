"""Solver backends of the control QP: one thin adapter per solver (design.md, "Backends").

Every backend is built once from a :class:`~scc_opt.planning.control.problem.ControlProblem`
and then answers ``solve(m, W, xd, u_prev) -> QPSolution`` each step; ``reset()`` forgets
any solver state between runs. To add a backend, write ``<name>_.py`` with such a class and
add it to :data:`BACKENDS`.
"""

from __future__ import annotations

from .clarabel_ import ClarabelBackend
from .cvxpy_ import CvxpyBackend
from .daqp_ import DaqpBackend

__all__ = ["BACKENDS", "ClarabelBackend", "CvxpyBackend", "DaqpBackend"]

#: backend name (the ``backend`` option) -> adapter class
BACKENDS = {
    "clarabel": ClarabelBackend,
    "cvxpy": CvxpyBackend,
    "daqp": DaqpBackend,
}
