"""A one-line progress display on stderr: runs done / total, elapsed time and ETA.

Shown only when the stream is a terminal (and not with ``--quiet``); redrawn at most ten
times a second, and always at the last run.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "format_duration"]


def format_duration(seconds: float) -> str:
    """``"m:ss"`` or ``"h:mm:ss"`` (``"?"`` for an unknown duration)."""
    if not (seconds >= 0) or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress of ``total`` runs, ``done`` of which were already finished (resumed).

    Parameters
    ----------
    total : int
        Runs in the experiment.
    done : int
        Runs already done before this process started them (not counted in the ETA rate).
    stream : file, optional
        Where to draw (default: ``sys.stderr`` at construction time).
    enabled : bool, optional
        Force on or off; default: on when ``stream`` is a terminal.
    clock : callable
        Time source in seconds (for tests).

    Notes
    -----
    Call the instance as ``progress(done, total)`` (the callback protocol of
    :func:`scc_opt.run_experiment`) and :meth:`close` at the end.
    """

    def __init__(self, total, done=0, stream=None, enabled=None, clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.total, self.start_done, self.done = int(total), int(done), int(done)
        self.clock = clock
        self.t0 = clock()
        self._last_draw = -1.0
        self._drawn = False

    def line(self) -> str:
        """The text of the progress line."""
        elapsed = self.clock() - self.t0
        new = self.done - self.start_done
        left = self.total - self.done
        eta = elapsed / new * left if new > 0 else (0.0 if left == 0 else float("nan"))
        return (
            f"  runs {self.done}/{self.total}"
            f"  elapsed {format_duration(elapsed)}  ETA {format_duration(eta)}"
        )

    def __call__(self, done: int, total: int | None = None) -> None:
        self.done = int(done)
        if total is not None:
            self.total = int(total)
        if not self.enabled:
            return
        now = self.clock()
        if self.done < self.total and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        self.stream.write("\r" + self.line() + "\x1b[K")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """End the line (if anything was drawn)."""
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
