"""The clock of the planners' deadlines (design.md, "Statuses and fallback").

One function, so that a test can replace it (``monkeypatch.setattr(clock, "now", ...)``) and
make "the deadline is reached" happen at a known point. Callers read it as ``clock.now()``.
"""

from __future__ import annotations

import time
from collections import deque

__all__ = ["now", "after", "passed", "DeadlineBudget"]


def now() -> float:
    """Seconds on the monotonic clock the deadlines are absolute times of."""
    return time.perf_counter()


def after(ms: float | None) -> float | None:
    """The absolute deadline ``ms`` milliseconds from :func:`now`, or None when ``ms`` is."""
    return None if ms is None else now() + 1e-3 * ms


def passed(deadline: float | None) -> bool:
    """True when ``deadline`` (an absolute :func:`now` time, or None for none) is reached."""
    return deadline is not None and now() >= deadline


class DeadlineBudget:
    """A plan's deadline that keeps back the time the plan needs after its search stops
    (design.md, "Statuses and fallback").

    A search stopped by its deadline still finishes the work under way and then rounds,
    repairs and checks its answer; that tail lands past the deadline. :meth:`start` gives the
    absolute time the searches must stop by, ``ms - reserve`` from now (never less than
    :attr:`MIN_SHARE` of ``ms``); :meth:`finish` measures the plan's time past that point,
    and the reserve becomes :attr:`MARGIN` times the longest tail of the last
    :attr:`WINDOW` plans that had one. Before any tail is measured (a run's first plans)
    the reserve is :attr:`INITIAL_SHARE` of ``ms``. Without ``ms`` both are no-ops: nothing
    changes.

    Parameters
    ----------
    ms : float or None
        The plan's deadline in milliseconds (``deadline_ms``).
    """

    MIN_SHARE = 0.25
    INITIAL_SHARE = 0.25
    MARGIN = 1.25
    WINDOW = 20

    def __init__(self, ms: float | None):
        self.ms = None if ms is None else float(ms)
        self.reset()

    def reset(self) -> None:
        """Forget the tails measured (a new run)."""
        self.reserve_ms = 0.0 if self.ms is None else self.INITIAL_SHARE * self.ms
        self._tails: deque[float] = deque(maxlen=self.WINDOW)
        self._stop = None

    def start(self) -> float | None:
        """The absolute :func:`now` time the plan's searches must stop by, or None."""
        if self.ms is None:
            return None
        budget = max(self.ms - self.reserve_ms, self.MIN_SHARE * self.ms)
        self._stop = now() + 1e-3 * budget
        return self._stop

    def finish(self) -> None:
        """Record the time past the search deadline of the plan :meth:`start` began."""
        if self._stop is None:
            return
        tail = 1e3 * (now() - self._stop)
        self._stop = None
        if tail > 0:
            self._tails.append(tail)
        if self._tails:
            cap = (1.0 - self.MIN_SHARE) * self.ms
            self.reserve_ms = min(self.MARGIN * max(self._tails), cap)
