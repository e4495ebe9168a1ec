# Bus logs in the ecosystem's formats: every frame the controller sends or receives, written off the tick's path.
"""BusLog: the controller's frames, both directions, through python-can's writers.

``can.Logger`` picks the format from each file's extension: ``.log``
(candump ``-L``, what ``cantools decode`` and ``can.player`` read), ``.asc``,
``.blf``, ``.csv``, ``.trc`` (and ``.gz`` of the text ones). The tick only
queues a frame; a background thread writes it, so a writer's compression
or a slow disk never delays a tick. Frames are written in the order the
controller handled them (received frames when it took them from the bus,
sent frames when it sent them), which :mod:`controller.replay` relies on.
Timestamps (s since the epoch) are the interface's receive time and the
send time, never going back: a frame received before one the controller
handled earlier gets that one's time (python-can's writers need
non-decreasing times). ``is_rx`` marks the direction where the format keeps it.
"""

from __future__ import annotations

import queue
import re
import threading
from pathlib import Path
from typing import Sequence

import can

#: The formats named in messages (can.Logger takes its others too: .txt, .db, .mf4 with asammdf).
LOG_FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")


class BusLogError(ValueError):
    """A log file that cannot be written (unknown format, or the OS refuses it)."""


def log_channel(channel) -> str:
    """A channel name every format keeps: letters and digits (``vcan0``), else ``can0``."""
    name = re.sub(r"[^A-Za-z0-9]", "", str(channel or ""))
    return name if name and name[-1].isdigit() else "can0"


class BusLog:
    """Writes recorded frames to every file in ``paths`` under ``channel``'s name.

    Use as a context manager, or call :meth:`close` (safe twice), which
    writes what is still queued and closes the files.
    """

    def __init__(self, paths: Sequence[str | Path], channel: str = "can0"):
        self.channel = log_channel(channel)
        self.paths = [Path(path) for path in paths]
        self._writers: list[can.Listener] = []
        for path in self.paths:
            try:
                self._writers.append(can.Logger(path))
            except ValueError:
                self.close()
                raise BusLogError(f"--log: {str(path)!r}: unknown format; use one of {', '.join(LOG_FORMATS)}")
            except OSError as error:
                self.close()
                raise BusLogError(f"--log: cannot write {str(path)!r}: {error.strerror or error}")
        self.frames = 0
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._write, name="bus-log", daemon=True)
        self._thread.start()

    def record(self, frame: can.Message) -> None:
        """Queue one frame (sent: ``is_rx`` False); the caller must not change it afterwards."""
        self._queue.put(frame)

    def _write(self) -> None:
        last = 0.0
        while (frame := self._queue.get()) is not None:
            last = max(last, frame.timestamp)  # the writers need times that never go back
            copy = can.Message(timestamp=last, arbitration_id=frame.arbitration_id,
                               is_extended_id=frame.is_extended_id, is_remote_frame=frame.is_remote_frame,
                               is_error_frame=frame.is_error_frame, is_fd=frame.is_fd, is_rx=frame.is_rx,
                               dlc=frame.dlc, data=frame.data, channel=self.channel, check=False)
            for writer in self._writers:
                writer.on_message_received(copy)
            self.frames += 1

    def close(self) -> None:
        """Write the queue out and close every file."""
        thread = getattr(self, "_thread", None)
        if thread is not None and thread.is_alive():
            self._queue.put(None)
            thread.join()
        for writer in self._writers:
            writer.stop()
        self._writers = []

    def __enter__(self) -> "BusLog":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
