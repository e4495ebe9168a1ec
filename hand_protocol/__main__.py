# Entry point of `python -m hand_protocol`.
"""Run the protocol's command line. ``main()`` handles a signal itself; a Ctrl-C
while its modules load (numba, numpy, python-can: about a second) ends here
with one line and exit 130, not a traceback."""

import sys

try:
    from .cli import main

    code = main()
except KeyboardInterrupt:
    print("interrupted by SIGINT", file=sys.stderr)
    code = 130
sys.exit(code)
