#!/usr/bin/env bash
# Write the two ray-traced channel maps of experiments/city-maps.toml with Sionna RT
# (pip install "scc-opt[rt]"; see docs/cli.md, "scc-opt map"). Run from the repository
# root. Each base station is at 25 m, the UAV plane at 30 m; each site was chosen so that
# the paper's 100 m circle around it crosses both line-of-sight and shadowed cells.
set -euo pipefail
scc-opt map sionna --scene munich --bs 0 -200 25 --altitude 30 \
    --frequency 3.5e9 --size 500 --cell 10 --samples 4e6 --max-depth 4 \
    --out experiments/maps/munich-rt.toml
scc-opt map sionna --scene florence --bs 100 0 25 --altitude 30 \
    --frequency 3.5e9 --size 500 --cell 10 --samples 4e6 --max-depth 4 \
    --out experiments/maps/florence-rt.toml
