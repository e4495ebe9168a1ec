# Entry point of `python -m firmware_sim` and of its console script (pyproject.toml's [project.scripts]).
"""Run the simulator's command line through :func:`hand_protocol.launch.run_command_line`:
a Ctrl-C while its modules load is one line and exit 130, not a traceback."""

import sys

from hand_protocol.launch import run_command_line


def main() -> int:
    """The exit code of ``firmware_sim.cli.main()``."""
    return run_command_line("firmware_sim.cli")


if __name__ == "__main__":
    sys.exit(main())
