"""``python -m scc_opt`` = the ``scc-opt`` command."""

import sys

from .cli import main

sys.exit(main())
