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

A log never costs the run, and never claims frames it did not write: the
queue holds at most ``queue_frames`` frames, and a frame that finds it full
is dropped and counted (the tick never waits for the disk); a file whose
writer fails (a full disk: ``ENOSPC``, any error of the writer, or a writer
still busy when the log is closed) is written no more, its error and the
frames it did get are kept, and the other files go on. :attr:`BusLog.complete`
says whether every file holds every frame; the command line's exit code
for a run whose log is not complete is :data:`EXIT_LOG_INCOMPLETE`.
"""

from __future__ import annotations

import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import can

#: The formats named in messages (can.Logger takes its others too: .txt, .db, .mf4 with asammdf).
LOG_FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")
#: Frames queued for the writer at most: 5 s of a 250 Hz run (13 frames a tick), 3.8 MB (233 bytes a frame).
QUEUE_FRAMES = 16_384
#: How long closing waits for the writer to write out the queue (s).
CLOSE_TIMEOUT_S = 30.0
#: The exit code of a run that went on to its end but whose --log files miss frames.
EXIT_LOG_INCOMPLETE = 3


class BusLogError(ValueError):
    """A log file that cannot be written (unknown format, or the OS refuses it)."""


def log_channel(channel) -> str:
    """A channel name every format keeps: letters and digits (``vcan0``), else ``can0``."""
    name = re.sub(r"[^A-Za-z0-9]", "", str(channel or ""))
    return name if name and name[-1].isdigit() else "can0"


@dataclass
class LogFile:
    """One file of a log: its writer, the frames handed to it, and the error
    that ended it (None: none; with one the file holds at most those frames)."""

    path: Path
    writer: can.Listener
    written: int = 0
    error: str | None = None

    def fail(self, error: Exception) -> str:
        """Write no more to this file (the first error stays); returns a one-line message."""
        text = (error.strerror or str(error)) if isinstance(error, OSError) else f"{type(error).__name__}: {error}"
        if self.error is None:
            self.error = text
        return f"--log {self.path}: {text}; the run goes on without this file"


class BusLog:
    """Writes recorded frames to every file in ``paths`` under ``channel``'s name.

    Use as a context manager, or call :meth:`close` (safe twice), which
    writes what is still queued and closes the files. ``on_error`` gets a
    one-line message when a file fails and when the first frame is dropped
    (from the writer's thread or the tick's).
    """

    def __init__(self, paths: Sequence[str | Path], channel: str = "can0", *, queue_frames: int = QUEUE_FRAMES,
                 on_error: Callable[[str], None] = lambda line: None):
        self.channel = log_channel(channel)
        self.paths = [Path(path) for path in paths]
        self.files: list[LogFile] = []
        self.on_error = on_error
        self.recorded = 0  # frames handed to record
        self.dropped = 0  # of them, those that found the queue full
        self._closed = False
        for path in self.paths:
            try:
                self.files.append(LogFile(path, can.Logger(path)))
            except ValueError:
                self.close()
                raise BusLogError(f"--log: {str(path)!r}: unknown format; use one of {', '.join(LOG_FORMATS)}")
            except OSError as error:
                self.close()
                raise BusLogError(f"--log: cannot write {str(path)!r}: {error.strerror or error}")
        self._queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self._thread = threading.Thread(target=self._write, name="bus-log", daemon=True)
        self._thread.start()

    @property
    def queue_frames(self) -> int:
        return self._queue.maxsize

    def record(self, frame: can.Message) -> None:
        """Queue one frame (sent: ``is_rx`` False), or count it dropped when
        the queue is full; the caller must not change it afterwards."""
        self.recorded += 1
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1
            if self.dropped == 1:
                self.on_error(f"--log: the writer is {self.queue_frames} frames behind; frames are dropped "
                              "(counted in the report's log.dropped)")

    def _write(self) -> None:
        last = 0.0
        while (frame := self._queue.get()) is not None:
            last = max(last, frame.timestamp)  # the writers need times that never go back
            copy = can.Message(timestamp=last, arbitration_id=frame.arbitration_id,
                               is_extended_id=frame.is_extended_id, is_remote_frame=frame.is_remote_frame,
                               is_error_frame=frame.is_error_frame, is_fd=frame.is_fd, is_rx=frame.is_rx,
                               dlc=frame.dlc, data=frame.data, channel=self.channel, check=False)
            for file in self.files:
                if file.error is not None:
                    continue
                try:
                    file.writer.on_message_received(copy)
                except Exception as error:  # the thread's boundary: any writer's failure ends that file only
                    self.on_error(file.fail(error))
                else:
                    file.written += 1

    @property
    def complete(self) -> bool:
        """Every file holds every recorded frame (meaningful once closed)."""
        return not self.dropped and all(file.error is None and file.written == self.recorded for file in self.files)

    def problem(self, file: LogFile) -> str | None:
        """One line on what ``file`` misses, None when it holds every frame."""
        if file.error is not None:
            return f"{file.error}; the file holds at most {file.written} of {self.recorded} frames"
        if file.written < self.recorded:
            return (f"{file.written} of {self.recorded} frames written, {self.dropped} dropped when the writer "
                    f"was {self.queue_frames} frames behind")
        return None

    def summary(self) -> dict:
        """JSON-ready: frames recorded and dropped, the queue's size (frames),
        whether the log is complete, and each file's frames and error."""
        return {"frames": self.recorded, "dropped": self.dropped, "queue_frames": self.queue_frames,
                "complete": self.complete,
                "files": [{"path": str(file.path), "frames": file.written, "error": file.error}
                          for file in self.files]}

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Write the queue out (waiting at most ``timeout_s`` s for the
        writer) and close every file; a file whose writer is still busy
        then (left open), or fails to close, keeps that as its error."""
        if self._closed:
            return
        self._closed = True
        thread = getattr(self, "_thread", None)
        if thread is not None and thread.is_alive():
            deadline = time.monotonic() + timeout_s
            try:
                self._queue.put(None, timeout=timeout_s)
            except queue.Full:
                pass
            thread.join(max(0.0, deadline - time.monotonic()))
        busy = thread is not None and thread.is_alive()
        for file in self.files:
            try:
                if busy:
                    raise TimeoutError(f"the writer was still busy {timeout_s:g} s after the run")
                file.writer.stop()
            except Exception as error:  # a full disk shows when the last buffered frames are flushed
                if file.error is None:
                    self.on_error(file.fail(error))

    def __enter__(self) -> "BusLog":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
