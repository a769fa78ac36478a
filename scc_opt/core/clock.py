"""The clock of the planners' deadlines (design.md, "Statuses and fallback").

One function, so that a test can replace it (``monkeypatch.setattr(clock, "now", ...)``) and
make "the deadline is reached" happen at a known point. Callers read it as ``clock.now()``.
"""

from __future__ import annotations

import time

__all__ = ["now", "passed"]


def now() -> float:
    """Seconds on the monotonic clock the deadlines are absolute times of."""
    return time.perf_counter()


def passed(deadline: float | None) -> bool:
    """True when ``deadline`` (an absolute :func:`now` time, or None for none) is reached."""
    return deadline is not None and now() >= deadline
