"""``scc-opt bench``: plan latency of the shipped planners.

- :mod:`.planners`: per-step plan latency (the default);
- :mod:`.compare`: ``--compare``, the control QP's backends side by side;
- :mod:`.fleet`: ``--fleet``, median time per slot of the fleet planners.
"""
