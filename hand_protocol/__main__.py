# `python -m hand_protocol`: the protocol table and the DBC's path.
"""Command line of the protocol package."""

import sys
from pathlib import Path

from .cli_types import ArgumentParser, writable_file
from .database import dbc_path
from .table import protocol_table


def main() -> int:
    parser = ArgumentParser(prog="python -m hand_protocol")
    commands = parser.add_subparsers(dest="command", required=True)
    table = commands.add_parser("table", help="print (or write) the Markdown protocol table")
    table.add_argument("--out", type=writable_file, help="write to this file instead of stdout")
    commands.add_parser("dbc", help="print the path of the shipped DBC file")
    arguments = parser.parse_args()
    if arguments.command == "dbc":
        print(dbc_path())
    elif arguments.out:
        Path(arguments.out).write_text(protocol_table())
    else:
        sys.stdout.write(protocol_table())
    return 0


sys.exit(main())
