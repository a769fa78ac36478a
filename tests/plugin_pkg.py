"""A tiny user package with a plugin planner, written into a temporary folder by the tests.

``Echo`` plans exactly like the shipped ``aif-one-step`` (it delegates to it through the
public API) with its inputs scaled by ``gain``; it can append a line per run to a log file
(to count the runs a process computed), sleep per step (environment ``ECHO_SLEEP_S``, which
does not enter the experiment's fingerprint) and kill its process once on its first call
(``die_marker``: ``os._exit`` unless the marker file exists, which it creates first).
``misbehave`` breaks it at step 2 (or in ``reset``), for the tests of the guards; its
``"os-exit"`` and ``"sigkill"`` end the process (run them in worker processes only);
``"ctrl-c-in-exec"`` raises ``KeyboardInterrupt`` from code run by ``exec``.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

SOURCE = textwrap.dedent(
    '''
    """A user's planner package (written by the scc_opt tests)."""

    import os
    import signal
    import time
    from dataclasses import dataclass

    import numpy as np

    import scc_opt as so


    class Echo(so.Planner):
        """The paper's AIF closed form, inputs scaled by ``gain``."""

        type_name = "echo"

        @dataclass(frozen=True)
        class Options(so.PlannerOptions):
            gain: float = 1.0
            log: str = ""
            die_marker: str = ""
            misbehave: str = ""  # how plan()/reset() break, for the tests of the guards

            def __post_init__(self):
                if not self.gain > 0:
                    raise ValueError(f"gain must be > 0, got {self.gain}")

        def __init__(self, scenario, options=None, name=None):
            super().__init__(scenario, options, name)
            self._inner = so.load_planner("aif-one-step", scenario)

        def reset(self, rng=None):
            if self.options.misbehave == "reset-raises":
                raise KeyError("no state")
            super().reset(rng)
            self._inner.reset(rng)
            if self.options.log:
                with open(self.options.log, "a") as fh:
                    fh.write(f"{os.getpid()}\\n")

        def plan(self, belief, step):
            marker = self.options.die_marker
            if marker and not os.path.exists(marker):
                with open(marker, "w") as fh:
                    fh.write(f"killed {os.getpid()}\\n")
                os._exit(1)
            delay = float(os.environ.get("ECHO_SLEEP_S", "0"))
            if delay:
                time.sleep(delay)
            p = self._inner.plan(belief, step)
            g = self.options.gain
            bad = self.options.misbehave if step == 2 else ""
            if bad == "raises":
                raise RuntimeError("plan boom")
            if bad == "exits":
                raise SystemExit(0)
            if bad == "returns-none":
                return None
            if bad == "os-exit":
                os._exit(3)
            if bad == "sigkill":
                os.kill(os.getpid(), signal.SIGKILL)
            if bad == "ctrl-c-in-exec":  # a Ctrl-C that lands in code run from a string
                exec("raise KeyboardInterrupt")
            k_next = {"k-float": 3.5, "k-bool": True, "k-nan": float("nan")}.get(bad, p.k_next)
            u = np.zeros(3) if bad == "u3" else p.u * g
            k_seq = p.k_sequence + 1 if bad == "k-mismatch" else p.k_sequence
            return so.Plan(
                u=u,
                k_next=k_next,
                u_sequence=p.u_sequence * g,
                k_sequence=k_seq,
                status=p.status,
            )


    class NotAPlanner:
        pass


    class NoPlan(so.Planner):
        type_name = "no-plan"


    class BadOptions(so.Planner):
        type_name = "bad-options"
        Options = dict

        def plan(self, belief, step):
            raise AssertionError("never called")
    '''
)


def write_package(root: Path, module: str, entry_point: str | None = None) -> Path:
    """Write the package ``module`` into ``root`` (a folder to put on ``sys.path``).

    With ``entry_point``, also write a ``.dist-info`` registering ``Echo`` under that name
    in the ``scc_opt.planners`` entry-point group.
    """
    root.mkdir(parents=True, exist_ok=True)
    pkg = root / module
    pkg.mkdir()
    (pkg / "__init__.py").write_text(SOURCE)
    if entry_point:
        dist = root / f"{module}-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(
            f"[scc_opt.planners]\n{entry_point} = {module}:Echo\n"
        )
    return root


def write_planner(path: Path, type_name: str, **options) -> Path:
    """A planner TOML of ``type_name`` with ``options`` (strings, numbers)."""
    lines = [f'type = "{type_name}"']
    for key, value in options.items():
        lines.append(f"{key} = {value!r}" if not isinstance(value, str) else f'{key} = "{value}"')
    path.write_text("\n".join(lines) + "\n")
    return path
