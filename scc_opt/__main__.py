"""``python -m scc_opt`` = the ``scc-opt`` command."""

import sys

from .cli import main

code = main()
if code == 130:
    # CPython remembers a KeyboardInterrupt that escaped an exec() or eval() of a string
    # (dataclasses, namedtuple and multiprocessing build code that way) even when it was
    # caught, and `python -m` then dies by SIGINT instead of exiting with 130; running
    # code from a string again resets that memory (the `scc-opt` script exits with 130 as is)
    exec("pass")
sys.exit(code)
