"""Sizes of the model's vectors and the physical constants every part shares.

State ``x = [rho, psi, v_rho, omega]`` (``NX = 4``), input ``u = [a_rho, a_omega]``
(``NU = 2``), measurement ``y = [range, angle]`` (``NY = 2``).
"""

__all__ = ["NX", "NU", "NY", "SPEED_OF_LIGHT"]

NX, NU, NY = 4, 2, 2
SPEED_OF_LIGHT = 3e8
