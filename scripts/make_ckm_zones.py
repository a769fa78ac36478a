"""Write ``experiments/maps/ckm-zones.toml``: the CKM of the ``ckm-zones`` scenario.

An SNR offset in dB on a 10 m grid over [-250, 250]^2 m (base station at the origin):

* a poor zone, a blockage of -12 dB over the azimuth sector centred on 3 pi / 4;
* a good zone, +6 dB over the sector centred on 7 pi / 4;

each sector pi / 2 wide with smooth (smoothstep) edges 0.3 rad wide, 0 dB elsewhere.
The paper's UAV circles the base station once in 628 steps, so it crosses both zones.

Run from the repository root: ``python scripts/make_ckm_zones.py``.
"""

from pathlib import Path

import numpy as np

POOR_DB, GOOD_DB = -12.0, 6.0
POOR_CENTRE, GOOD_CENTRE = 3 * np.pi / 4, 7 * np.pi / 4
HALF_WIDTH, EDGE = np.pi / 4, 0.3


def sector(phi, centre):
    """1 inside the sector, 0 outside, smoothstep across an edge EDGE wide."""
    d = np.abs(np.angle(np.exp(1j * (phi - centre))))  # angular distance in [0, pi]
    t = np.clip((HALF_WIDTH + EDGE / 2 - d) / EDGE, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def offset_db(X, Y):
    phi = np.arctan2(Y, X)
    return POOR_DB * sector(phi, POOR_CENTRE) + GOOD_DB * sector(phi, GOOD_CENTRE)


def write_map(path: Path, comments: list[str], description: str, offset) -> None:
    """Write a map file: ``offset(X, Y)`` (dB) on the 10 m grid over [-250, 250]^2 m, with
    the ``comments`` lines (without ``#``) and ``description`` on top."""
    x = np.arange(-250.0, 250.0 + 1e-9, 10.0)
    y = x.copy()
    Xg, Yg = np.meshgrid(x, y)  # rows follow y, columns follow x
    o = offset(Xg, Yg)
    lines = [f"# {c}" for c in comments] + [
        f'description = "{description}"',
        "x = [" + ", ".join(f"{v:g}" for v in x) + "]",
        "y = [" + ", ".join(f"{v:g}" for v in y) + "]",
        "offset_db = [",
    ]
    lines += ["  [" + ", ".join(f"{v:.4f}" for v in row) + "]," for row in o]
    lines.append("]")
    path.write_text("\n".join(lines) + "\n")


def main(path=Path("experiments/maps/ckm-zones.toml")):
    comments = [
        "CKM of the ckm-zones scenario: SNR offset in dB, BS at the origin (written by",
        "scripts/make_ckm_zones.py). A -12 dB blockage over the azimuth sector centred on",
        "3 pi/4 and a +6 dB zone centred on 7 pi/4, each pi/2 wide with 0.3 rad smooth edges.",
    ]
    write_map(path, comments, "ckm-zones: -12 dB blockage at 3pi/4, +6 dB at 7pi/4", offset_db)


if __name__ == "__main__":
    main()
