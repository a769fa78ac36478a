"""Per-step plan latency of the shipped planners (same as ``scc-opt bench``).

Usage: ``python benchmarks/bench_planners.py [--steps 400] [--repeat 2] [--planners ...]``
"""

import sys

from scc_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
