# A progress line for the command lines: redrawn in place on a terminal, one plain line at a time in a log.
"""Shared by ``python -m controller`` and ``python -m firmware_sim``, which may not import each other."""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

LOG_EVERY_S = 5.0
#: The live redraw period (s) of a long command's steps (benchmarks, the report).
STEP_EVERY_S = 0.2


class Progress:
    """On a terminal, one line redrawn with ``\\r`` at most every
    ``live_every_s`` s; on anything else (a CI log, ``| tee``) a line with its
    own newline at most every ``log_every_s`` s. ``stream``: default stderr
    at construction; ``clock``: s."""

    def __init__(self, live_every_s: float, log_every_s: float = LOG_EVERY_S, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        self.live = self.stream.isatty()
        self.every_s = live_every_s if self.live else log_every_s
        self.clock = clock
        self.shown = clock()
        self.open = False
        self._width = 0  # of the live line shown last, blanked by a shorter one

    def due(self) -> bool:
        """True when the period since the last line (or the start) has passed."""
        return self.clock() - self.shown >= self.every_s

    def show(self, text: str) -> None:
        """Show ``text`` now, due or not (the caller shows the last line always)."""
        self.shown = self.clock()
        self.stream.write(f"\r{text:<{self._width}}" if self.live else f"{text}\n")
        self.stream.flush()
        self.open = self.live
        self._width = len(text) if self.live else 0

    def step(self, text: str) -> None:
        """Show ``text`` if due: the steps of a long command (a benchmark's
        cases, the report's runs), most of which go unshown."""
        if self.due():
            self.show(text)

    def end(self) -> None:
        """End the live line with its newline (a log's lines have theirs)."""
        if self.open:
            self.stream.write("\n")
            self.stream.flush()
            self.open = False
