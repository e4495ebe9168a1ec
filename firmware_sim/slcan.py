# The finger bus behind a pseudo-terminal that speaks slcan (Lawicel ASCII), like a CANable or USBtin adapter.
"""An slcan adapter served by the simulator.

The controller side opens the pty's path with python-can's ``slcan``
interface, exactly as it would a USB adapter. Commands (each ending in CR):
``O``/``L`` open, ``C`` close, ``S0``-``S8`` bitrate, ``V`` version, ``N``
serial number, ``F`` status flags, ``Z`` time stamps, and frames
``tIIILDD..`` (standard) / ``TIIIIIIIILDD..`` (extended), ``r``/``R``
remote. A CR answers success, BEL an error. Frames from the finger bus go
out as ``tIIILDD..`` while the channel is open.

Three threads, so that no direction ever waits on another: ``slcan-rx``
reads the host's commands and answers them, ``slcan-bus`` takes the finger
bus's frames, and both post their lines to a bounded outbox that only
``slcan-tx`` writes to the pty, without blocking (the master is
non-blocking; a line the pty takes in part is finished before the next).
When the host stops reading, the pty fills (Linux 6.x: 8 to 19 KB
host-bound, the line discipline's 4 KiB plus flip buffers that small
writes fill sooner; about 17 KB adapter-bound), then the outbox: a line
posted to a full outbox is dropped and counted, as a real adapter's
transmit buffer overflows, and the host's commands are still read and put
on the bus. Before, both threads wrote to the pty themselves: once it was
full, the answering thread blocked and stopped reading, the host's writes
filled the other direction and blocked too, and neither side read again.

The line rate, 4 fingers at 250 Hz on classic CAN: a line is 6 + 2n bytes
for n data bytes. Host to adapter per tick: SYNC (8 B), 4 setpoints and the
controller status (22 B each), 118 B, plus the controller's heartbeat
(12 B at 10 Hz): 29.6 kB/s. Adapter to host per tick: 4 states and 2 wrench
halves (22 B each) and a ``z`` CR for each of the 6 frames sent, 144 B,
plus 5 heartbeats (12 B at 10 Hz) and the heartbeat's answer: 36.6 kB/s,
37 % of a 1 Mbaud 8N1 UART (100 kB/s), which such a link would fill at
about 690 Hz (the CAN bus at 1 Mbit/s is full first, at about 640 Hz). A
pty has no baud rate: what limits it is python-can's reader, one read call
per byte, about 240 µs of CPU per 22-byte line on a loaded 2-core machine,
some 1.6 ms of every 4 ms tick.
"""

from __future__ import annotations

import os
import queue
import select
import threading
from collections import Counter

import can

BELL = b"\x07"
OK = b"\r"
#: Lines the outbox holds while the pty is full: 6 ticks of host-bound lines at 250 Hz (11 a tick), so
#: that a host that falls behind finds little more than the pty's backlog, stale already.
OUTBOX_LINES = 64
#: How long a thread waits for input or for room before it looks whether to stop (s).
POLL_S = 0.05


class SlcanAdapter:
    """Bridges a pty master (``fd``, made non-blocking) and ``bus`` (the
    simulator's side). ``outbox_lines``: host-bound lines held while the pty
    is full. Host-bound lines by kind (``frames`` from the bus, ``replies``
    to commands): ``queued`` counts those taken into the outbox (the host
    gets them once it reads), ``dropped`` those that overflowed it."""

    def __init__(self, fd: int, bus: can.BusABC, outbox_lines: int = OUTBOX_LINES):
        self.fd = fd
        self.bus = bus
        self.open = False
        self.bad_commands = 0
        self.frames_to_bus = 0
        self.queued: Counter = Counter()
        self.dropped: Counter = Counter()
        self._outbox: queue.Queue[bytes] = queue.Queue(maxsize=outbox_lines)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._from_host, daemon=True, name="slcan-rx"),
                         threading.Thread(target=self._from_bus, daemon=True, name="slcan-bus"),
                         threading.Thread(target=self._to_host, daemon=True, name="slcan-tx")]
        os.set_blocking(fd, False)

    def start(self) -> "SlcanAdapter":
        for thread in self._threads:
            thread.start()
        return self

    def shutdown(self) -> None:
        """Stop all directions (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)

    def summary(self) -> dict:
        """Counts so far (JSON-ready): frames put on the bus, host-bound
        frames and replies queued and dropped, bad commands."""
        return {"frames_to_bus": self.frames_to_bus, "frames_to_host": self.queued["frames"],
                "frames_dropped": self.dropped["frames"], "replies": self.queued["replies"],
                "replies_dropped": self.dropped["replies"], "bad_commands": self.bad_commands}

    def _from_host(self) -> None:
        pending = b""
        while not self._stop.is_set():
            try:
                if not select.select([self.fd], [], [], POLL_S)[0]:
                    continue
                chunk = os.read(self.fd, 4096)
            except BlockingIOError:
                continue
            except OSError:
                return
            pending += chunk
            while b"\r" in pending:
                line, pending = pending.split(b"\r", 1)
                self._post("replies", self._command(line.decode("ascii", "replace")))

    def _command(self, line: str) -> bytes:
        if not line:
            return OK
        head = line[0]
        try:
            if head in "OL":
                self.open = True
            elif head == "C":
                self.open = False
            elif head == "S" and line[1:] in tuple("012345678"):
                pass
            elif head == "V":
                return b"V1013\r"
            elif head == "N":
                return b"NSIM0\r"
            elif head == "F":
                return b"F00\r"
            elif head == "Z":
                pass
            elif head in "tTrR" and self.open:
                self.bus.send(_frame(line))
                self.frames_to_bus += 1
                return b"z\r" if head in "tr" else b"Z\r"
            else:
                raise ValueError(line)
        except (ValueError, IndexError, can.CanError):
            self.bad_commands += 1
            return BELL
        return OK

    def _from_bus(self) -> None:
        while not self._stop.is_set():
            message = self.bus.recv(timeout=POLL_S)
            if message is not None and self.open:
                self._post("frames", _line(message))

    def _post(self, kind: str, line: bytes) -> None:
        """Queue a host-bound line (``kind``: frames or replies); dropped and counted when the outbox is full."""
        try:
            self._outbox.put_nowait(line)
        except queue.Full:
            self.dropped[kind] += 1
        else:
            self.queued[kind] += 1

    def _to_host(self) -> None:
        while not self._stop.is_set():
            try:
                line = self._outbox.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if not self._write(line):
                return

    def _write(self, line: bytes) -> bool:
        """Write all of ``line``, waiting for room; False when stopped or the pty is gone."""
        while line and not self._stop.is_set():
            try:
                if select.select([], [self.fd], [], POLL_S)[1]:
                    line = line[os.write(self.fd, line):]
            except BlockingIOError:
                continue
            except OSError:
                return False
        return not line


def _line(message: can.Message) -> bytes:
    """The slcan line of a frame from the bus."""
    if message.is_extended_id:
        text = f"T{message.arbitration_id:08X}{message.dlc}{message.data.hex().upper()}\r"
    else:
        text = f"t{message.arbitration_id:03X}{message.dlc}{message.data.hex().upper()}\r"
    return text.encode("ascii")


def _frame(line: str) -> can.Message:
    """A can.Message from an slcan frame command."""
    extended = line[0] in "TR"
    width = 8 if extended else 3
    frame_id = int(line[1:1 + width], 16)
    length = int(line[1 + width])
    if not 0 <= length <= 8:
        raise ValueError(line)
    remote = line[0] in "rR"
    data = b"" if remote else bytes.fromhex(line[2 + width:2 + width + 2 * length])
    if len(data) != (0 if remote else length):
        raise ValueError(line)
    return can.Message(arbitration_id=frame_id, is_extended_id=extended, is_remote_frame=remote,
                       dlc=length, data=data)
