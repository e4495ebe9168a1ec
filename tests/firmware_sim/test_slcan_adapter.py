# The slcan (Lawicel ASCII) adapter: commands, frames both ways, errors answered with BEL, a host that stops reading.
import os
import select
import time
import tty
from collections import Counter

import can
import pytest

from firmware_sim.slcan import SlcanAdapter


def _read_until(fd, count, timeout=2.0):
    data = b""
    while data.count(b"\r") + data.count(b"\x07") < count:
        ready, _, _ = select.select([fd], [], [], timeout)
        if not ready:
            break
        data += os.read(fd, 4096)
    return data


@pytest.fixture
def adapter(buses):
    master, slave = os.openpty()
    tty.setraw(slave)
    peer = buses()
    bridge = SlcanAdapter(master, buses()).start()
    yield slave, peer, bridge
    bridge.shutdown()
    peer.shutdown()
    bridge.bus.shutdown()
    os.close(slave)
    os.close(master)


def test_commands_and_frames(adapter):
    slave, peer, bridge = adapter
    os.write(slave, b"C\rS8\rV\rN\rF\rO\r")
    assert _read_until(slave, 6) == b"\r\rV1013\rNSIM0\rF00\r\r"
    os.write(slave, b"t1232AB0C\r")
    assert _read_until(slave, 1) == b"z\r"
    frame = peer.recv(1.0)
    assert (frame.arbitration_id, bytes(frame.data), frame.is_extended_id) == (0x123, b"\xab\x0c", False)
    peer.send(can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False))
    assert _read_until(slave, 1) == b"t18180001020304050607\r"


@pytest.mark.parametrize("command", [b"t12", b"t1239", b"t12320AB\r", b"Q", b"S9"])
def test_bad_commands_ring_the_bell(adapter, command):
    slave, peer, bridge = adapter
    os.write(slave, b"O\r")
    _read_until(slave, 1)
    os.write(slave, command.rstrip(b"\r") + b"\r")
    assert _read_until(slave, 1) == b"\x07" and bridge.bad_commands == 1


def test_frames_are_refused_while_closed(adapter):
    slave, peer, bridge = adapter
    os.write(slave, b"t1230\r")
    assert _read_until(slave, 1) == b"\x07"


def _fill(fd) -> int:
    """Write filler to a pty master until the pty takes no more (the host
    never reads): until it refuses and stays refusing while the line
    discipline settles. Returns the bytes written."""
    os.set_blocking(fd, False)
    written = 0
    while True:
        try:
            written += os.write(fd, b"x" * 64)
            continue
        except BlockingIOError:
            pass
        try:
            written += os.write(fd, b"x")
            continue
        except BlockingIOError:
            pass
        if not select.select([], [fd], [], 0.2)[1]:
            return written


def _wait_for(condition, timeout=10.0) -> bool:
    """Until ``condition()`` holds or ``timeout`` s pass (a bound on a failure, not a timing)."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)
    return condition()


def test_a_host_that_stops_reading_loses_lines_counted_and_its_commands_still_reach_the_bus(buses):
    """The pty is full before the adapter starts (a host that never reads),
    so any write to it would block. The host's commands are read and put on
    the bus all the same; the replies and the bus's frames beyond the outbox
    are dropped and counted; once the host reads, it gets the filler and then
    exactly the lines kept, whole."""
    master, slave = os.openpty()
    tty.setraw(slave)
    filler = _fill(master)
    peer = buses()
    bridge = SlcanAdapter(master, buses(), outbox_lines=8).start()
    commands, frames = 500, 600
    frame = can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False)
    try:
        os.write(slave, b"O\r" + b"t1230\r" * commands)
        received = 0
        while received < commands and (message := peer.recv(5.0)) is not None:
            assert message.arbitration_id == 0x123
            received += 1
        assert received == commands  # the adapter read every command though its answers could not go out
        for _ in range(frames):
            peer.send(frame)
        assert _wait_for(lambda: sum(bridge.summary()[key] for key in ("frames_to_host", "frames_dropped"))
                         == frames)
        counts = bridge.summary()
        assert counts["frames_to_bus"] == commands and counts["bad_commands"] == 0
        assert counts["replies"] + counts["replies_dropped"] == commands + 1
        assert counts["frames_dropped"] > 0 and counts["replies_dropped"] > 0
        data = _read_until(slave, counts["replies"] + counts["frames_to_host"], timeout=5.0)
    finally:
        bridge.shutdown()
        peer.shutdown()
        bridge.bus.shutdown()
        os.close(slave)
        os.close(master)
    assert data[:filler] == b"x" * filler
    lines = Counter(line + b"\r" for line in data[filler:].split(b"\r")[:-1])
    assert lines == Counter({b"\r": 1, b"z\r": counts["replies"] - 1,
                             b"t18180001020304050607\r": counts["frames_to_host"]})
