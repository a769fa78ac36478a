"""Runs that misbehave in a worker process, for the tests of the local executor's pool.

:func:`specs` makes real :class:`~scc_opt.runner.runspec.RunSpec` objects whose planner is a
:class:`Misbehaving` stand-in: a worker calls its ``build()`` first, so the run misbehaves
there, before any of the numerical stack is imported (the worker processes start fast).
Only the standard library and :mod:`scc_opt.core.errors` are imported here.
"""

from __future__ import annotations

import os
import signal
import struct
import sys
import time
from dataclasses import dataclass

from scc_opt.core.errors import PlanningError

#: how a run can misbehave; "wait" blocks until the pool stops its worker
HOWS = (
    "os-exit",  # os._exit(3)
    "sigkill",  # kills its own process
    "raise",  # a PlanningError
    "sys-exit",  # SystemExit(4)
    "crash",  # a RuntimeError (a bug: a traceback)
    "unreadable",  # an exception the parent cannot rebuild
    "half-result",  # writes the start of a result to the pool's pipe, then os._exit(5)
    "wait",
    "wait-no-term",  # waits, ignoring SIGTERM
)


class Unreadable(Exception):
    """Pickled by its args, which its __init__ does not accept back."""

    def __init__(self, a, b):
        super().__init__(f"{a} {b}")


def _half_result() -> None:
    """Write a result header promising more bytes than follow into the pool's result pipe
    (what a worker killed while sending a large result leaves), then exit."""
    frame = sys._getframe()
    while frame is not None and frame.f_code.co_name != "_process_worker":
        frame = frame.f_back
    assert frame is not None, "not in a ProcessPoolExecutor worker"
    writer = frame.f_locals["result_queue"]._writer
    os.write(writer.fileno(), struct.pack("!i", 1 << 20) + b"x" * 100)
    os._exit(5)


@dataclass(frozen=True)
class Misbehaving:
    """A planner spec whose ``build()`` does ``how`` (one of :data:`HOWS`)."""

    how: str
    name: str = "misbehaving"

    def build(self, scenario):
        if self.how == "os-exit":
            os._exit(3)
        if self.how == "sigkill":
            os.kill(os.getpid(), signal.SIGKILL)
        if self.how == "raise":
            raise PlanningError("build boom", source="misbehaving.toml")
        if self.how == "sys-exit":
            sys.exit(4)
        if self.how == "crash":
            raise RuntimeError("a bug")
        if self.how == "unreadable":
            raise Unreadable("a", "b")
        if self.how == "half-result":
            _half_result()
        if self.how == "wait-no-term":
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        time.sleep(3600)  # "wait" (and after SIGKILL): the pool must not wait for it
        raise AssertionError("the pool did not stop this worker")


def specs(how: str, n: int = 4, bad_seed: int = 1) -> list:
    """``n`` runs (row 0, seeds 0..n-1): seed ``bad_seed`` does ``how``, the others wait.

    With two workers, the worker that takes seed 0 waits, so the other one computes seed 1.
    """
    from scc_opt.runner.runspec import RunSpec

    return [
        RunSpec("b", 0, s, 5, False, Misbehaving(how if s == bad_seed else "wait"), None)
        for s in range(n)
    ]
