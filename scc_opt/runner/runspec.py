"""The spec of one (row, seed) run of an experiment: what a worker is sent.

A :class:`RunSpec` is small and picklable (the row's planner spec and scenario or fleet,
the seed, the number of steps); :func:`scc_opt.runner.runs.execute` computes it. This module
itself imports no numerical code (unpickling a real spec imports the model and the planners
its fields need, but a worker that is sent a spec of other types, as the executor's tests
do, starts without them).
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..model import Scenario
    from ..planning.specs import PlannerSpec

__all__ = ["RunSpec", "make_specs"]


@dataclass(frozen=True)
class RunSpec:
    """One (row, seed) run of an experiment: everything a worker needs to compute it.

    Attributes
    ----------
    batch : str
        Identifies the experiment run the spec belongs to (a worker builds a row's planner
        once per batch and reuses it for that row's seeds).
    row, seed : int
        The row index in ``Experiment.rows`` and the seed.
    steps : int
        Closed-loop steps.
    keep_trace : bool
        Also return the state, subcarrier and cumulative cost traces (for the figures).
    planner : PlannerSpec
        The row's planner.
    scenario : Scenario
        The row's scenario.
    flights : int
        Consecutive flights of the run (design.md, "Channel-map learning"; default 1).
    """

    batch: str
    row: int
    seed: int
    steps: int
    keep_trace: bool
    planner: PlannerSpec
    scenario: Scenario
    flights: int = 1

    @property
    def task(self) -> tuple[int, int]:
        """``(row, seed)``."""
        return (self.row, self.seed)


def make_specs(exp, tasks: Iterable[tuple[int, int]] | None = None) -> list[RunSpec]:
    """The specs of an experiment's runs (all, or the ``(row, seed)`` pairs of ``tasks``).

    The first seed of each row keeps its traces (the figures plot it).
    """
    batch = uuid.uuid4().hex
    first = exp.seeds[0]
    if tasks is None:
        tasks = exp.tasks
    return [
        RunSpec(
            batch,
            i,
            s,
            exp.steps,
            s == first,
            exp.rows[i].planner,
            exp.rows[i].scenario,
            exp.flights,
        )
        for i, s in tasks
    ]
