"""Error types raised by scc_opt.

Every error a user can cause with a bad config or a bad argument is a
:class:`ConfigError`, whose message names the source (file) and the field and
says what was expected. The CLI prints it on one line and exits with code 2.
A closed-loop run that meets a non-finite value or an invalid plan stops with
a :class:`SimulationError` (a :class:`ConfigError`: the model or the planner
options given were outside what the planner can handle). A worker process of the
local executor that dies (or exits) during a run stops it with a :class:`WorkerError`
(a :class:`ConfigError` too: exit code 2, nothing is written).
"""

from __future__ import annotations

__all__ = ["ConfigError", "PlanningError", "SimulationError", "WorkerError"]


class ConfigError(ValueError):
    """Invalid configuration or argument.

    Parameters
    ----------
    message : str
        What was wrong and what was expected.
    field : str, optional
        The offending field (dotted path for nested keys).
    source : str, optional
        Where the value came from (a file path or ``"argument"``).
    """

    def __init__(self, message: str, field: str | None = None, source: str | None = None):
        self.field = field
        self.source = source
        self.reason = message
        parts = []
        if source:
            parts.append(str(source))
        if field:
            parts.append(f"field '{field}'")
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)

    def __reduce__(self):  # keep field and source across processes (worker pools)
        return (type(self), (self.reason, self.field, self.source))

    def located(self, source: str) -> ConfigError:
        """Return the same error attributed to ``source`` (if it has none yet)."""
        if self.source:
            return self
        return ConfigError(self.reason, field=self.field, source=source)


class PlanningError(ConfigError):
    """A planner could not produce a valid plan (finite ``u``, ``k`` in range) for its
    input, even through its documented fallback: typically a belief far outside the range
    the model can plan for (e.g. a mean of 1e308, where the programs overflow)."""


class SimulationError(ConfigError):
    """A closed-loop run stopped: a non-finite value or an invalid plan at some step.

    Parameters
    ----------
    message : str
        What was found (e.g. ``"planner returned a non-finite input u = [nan nan]"``).
    planner : str
        Name of the planner of the run.
    step : int
        Closed-loop step at which the run stopped.
    seed : int, optional
        Seed of the run.
    """

    def __init__(self, message: str, planner: str, step: int, seed: int | None = None):
        self.planner = planner
        self.step = step
        self.seed = seed
        where = f"planner '{planner}'" + (f", seed {seed}" if seed is not None else "")
        super().__init__(f"run stopped at step {step} ({where}): {message}")
        self.reason = message

    def __reduce__(self):
        return (type(self), (self.reason, self.planner, self.step, self.seed))

    def located(self, source: str) -> ConfigError:
        """A simulation error is about a run, not a file: returned unchanged."""
        return self


class WorkerError(ConfigError):
    """A worker process of the local executor died (it exited, or was killed by a signal)
    or left its run with ``SystemExit``, while computing a run; the message says how and
    which run (row, seed, planner) it was computing."""
