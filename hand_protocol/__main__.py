# `python -m hand_protocol`: the protocol table, the DBC's path and the bus-load budget.
"""Command line of the protocol package."""

import sys
from pathlib import Path

from .bus_load import DEFAULT_BITRATE, DEFAULT_DATA_BITRATE, budget_table
from .cli_types import ArgumentParser, positive_int, writable_file
from .database import dbc_path
from .table import protocol_table


def main() -> int:
    parser = ArgumentParser(prog="python -m hand_protocol")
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
    arguments = parser.parse_args()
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


sys.exit(main())
