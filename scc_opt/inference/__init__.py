"""State inference: the Kalman filter as variational free-energy minimisation.

design.md, section "Inference". :class:`Belief` is the validated Gaussian posterior;
:func:`predict` and :func:`update` are the filter's equations (computed in
:mod:`scc_opt.core.gaussian`); :func:`free_energy` and :func:`gaussian_vfe` give the VFE.
:mod:`.channel_map` learns the channel knowledge map (design.md, "Channel-map learning"):
:class:`MapBelief`, its update (exported as :func:`update_map`) and the information gain.
"""

from ..core.gaussian import (
    innovation_nis,
    measurement_update,
    posterior_covariance,
    predict,
    selected_rows,
    selection_index,
    update,
    update_selected,
)
from ..model.channel import map_grid
from .channel_map import (
    MapBelief,
    clamp_to_grid,
    expected_inverse_gain,
    information_gain,
    information_gain_grad,
    inside_grid,
    map_prior,
    planned_cov,
    position_xy,
    reading_variance,
)
from .channel_map import update as update_map
from .kalman import Belief, free_energy, gaussian_vfe

__all__ = [
    "Belief",
    "predict",
    "update",
    "update_selected",
    "selected_rows",
    "selection_index",
    "measurement_update",
    "innovation_nis",
    "free_energy",
    "gaussian_vfe",
    "posterior_covariance",
    "MapBelief",
    "map_grid",
    "map_prior",
    "clamp_to_grid",
    "planned_cov",
    "inside_grid",
    "position_xy",
    "reading_variance",
    "update_map",
    "information_gain",
    "information_gain_grad",
    "expected_inverse_gain",
]
