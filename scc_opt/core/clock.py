"""The clock of the planners' deadlines (design.md, "Statuses and fallback").

One function, so that a test can replace it (``monkeypatch.setattr(clock, "now", ...)``) and
make "the deadline is reached" happen at a known point. Callers read it as ``clock.now()``.
"""

from __future__ import annotations

import time

__all__ = ["now", "after", "passed"]


def now() -> float:
    """Seconds on the monotonic clock the deadlines are absolute times of."""
    return time.perf_counter()


def after(ms: float | None) -> float | None:
    """The absolute deadline ``ms`` milliseconds from :func:`now`, or None when ``ms`` is."""
    return None if ms is None else now() + 1e-3 * ms


def passed(deadline: float | None) -> bool:
    """True when ``deadline`` (an absolute :func:`now` time, or None for none) is reached."""
    return deadline is not None and now() >= deadline
