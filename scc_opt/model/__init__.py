"""The model: UAV dynamics, the CRLB sensing model, the channel, scenarios and fleets.

design.md, sections "Model", "Sensing model" and "Channel models". Everything here is a
frozen dataclass validated at construction, with read-only arrays.

- :mod:`.dims`: the sizes of ``x``, ``u`` and ``y``;
- :mod:`.dynamics`: :class:`Dynamics`, :class:`GoalPrior`, :class:`Trajectory`;
- :mod:`.sensing`: :class:`SensingModel` (``R(k)``, SNR, AOA);
- :mod:`.channel`: path loss and channel knowledge maps;
- :mod:`.scenario`: :class:`Scenario` and :func:`load_scenario`;
- :mod:`.fleet`: :class:`Fleet`, ``M`` scenarios on one slot budget.
"""

from .channel import ChannelMap, load_channel_map
from .dims import NU, NX, NY
from .dynamics import Dynamics, GoalPrior, Trajectory
from .fleet import Fleet, load_fleet
from .scenario import (
    PATH_KEYS,
    SCENARIO_NAMES,
    SCENARIO_OVERRIDES,
    Scenario,
    load_scenario,
    resolve_paths,
    shipped_scenario_names,
)
from .sensing import MeasurementStructure, SensingModel

__all__ = [
    "NX",
    "NU",
    "NY",
    "Dynamics",
    "GoalPrior",
    "Trajectory",
    "SensingModel",
    "MeasurementStructure",
    "ChannelMap",
    "load_channel_map",
    "Scenario",
    "load_scenario",
    "shipped_scenario_names",
    "SCENARIO_NAMES",
    "SCENARIO_OVERRIDES",
    "PATH_KEYS",
    "resolve_paths",
    "Fleet",
    "load_fleet",
]
