# SIGINT and SIGTERM as a request to stop at the next tick boundary.
"""StopOnSignals: a context manager and a callable the tick loop asks
between ticks. Inside it, SIGINT and SIGTERM only record their name; the
loop ends after the tick under way, the run applies its safe state and
writes its report. The handlers that were there come back on exit. Outside
the main thread (where Python delivers signals) it installs nothing and
never asks to stop.
"""

from __future__ import annotations

import signal
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopOnSignals:
    """``received``: the name of the first signal that asked to stop (e.g. "SIGTERM"), or None."""

    def __init__(self, signals: tuple[signal.Signals, ...] = STOP_SIGNALS):
        self.signals = signals
        self.received: str | None = None
        self._previous: dict = {}

    def __enter__(self) -> "StopOnSignals":
        if threading.current_thread() is threading.main_thread():
            for number in self.signals:
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exception) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def __call__(self) -> bool:
        """True once a stop signal arrived."""
        return self.received is not None

    def _handle(self, number: int, frame) -> None:
        if self.received is None:
            self.received = signal.Signals(number).name
