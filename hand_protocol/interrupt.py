# SIGTERM ends a command line as Ctrl-C does, and the one line and exit code of an interrupted command.
"""Shared by ``python -m controller``, ``python -m firmware_sim`` and
``python -m hand_protocol``. A command's ``main()`` runs inside
:func:`sigterm_interrupts`, where SIGTERM raises :class:`Terminated` (a
KeyboardInterrupt) in the main thread: the ``finally`` and ``with``
blocks that end a run (reports, summaries, logs, buses) run as after
Ctrl-C. A command that treats a stop as its normal end (the tick loop, the
simulator) catches it; elsewhere :func:`report_interrupt` gives the line
and the exit code a shell gives a process killed by that signal.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from typing import Iterator

#: 128 + the signal's number, as a shell reports a process the signal ended.
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (raised in the main thread, wherever it was)."""


def _raise_terminated(number: int, frame) -> None:
    raise Terminated()


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Inside it SIGTERM raises :class:`Terminated` in the main thread; the
    handler that was there comes back on exit. Outside the main thread
    (where Python delivers signals) it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def report_interrupt(interrupt: KeyboardInterrupt) -> int:
    """Write the one line of a command stopped by ``interrupt`` to stderr (on
    a new line after a terminal's ``^C``); return its exit code, 130 for
    SIGINT and 143 for SIGTERM."""
    name, code = ("SIGTERM", EXIT_SIGTERM) if isinstance(interrupt, Terminated) else ("SIGINT", EXIT_SIGINT)
    new_line = "\n" if sys.stderr.isatty() else ""
    print(f"{new_line}interrupted by {name}", file=sys.stderr)
    return code
