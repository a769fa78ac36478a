"""Error types raised by scc_opt.

Every error a user can cause with a bad config or a bad argument is a
:class:`ConfigError`, whose message names the source (file) and the field and
says what was expected. The CLI prints it on one line and exits with code 2.
"""

from __future__ import annotations

__all__ = ["ConfigError", "PlanningError"]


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

    def located(self, source: str) -> ConfigError:
        """Return the same error attributed to ``source`` (if it has none yet)."""
        if self.source:
            return self
        return ConfigError(self.reason, field=self.field, source=source)


class PlanningError(ConfigError):
    """A planner could not produce a valid plan (finite ``u``, ``k`` in range) for its
    input, even through its documented fallback: typically a belief far outside the range
    the model can plan for (e.g. a mean of 1e308, where the programs overflow)."""
