# The controller's side of the bus: send typed messages, gather one tick's frames, count everything.
"""BusPort: hand_protocol over a python-can bus for the tick loop.

Per tick it drains what arrived since the last window (state and wrench
frames arriving then are *late* and dropped), then gathers the tick's
contact states and wrench until all expected have arrived or the window
closes. A state or wrench frame answers the SYNC whose counter (mod 16) it
carries: one that answers an earlier SYNC is late in any window. Every decode failure is counted by kind and never raised; a frame
whose counter the E2E check refuses (too far, behind, re-synchronising:
bad_counter; repeated: duplicate) is dropped. With a :class:`~controller.buslog.BusLog`, every frame
sent or received is recorded in the order the controller handled it, which
is what :mod:`controller.replay` needs. With ``fd`` every frame goes out as
CAN FD with bit-rate switching; the CAN FD wrench (one :class:`~hand_protocol.Wrench`
frame, whose counter is the whole SYNC counter 1..240) is taken as the two
classic halves are, and is late when it answers an earlier SYNC. With a
:class:`~hand_protocol.secoc.SecOC`, the frames that carry forces go out
secured and come in verified before they are decoded: a refused one is
counted by kind (bad_mac, stale_freshness, unauthenticated, impersonated:
one of the controller's own secured messages sent by another node) and
never decoded.
"""

from __future__ import annotations

import itertools
import os
import select
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import can
import numpy as np

from hand_protocol import (ContactGeometry, ContactState, CounterError, DecodeError, Decoder, Emergency, decode,
                           GeometryAssembler, GeometryPage, Heartbeat, NodeState, Sync, WRENCH_NODE, Wrench,
                           WrenchForce, WrenchTorque, encode)
from hand_protocol.secoc import AuthError, SecOC, controller_secured_ids

from .buslog import BusLog


#: How long a send may wait for the interface to take a frame (s): a stalled
#: bus (an slcan adapter that stopped reading fills the serial line's buffer)
#: makes it a counted bus error, not a write that blocks the tick for ever.
#: python-can's send takes None as "block" on serial interfaces (pyserial's
#: write_timeout), as "do not wait" on socketcan. pyserial's timeout alone
#: does not bound a write to a full pty or USB serial line: the first
#: os.write refuses (EAGAIN) and pyserial retries at once, for ever, before
#: its timer is looked at (pyserial issues 690 and 280); so where the bus is
#: a serial line (its python-can ``fileno`` is a tty) the port first waits
#: for it to take bytes. Other buses' ``fileno`` only says when a frame
#: waits (python-can's contract: ipcbus's is an epoll descriptor, never
#: writable), and their sends bound themselves.
SEND_TIMEOUT_S = 0.05
#: How long closing the bus may take (s) before the run ends without it.
SHUTDOWN_TIMEOUT_S = 2.0

#: The frames that answer a SYNC.
_ANSWERS = (ContactState, WrenchForce, WrenchTorque, Wrench)

#: Decode error class -> report counter name.
ERROR_NAMES = {"CrcError": "bad_crc", "CounterError": "bad_counter", "LengthError": "bad_dlc",
               "GeometryError": "bad_geometry",
               "UnknownFrameError": "unknown", "RangeError": "bad_range", "MultiplexerError": "bad_mux",
               "DecodeError": "undecodable"}


@dataclass
class TickInputs:
    """What one tick's receive window brought.

    states: node -> ContactState; wrench: (6,) N and N m, or None;
    late_states, late_wrench: the same that answered the previous SYNC after
    its window closed (a late finger is alive; a late wrench is the newest
    known); geometries: completed geometries; heartbeats: node -> NodeState;
    emergencies: Emergency frames; errors: decode errors by counter name.
    wrench_wire, late_wrench_wire: the wrenches' wire integers (fx, fy, fz
    in mN, tx, ty, tz in 0.1 mN m) as received, for fixed-point arithmetic.
    """

    states: dict[int, ContactState] = field(default_factory=dict)
    wrench: np.ndarray | None = None
    late_states: dict[int, ContactState] = field(default_factory=dict)
    late_wrench: np.ndarray | None = None
    wrench_wire: tuple[int, ...] | None = None
    late_wrench_wire: tuple[int, ...] | None = None
    geometries: list[ContactGeometry] = field(default_factory=list)
    heartbeats: dict[int, NodeState] = field(default_factory=dict)
    emergencies: list[Emergency] = field(default_factory=list)
    errors: Counter = field(default_factory=Counter)


class BusPort:
    """bus: any can.BusABC; clock: s; max_delta_counter: E2E
    MaxDeltaCounter; max_drain_frames: frames handled between windows per
    tick; fd: send CAN FD frames with bit-rate switching; secoc: secure
    and verify the frames that carry forces; send_timeout_s: the longest a
    send waits for the bus (s). ``frames`` counts sent, received, late, missing, duplicates,
    unpaired wrench halves (dropped at the end of their window), frames
    dropped in a flood and each decode error kind."""

    def __init__(self, bus: can.BusABC, clock: Callable[[], float] = time.perf_counter,
                 log: BusLog | None = None, max_delta_counter: int = 1, max_drain_frames: int = 128,
                 fd: bool = False, secoc: SecOC | None = None, send_timeout_s: float = SEND_TIMEOUT_S):
        self.bus = bus
        self.send_timeout_s = send_timeout_s
        self._file = _file_of(bus)
        self.fd = fd
        self.secoc = secoc
        self.max_drain_frames = max_drain_frames
        self.log = log
        self.clock = clock
        self.decoder = Decoder(max_delta_counter)
        self._answer_counter: int | None = None
        self._answer_count: int | None = None  # the whole SYNC counter, which the CAN FD wrench carries
        self._behind: dict[int, tuple[bytes, int]] = {}  # frame id -> the last late frame refused as behind,
        # and the SYNC it came after
        self.syncs_sent = 0
        self.assembler = GeometryAssembler(clock)
        self._asked: dict[int, float] = {}
        self._polled = clock()
        self.frames: Counter = Counter()
        self.bus_errors = 0
        self._force: dict[int, WrenchForce] = {}
        self._torque: dict[int, WrenchTorque] = {}

    def send(self, message) -> bool:
        """Encode and send; False (counted) when the bus refuses it or does
        not take it within ``send_timeout_s``. A SYNC
        sets the counter that the answers of its window must carry."""
        if isinstance(message, Sync):
            self.expect_answers_to(message)
        frame_id, data = encode(message)
        if self.secoc is not None:
            frame_id, data = self.secoc.protect(frame_id, data)
        if not self._takes_bytes():
            self.bus_errors += 1
            return False
        try:
            frame = can.Message(timestamp=time.time(), arbitration_id=frame_id, data=data, is_extended_id=False,
                                is_rx=False, is_fd=self.fd, bitrate_switch=self.fd)
            self.bus.send(frame, timeout=self.send_timeout_s)
        except can.CanError:
            self.bus_errors += 1
            return False
        self.frames["sent"] += 1
        if self.log is not None:
            self.log.record(frame)
        return True

    def send_sync(self) -> bool:
        """Send the next SYNC: its counter runs 1..240 over every SYNC this
        port sends (start-up's and the loop's alike), so that the answers'
        counters step by one."""
        self.syncs_sent += 1
        return self.send(Sync.of_tick(self.syncs_sent - 1))

    def expect_answers_to(self, sync: Sync) -> None:
        """The SYNC of the window to come (sent, or read from a log): its
        state and wrench frames carry its counter mod 16 (any counter for a
        SYNC without one). A SYNC ends the E2E check cycle of the last one."""
        self.decoder.cycle()
        self._answer_counter = None if sync.count is None else sync.answer_counter(0)
        self._answer_count = sync.count

    def drain(self) -> TickInputs:
        """Frames that arrived between windows: asynchronous ones (heartbeats,
        geometry, emergencies) are taken; states and wrench are late. At most
        ``max_drain_frames`` are handled per tick; beyond them a flood is
        under way: up to as many more are read and dropped unread (counted
        ``flood_dropped``, a frame error of the tick), the rest wait."""
        waiting = iter(lambda: self._recv(0.0), None)
        inputs = self.drained(itertools.islice(waiting, self.max_drain_frames))
        dropped = sum(1 for _ in itertools.islice(waiting, self.max_drain_frames))
        if dropped:
            self.frames["flood_dropped"] += dropped
            inputs.errors["flood_dropped"] += dropped
        return inputs

    def drained(self, frames: Iterable[can.Message]) -> TickInputs:
        """:meth:`drain` over given frames (a replayed log's, say)."""
        inputs = TickInputs()
        for frame in frames:
            message = self._accepted(frame, inputs)
            if isinstance(message, _ANSWERS):
                self.frames["late"] += 1
            self._take(message, inputs)
        inputs.late_states, inputs.states = inputs.late_states | inputs.states, {}
        inputs.late_wrench, inputs.wrench = inputs.wrench, None
        inputs.late_wrench_wire, inputs.wrench_wire = inputs.wrench_wire, None
        return inputs

    def gather(self, deadline: float, nodes: list[int], inputs: TickInputs) -> TickInputs:
        """Collect until every node's state and the wrench are in, or ``deadline`` (clock s)."""
        def arriving() -> Iterator[can.Message]:
            while (remaining := deadline - self.clock()) > 0:
                frame = self._recv(remaining)
                if frame is not None:
                    yield frame

        return self.gathered(arriving(), nodes, inputs)

    def gathered(self, frames: Iterator[can.Message], nodes: list[int], inputs: TickInputs) -> TickInputs:
        """:meth:`gather` over given frames: takes them until the tick is
        complete or they run out, and leaves the rest in the iterator."""
        self._new_window()
        states, expected = inputs.states, set(nodes)
        while inputs.wrench is None or not states.keys() >= expected:
            frame = next(frames, None)
            if frame is None:
                break
            self._take(self._accepted(frame, inputs), inputs)
        missing = len(expected - states.keys()) + (inputs.wrench is None)
        self.frames["missing"] += missing
        return inputs

    def geometry_requests(self, retry_s: float, poll_s: float, wanted: Iterable[int] = ()) -> list[int]:
        """Nodes to send a GeometryRequest (0: every finger), counted: a
        finger whose geometry version is incomplete (a page lost or refused)
        for ``retry_s`` since its first page or since it was last asked; a
        ``wanted`` one (its state frames report a version not held) at once
        and then every ``retry_s``; and everyone every ``poll_s``."""
        now, nodes = self.clock(), []
        never = -float("inf")
        waiting = {node: first_seen for node, (_, first_seen) in self.assembler.pending().items()}
        waiting |= {node: never for node in wanted if node not in waiting}
        for node, first_seen in sorted(waiting.items()):
            if now - max(first_seen, self._asked.get(node, never)) >= retry_s:
                self._asked[node] = now
                nodes.append(node)
        if now - self._polled >= poll_s:
            self._polled = now
            nodes = [0]
        self.frames["geometry_requests"] += len(nodes)
        return nodes

    def _answers_earlier_sync(self, message) -> bool:
        if isinstance(message, Wrench):
            return self._answer_count is not None and message.counter != self._answer_count
        return (isinstance(message, _ANSWERS) and self._answer_counter is not None
                and message.counter != self._answer_counter)

    def _accepted(self, frame: can.Message, inputs: TickInputs):
        """The frame's message to take, or None: refused (counted by kind,
        :meth:`_decode`), or a state or wrench frame that answers an earlier
        SYNC, late in any window: counted, and a state shows its finger alive
        (unless a newer one is in); an earlier wrench is unused."""
        message, earlier = self._decode(frame, inputs)
        if not earlier:
            return message
        self.frames["late"] += 1
        if isinstance(message, ContactState):
            inputs.late_states.setdefault(message.node, message)
        return None

    def _new_window(self) -> None:
        """Wrench halves pair only within one SYNC's answer: its window and
        the drain after it (where its late halves land). Whatever is still
        unpaired when the next SYNC's window opens is dropped and counted."""
        unpaired = len(self._force) + len(self._torque)
        if unpaired:
            self.frames["unpaired_wrench"] += unpaired
        self._force.clear()
        self._torque.clear()

    def _forget_counters(self, node: int) -> None:
        """A node booted and restarted its E2E counters: judge its next frames afresh."""
        self.decoder.reset_node(node)
        if node == WRENCH_NODE:
            self._force.clear()
            self._torque.clear()

    def _takes_bytes(self) -> bool:
        """Whether the bus's file (if it has one) takes bytes within ``send_timeout_s``."""
        return self._file is None or bool(select.select([], [self._file], [], self.send_timeout_s)[1])

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            frame = self.bus.recv(timeout=timeout)
        except can.CanError:
            self.bus_errors += 1
            return None
        if frame is not None and self.log is not None:
            self.log.record(frame)
        return frame

    def _decode(self, frame: can.Message, inputs: TickInputs) -> tuple:
        """The frame's message, or None when refused (counted by kind), and
        whether it answers an earlier SYNC. A state or wrench frame that answers an earlier SYNC is late whatever
        its counter: in sequence it advances the E2E counter as any frame
        does, a repeat is a duplicate, and out of sequence (delayed behind a
        newer one) it is returned without moving the counter's reference
        back, which would make the fresh frames after it look out of
        sequence; a second copy of that one is a duplicate too."""
        self.frames["received"] += 1
        try:
            frame_id, data = frame.arbitration_id, frame.data
            if self.secoc is not None and not frame.is_extended_id:
                frame_id, data = self._verified(frame_id, data)
            message = decode(frame_id, data, extended=frame.is_extended_id, remote=frame.is_remote_frame)
            if not self._answers_earlier_sync(message):
                return self.decoder.check(frame_id, message), False
            try:
                return self.decoder.check(frame_id, message, resync_behind=False), True
            except CounterError as error:
                copy = (bytes(frame.data), self.syncs_sent)  # a copy comes with its original, in one window
                if error.kind == "repeat" or self._behind.get(frame_id) == copy:
                    return self._refused("duplicate", inputs)
                self._behind[frame_id] = copy
                return message, True  # late anyway: dropped as late by the caller
        except CounterError as error:  # refused by the E2E counter check: its data is not used
            return self._refused("duplicate" if error.kind == "repeat" else "bad_counter", inputs)
        except AuthError as error:
            return self._refused(error.kind, inputs)
        except DecodeError as error:
            return self._refused(ERROR_NAMES.get(type(error).__name__, "undecodable"), inputs)

    def _verified(self, frame_id: int, data: bytes) -> tuple[int, bytes]:
        """The authentic frame of a received one (raises AuthError): a
        secured frame that only the controller sends is another node's
        impersonation."""
        if frame_id in controller_secured_ids():
            self.secoc.impersonated(frame_id)
        return self.secoc.verify(frame_id, data)

    def _refused(self, name: str, inputs: TickInputs) -> tuple[None, bool]:
        """No message (a refused frame, counted as ``name``), answering no SYNC."""
        self.frames[name] += 1
        inputs.errors[name] += 1
        return None, False

    def _take(self, message, inputs: TickInputs) -> None:
        if isinstance(message, ContactState):
            inputs.states[message.node] = message
        elif isinstance(message, WrenchForce):
            self._force[message.counter] = message
            self._pair(message.counter, inputs)
        elif isinstance(message, WrenchTorque):
            self._torque[message.counter] = message
            self._pair(message.counter, inputs)
        elif isinstance(message, Wrench):  # the CAN FD profile's wrench: both halves in one frame
            inputs.wrench = np.array([message.fx, message.fy, message.fz, message.tx, message.ty, message.tz])
            inputs.wrench_wire = message.wire
        elif isinstance(message, GeometryPage):
            geometry = self.assembler.add(message)
            if geometry is not None:
                inputs.geometries.append(geometry)
        elif isinstance(message, Heartbeat):
            inputs.heartbeats[message.node] = message.state
            if message.state == NodeState.BOOT:
                self._forget_counters(message.node)
        elif isinstance(message, Emergency):
            inputs.emergencies.append(message)

    def _pair(self, counter: int, inputs: TickInputs) -> None:
        """The classic wrench, once both halves that answer one SYNC are in."""
        if counter in self._force and counter in self._torque:
            force, torque = self._force.pop(counter), self._torque.pop(counter)
            inputs.wrench = np.array([force.fx, force.fy, force.fz, torque.tx, torque.ty, torque.tz])
            inputs.wrench_wire = force.wire + torque.wire


def _file_of(bus) -> int | None:
    """The serial line under the bus (python-can's ``fileno`` when it is a
    tty: slcan, serial), or None for every other bus."""
    try:
        fd = bus.fileno()
        return fd if isinstance(fd, int) and fd >= 0 and os.isatty(fd) else None
    except (AttributeError, NotImplementedError, OSError, ValueError):
        return None


def shutdown_bus(bus: can.BusABC, timeout_s: float = SHUTDOWN_TIMEOUT_S) -> str | None:
    """Shut ``bus`` down, waiting at most ``timeout_s`` s; None when it
    closed, else what went wrong, in one line. python-can's slcan writes its
    close command first: to an adapter that stopped reading, that write
    fails (a traceback at the end of a run) or, the line full, never ends
    (see SEND_TIMEOUT_S), so the shutdown runs on a daemon thread that the
    process leaves behind when it exits."""
    errors: list[can.CanError] = []

    def close() -> None:
        try:
            bus.shutdown()
        except can.CanError as error:
            errors.append(error)

    closing = threading.Thread(target=close, daemon=True, name="bus-shutdown")
    closing.start()
    closing.join(timeout_s)
    if closing.is_alive():
        return f"the bus did not close within {timeout_s:g} s (an interface that stopped taking frames)"
    if errors:
        cause = f" ({errors[0].__cause__})" if errors[0].__cause__ is not None else ""
        return f"closing the bus: {errors[0]}{cause}"
    return None
