"""``scc-opt bench --compare``: the control-QP backends side by side with peer solvers.

On closed-loop beliefs of a planner (its own run on the scenario), each contender solves
the same control QP for the same belief, in turn, in one process (interleaved, so a drift
of the machine's speed hits every contender alike):

* ours: every backend of :data:`~scc_opt.planning.control.backends.BACKENDS`, timed around
  the control loop's whole ``solve`` (data fill, solve, KKT certificate, fallback);
* peers, when installed (the ``bench`` extra): ``qpsolvers`` with DAQP and PIQP on
  the condensed QP (timed around ``solve_qp`` alone, the condensed data given).

Reported per contender: median and p95 milliseconds, the median of the per-belief ratio to
the ``clarabel`` backend, and ``max |u0 - u0_ref|`` against a reference: DAQP's active set
solved exactly (:func:`~scc_opt.planning.control.condensed.polish`), kept only where its
KKT residual is below 1e-12. Peers that are not installed are skipped with a note.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import time

import numpy as np

from ..inference import Belief
from ..model import Scenario
from ..planning.control.backends import BACKENDS
from ..planning.control.condensed import kkt_residual, polish
from ..planning.control.loop import ControlLoop
from ..planning.specs import load_planner_spec
from ..simulation.single import simulate

__all__ = ["compare_backends", "PEERS"]

#: qpsolvers solver name -> keyword settings (tight where the defaults are loose)
PEERS = {
    "daqp": {},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "eps_duality_gap_abs": 1e-10},
}


def _beliefs(spec, scenario, steps, every):
    planner = spec.build(scenario)
    run = simulate(scenario, planner, seed=0, steps=steps)
    out = []
    for t in range(0, steps, every):
        u_prev = run.u[t - 1] if t > 0 else np.zeros(2)
        out.append((Belief(run.means[t], run.covs[t]), t, u_prev))
    return out


def compare_backends(planner: str, scenario: Scenario, steps: int = 200, every: int = 2):
    """Rows ``{"contender", "median_ms", "p95_ms", "ratio_to_clarabel", "max_u0_err",
    "statuses"}`` for the control QP of ``planner``, and a list of notes."""
    spec = load_planner_spec(planner)
    if spec.type != "efe":
        raise ValueError(f"--compare needs a planner of type 'efe', got {spec.type!r}")
    beliefs = _beliefs(spec, scenario, steps, every)
    copts = spec.build(scenario).options.control
    loops = {}
    for name in BACKENDS:
        loops[name] = ControlLoop(scenario, dataclasses.replace(copts, backend=name))
    notes = []
    qp_solve = None
    if importlib.util.find_spec("qpsolvers") is None:
        notes.append("qpsolvers not installed (pip install '.[bench]'): peers skipped")
        peers = []
    else:
        from qpsolvers import available_solvers, solve_qp

        qp_solve = solve_qp
        peers = [p for p in PEERS if p in available_solvers]
        for p in PEERS:
            if p not in available_solvers:
                notes.append(f"qpsolvers solver {p!r} not installed: skipped")
    cq = loops["daqp"].exact.cq
    times = {c: [] for c in [*loops, *(f"qpsolvers+{p}" for p in peers)]}
    u0 = {c: [] for c in times}
    status = {c: {} for c in times}
    refs = []
    for b, t, u_prev in beliefs:
        xd = loops["daqp"].desired.window(t)
        data = cq.fill(b.mean, b.cov, xd, u_prev)
        ref = _reference(loops["daqp"], data, b, xd, u_prev)
        refs.append(ref)
        for name, loop in loops.items():
            loop.reset()
            loop.u_prev = np.array(u_prev, dtype=float)
            t0 = time.perf_counter()
            res = loop.solve(b, t)
            times[name].append(time.perf_counter() - t0)
            u0[name].append(res.U[0] if res.status == "optimal" else None)
            status[name][res.status] = status[name].get(res.status, 0) + 1
        for p in peers:
            c = f"qpsolvers+{p}"
            A, bu = (data.A, data.b) if data.b.size else (None, None)
            t0 = time.perf_counter()
            x = qp_solve(data.H, data.f, A, bu, solver=p, **PEERS[p])
            times[c].append(time.perf_counter() - t0)
            ok = x is not None and np.all(np.isfinite(x))
            u0[c].append(np.asarray(x)[:2] if ok else None)
            key = "optimal" if ok else "failed"
            status[c][key] = status[c].get(key, 0) + 1
    base = np.array(times["clarabel"])
    rows = []
    for c in times:
        ts = np.array(times[c])
        errs = [
            np.abs(u - r).max()
            for u, r in zip(u0[c], refs, strict=True)
            if u is not None and r is not None
        ]
        rows.append(
            {
                "contender": c,
                "median_ms": float(np.median(ts) * 1e3),
                "p95_ms": float(np.percentile(ts, 95) * 1e3),
                "ratio_to_clarabel": float(np.median(ts / base)),
                "max_u0_err": float(max(errs)) if errs else float("nan"),
                "statuses": status[c],
            }
        )
    n_ref = sum(r is not None for r in refs)
    notes.append(f"{len(beliefs)} beliefs, {n_ref} with a certified reference (KKT <= 1e-12)")
    return rows, notes


def _reference(loop, data, b, xd, u_prev):
    """Exact ``u0``: DAQP's active set solved exactly, if certified to 1e-12."""
    loop.exact.reset()
    sol = loop.exact.solve(b.mean, b.cov, xd, u_prev)
    if not np.all(np.isfinite(sol.u)):
        return None
    pol = polish(data, sol.u, act_tol=1e-9)
    if pol is None or kkt_residual(data, pol[0], pol[1]) > 1e-12:
        return None
    return pol[0][:2]
