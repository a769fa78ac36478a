"""Write ``experiments/maps/ckm-ridge.toml``: the second CKM of the ``ckm-learning`` experiment.

An SNR offset in dB on a 10 m grid over [-250, 250]^2 m (base station at the origin),
designed to show when exploring pays (design.md, "Channel-map learning"):

* a shadow of -8 dB on the flight's own circle (range 100 m) over the azimuths 1.6 to 2.6
  rad, smooth (Gaussian in range, 25 m wide; smoothstep edges 0.3 rad wide in azimuth);
* a ridge of +8 dB just outside it, a Gaussian band centred on range 135 m (15 m wide) over
  the same azimuths.

A base station that knows the map flies the shadow on the outside, along the ridge; one that
only learns where it flies sees the ridge's flank, 35 m from its track, through the prior's
30 m length scale only. Run from the repository root: ``python scripts/make_ckm_ridge.py``.
"""

from pathlib import Path

import numpy as np
from make_ckm_zones import write_map  # the same grid and file layout (run from the root)

SHADOW_DB, RIDGE_DB = -8.0, 8.0
SHADOW_RANGE, SHADOW_WIDTH = 100.0, 25.0
RIDGE_RANGE, RIDGE_WIDTH = 135.0, 15.0
PSI_LO, PSI_HI, EDGE = 1.6, 2.6, 0.3


def arc(phi):
    """1 inside [PSI_LO, PSI_HI], 0 outside, smoothstep across edges EDGE wide."""
    t = np.clip(np.minimum(phi - PSI_LO, PSI_HI - phi) / EDGE + 0.5, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def offset_db(X, Y):
    r, phi = np.hypot(X, Y), np.mod(np.arctan2(Y, X), 2 * np.pi)
    shadow = SHADOW_DB * np.exp(-(((r - SHADOW_RANGE) / SHADOW_WIDTH) ** 2))
    ridge = RIDGE_DB * np.exp(-(((r - RIDGE_RANGE) / RIDGE_WIDTH) ** 2))
    return arc(phi) * (shadow + ridge)


def main(path=Path("experiments/maps/ckm-ridge.toml")):
    comments = [
        "Second CKM of the ckm-learning experiment: SNR offset in dB, BS at the origin",
        "(written by scripts/make_ckm_ridge.py). A -8 dB shadow on the 100 m circle and a",
        "+8 dB ridge at 135 m, both over the azimuths 1.6 to 2.6 rad.",
    ]
    description = "ckm-ridge: -8 dB shadow on the track, +8 dB ridge 35 m outside it"
    write_map(path, comments, description, offset_db)


if __name__ == "__main__":
    main()
