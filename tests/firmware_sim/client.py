# A small scripted controller built on hand_protocol alone, to drive the simulator in tests.
"""ScriptedClient: sends NMT, SYNC, setpoints and requests; collects and
decodes whatever comes back, keeping typed decode errors apart."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import can

from hand_protocol import DecodeError, Decoder, Nmt, NmtCommand, Sync, encode


@dataclass
class Received:
    """time: s (time.monotonic); message: decoded message or None; error: DecodeError or None."""

    time: float
    frame: can.Message
    message: object = None
    error: DecodeError | None = None


@dataclass
class ScriptedClient:
    bus: can.BusABC
    decoder: Decoder = field(default_factory=Decoder)
    log: list = field(default_factory=list)
    tick: int = 0

    def send(self, message) -> float:
        frame_id, data = encode(message)
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        return time.monotonic()

    def send_raw(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def start_all(self) -> None:
        self.send(Nmt(NmtCommand.START, 0))

    def sync(self) -> float:
        self.tick += 1
        return self.send(Sync(self.tick % 65536))

    def collect(self, duration: float) -> list[Received]:
        """Everything received for ``duration`` s."""
        end = time.monotonic() + duration
        got = []
        while (left := end - time.monotonic()) > 0:
            frame = self.bus.recv(timeout=left)
            if frame is None:
                continue
            item = Received(time.monotonic(), frame)
            try:
                item.message = self.decoder.decode(frame.arbitration_id, frame.data)
            except DecodeError as error:
                item.error = error
                item.message = getattr(error, "message", None)
            got.append(item)
        self.log += got
        return got

    def wait_for(self, kind: type, timeout: float) -> bool:
        """Collect until a message of ``kind`` arrives (True) or ``timeout`` s pass."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            if messages_of(self.collect(min(left, 0.01)), kind):
                return True
        return False

    def sync_and_collect(self, window: float = 0.02) -> tuple[float, list[Received]]:
        sent = self.sync()
        return sent, self.collect(window)


def messages_of(items, kind):
    """The decoded messages of one class among received items."""
    return [item.message for item in items if isinstance(item.message, kind) and item.error is None]
