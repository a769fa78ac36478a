"""Plumbing with no model knowledge, used by every layer above it.

- :mod:`.errors`: :class:`ConfigError`, :class:`PlanningError`, :class:`SimulationError`;
- :mod:`.validation`: the checks every value from a file, the CLI or the API passes;
- :mod:`.tomlio`: guarded TOML reading;
- :mod:`.files`: results folders and output files that never destroy a user's file;
- :mod:`.jsonable`: numpy values to JSON and back;
- :mod:`.resources`: where named configs are found (``./planners``, the installed copy);
- :mod:`.gaussian`: the Kalman predict and update equations (linear-Gaussian algebra).

This package's ``__init__`` imports nothing, so ``scc_opt.cli`` can start without numpy.
"""
