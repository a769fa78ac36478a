"""``scc-opt bench --load N``: busy processes beside the timed planner.

``N`` pure-Python spin loops (one interpreter each, ``while True: pass``) are started before
the timing and stopped after it, also on an error or Ctrl-C (the ``with`` block's exit
terminates, then kills, every one of them and waits for it), so the measured plan times are
latencies under contention for the cores. Their process ids are returned, and recorded in the
bench JSON with ``load``, so that a test can check that none is left.
"""

from __future__ import annotations

import os
import subprocess
import sys
from contextlib import contextmanager

from ..core.errors import ConfigError
from ..core.validation import as_int

__all__ = ["busy_processes", "check_load", "max_load"]

_SPIN = "while True:\n    pass\n"


def max_load() -> int:
    """The largest ``--load``: four busy processes per core."""
    return 4 * (os.cpu_count() or 1)


def check_load(load) -> int:
    """``--load`` validated: an integer in ``0..4 * cores``."""
    hi = max_load()
    try:
        return as_int("--load", load, minimum=0, maximum=hi)
    except ConfigError as exc:
        raise ConfigError(
            f"{exc.reason} (busy processes, 0..{hi} = 4 per core)", field="--load"
        ) from None


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@contextmanager
def busy_processes(n: int):
    """Run ``n`` spin loops for the duration of the block; yields their pids."""
    procs = []
    try:
        for _ in range(check_load(n)):
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", _SPIN],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        yield [p.pid for p in procs]
    finally:
        _stop(procs)
