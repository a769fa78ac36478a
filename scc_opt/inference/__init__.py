"""State inference: the Kalman filter as variational free-energy minimisation.

design.md, section "Inference". :class:`Belief` is the validated Gaussian posterior;
:func:`predict` and :func:`update` are the filter's equations (computed in
:mod:`scc_opt.core.gaussian`); :func:`free_energy` and :func:`gaussian_vfe` give the VFE.
"""

from .kalman import (
    Belief,
    free_energy,
    gaussian_vfe,
    innovation_nis,
    measurement_update,
    posterior_covariance,
    predict,
    selected_rows,
    selection_index,
    update,
    update_selected,
)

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
]
