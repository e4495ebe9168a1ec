# Entry point of `python -m controller` and of its console script (pyproject.toml's [project.scripts]).
"""Run the controller's command line through :func:`hand_protocol.launch.run_command_line`:
a Ctrl-C while its modules load is one line and exit 130, not a traceback."""

import sys

from hand_protocol.launch import run_command_line


def main() -> int:
    """The exit code of ``controller.cli.main()``."""
    return run_command_line("controller.cli")


if __name__ == "__main__":
    sys.exit(main())
