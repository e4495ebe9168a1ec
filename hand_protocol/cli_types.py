# Argparse value types shared by the protocol's command lines (their bus: hand_protocol/bus_config.py).
"""For ``python -m controller``, ``python -m firmware_sim`` and ``python -m hand_protocol``,
which may not import each other.

Each type returns the value or raises ``argparse.ArgumentTypeError``, so
argparse prints ``error: argument --duration: must be a finite number > 0,
got 'nan'`` under a usage line and exits 2, before anything runs.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import sys
from pathlib import Path
from typing import Callable, NoReturn

from .extras import installed_distribution


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser (its subcommands' too) whose error is at most two
    lines: the usage if it fits on one, else the command and ``-h``, then the
    message; not the ten-line usage of a command with twenty options."""

    def error(self, message: str) -> NoReturn:
        usage = self.format_usage()
        if usage.count("\n") > 1:
            usage = f"usage: {self.prog} [options]  ({self.prog} -h lists them)\n"
        self.exit(2, f"{usage}{self.prog}: error: {message}\n")


def program_name(package: str) -> str:
    """The command line's name as the user invoked it: the console script's
    (``grasp-controller``) when it is one of this project's, else
    ``python -m <package>``."""
    invoked = Path(sys.argv[0]).name
    installed = installed_distribution()
    scripts = {entry.name for entry in installed.entry_points if entry.group == "console_scripts"} if installed else ()
    return invoked if invoked in scripts else f"python -m {package}"


def add_version(parser: argparse.ArgumentParser) -> None:
    """``--version``: the installed distribution's version, then exit 0."""
    installed = installed_distribution()
    version = installed.version if installed is not None else "(not installed)"
    parser.add_argument("--version", action="version", version=f"%(prog)s (grasp-force-can) {version}")


def positive_float(text: str) -> float:
    """A finite number > 0: a run length in s, a rate in Hz, a tolerance."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """The type of a whole number in ``low..high`` (no upper bound when ``high`` is None)."""
    bounds = f">= {low}" if high is None else f"in {low}..{high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number {bounds}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {value}")
        return value

    return parse


positive_int = integer(1)
non_negative_int = integer(0)


def _refuse(text: str, code: int) -> None:
    raise argparse.ArgumentTypeError(f"cannot write {text!r}: {os.strerror(code)}")


def writable_file(text: str) -> str:
    """A file path in an existing folder that may be written: checked before a
    run, so a long run is not lost to a typo in its report path."""
    path = Path(text)
    if path.is_dir():
        _refuse(text, errno.EISDIR)
    if not path.parent.is_dir():
        _refuse(text, errno.ENOTDIR if path.parent.exists() else errno.ENOENT)
    if not os.access(path if path.exists() else path.parent, os.W_OK):
        _refuse(text, errno.EACCES)
    return text


def writable_folder(text: str) -> str:
    """A folder that exists or can be made: its nearest existing ancestor is a
    folder that may be written."""
    path = Path(text)
    existing = next(folder for folder in (path, *path.parents) if folder.exists())
    if not existing.is_dir():
        _refuse(text, errno.ENOTDIR)
    if not os.access(existing, os.W_OK | os.X_OK):
        _refuse(text, errno.EACCES)
    return text


def check_bus_numbers(namespace: argparse.Namespace) -> None:
    """python-can's ``-b/--bitrate`` and ``--data-bitrate`` take any integer;
    raises ValueError naming the option unless it is > 0."""
    for name, flag in (("bitrate", "-b/--bitrate"), ("data_bitrate", "--data-bitrate")):
        value = getattr(namespace, name, None)
        if value is not None and value <= 0:
            raise ValueError(f"{flag}: must be > 0, got {value}")
