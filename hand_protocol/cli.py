# `python -m hand_protocol` (grasp-hand-protocol): the protocol table, the DBC's path and the bus-load budget.
"""Command line of the protocol package."""

import sys
from pathlib import Path
from typing import Sequence

from .bus_load import DEFAULT_BITRATE, DEFAULT_DATA_BITRATE, budget_table
from .cli_types import ArgumentParser, add_version, positive_int, program_name, writable_file
from .database import dbc_path
from .interrupt import report_interrupt, sigterm_interrupts
from .table import protocol_table


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    try:
        with sigterm_interrupts():
            return _command(argv)
    except KeyboardInterrupt as interrupt:
        return report_interrupt(interrupt)


def _command(argv: Sequence[str] | None) -> int:
    parser = ArgumentParser(prog=program_name("hand_protocol"))
    add_version(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    table = commands.add_parser("table", help="print (or write) the Markdown protocol table")
    table.add_argument("--out", type=writable_file, help="write to this file instead of stdout")
    commands.add_parser("dbc", help="print the path of the shipped DBC file")
    budget = commands.add_parser("budget", help="the bus load of 4 and 8 fingers at 250, 500 and 1000 Hz, "
                                                "classic CAN and CAN FD with bit-rate switching")
    budget.add_argument("-b", "--bitrate", type=positive_int, default=DEFAULT_BITRATE,
                        help=f"(nominal) bitrate, bit/s (default {DEFAULT_BITRATE})")
    budget.add_argument("--data-bitrate", type=positive_int, default=DEFAULT_DATA_BITRATE,
                        help=f"CAN FD data-phase bitrate, bit/s (default {DEFAULT_DATA_BITRATE})")
    arguments = parser.parse_args(argv)
    if arguments.command == "dbc":
        print(dbc_path())
    elif arguments.command == "budget":
        if arguments.data_bitrate < arguments.bitrate:
            parser.error(f"--data-bitrate: must be at least the bitrate {arguments.bitrate}, "
                         f"got {arguments.data_bitrate}")
        sys.stdout.write(budget_table(arguments.bitrate, arguments.data_bitrate))
    elif arguments.out:
        Path(arguments.out).write_text(protocol_table())
    else:
        sys.stdout.write(protocol_table())
    return 0

