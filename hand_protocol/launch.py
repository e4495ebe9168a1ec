# Starts a command line by its module's name, so a Ctrl-C while its modules load is one line, not a traceback.
"""For every ``__main__.py`` and console script of the project: the command
line's module (numba, numpy, scipy, cantools, python-can: a second or more)
is imported inside :func:`run_command_line`, so a Ctrl-C at any moment
before its ``main()`` takes over ends with one line and exit 130."""

from __future__ import annotations

import importlib
import sys

#: Exit status after SIGINT (128 + 2), as a shell reports it.
EXIT_INTERRUPTED = 130


def run_command_line(module: str) -> int:
    """Import ``module`` (e.g. ``"controller.cli"``) and return its ``main()``'s exit code."""
    try:
        return importlib.import_module(module).main()
    except KeyboardInterrupt:
        print("interrupted by SIGINT", file=sys.stderr)
        return EXIT_INTERRUPTED
