# The simulated finger bus: finger nodes, wrench source and object on one python-can bus, in a thread.
"""FingerBusSimulator: the hand's side of the bus.

It answers the controller over any ``can.BusABC``: each SYNC gets the
contact state of every finger operational or in FAULT (fault bit set) and
the wrench after the configured response delay; setpoints drive the
fingers' actuators; NMT frames drive the lifecycles; heartbeats go out at a
fixed period; scenario events and seeded faults happen on schedule. Per
SYNC it also plays the object: the residual wrench ``|W c_applied + f_ext|``
(kept per SYNC, and summed up after each event by
:func:`~firmware_sim.object_view.after_events`) and the smallest cone margin
of the applied forces. Each finger's watchdog (:mod:`firmware_sim.watchdog`)
hears the controller's heartbeat and status frames and the finger's
setpoints; its checks are due in the simulator's own clock-driven schedule,
at the earliest deadline of an armed monitor, and judged once every frame
already received is handled (the bus idle, or WATCH_DRAIN_S later at most):
a frame that waited because the simulator itself was held up is not a lost
one. So a trip comes at its timeout (to the loop's poll, POLL_S) and
exactly at it under an injected clock. A trip sends the finger's EMCY, and
after ``hold_s`` does the watchdog's ``then``.
Everything it sees and does is counted in :meth:`summary`.

With ``fd`` it speaks the CAN FD bus profile: every frame goes out as CAN FD
with bit-rate switching, and the wrench in one WRENCH frame whose counter is
the SYNC counter answered (1..240) instead of the two classic halves. It
takes the controller's SETPOINT_ALL frame (each finger its forces, where its
mask bit is set) on either profile, as well as per-finger setpoints.

With ``keys`` (the CAN FD profile only) the frames that carry forces travel
secured (:mod:`hand_protocol.secoc`): each finger and the wrench source
secure what they send under their own key and verify what they receive,
a broadcast (SYNC, NMT) by their own MAC slot, so only the nodes whose
slot verifies act on it. A refused frame is counted (``auth_rejected``, by
kind) and never decoded, and each refusing node sends one EMCY
(AUTH_EMCY_CODE) per burst of refusals. The freshness counters outlive a
simulated reboot, as firmware keeps them in non-volatile memory.

A scenario's ``attacks`` are played by a :class:`~firmware_sim.attacker.BusAttacker`
beside the nodes: it hears every frame, and its frames go on the bus and
to the nodes here, as every node on a bus receives them. A setpoint of
its that a finger applies is counted in ``forged_applied``.
"""

from __future__ import annotations

import heapq
import itertools
import json
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable

import can
import numpy as np

from hand_protocol import (CONTROLLER_NODE, SYNC_OVERFLOW, WRENCH_NODE, AllSetpoints, ControllerStatus, DecodeError,
                           Decoder, EncodeError, ForceSetpoint, GeometryRequest, Heartbeat, Nmt, NmtCommand, NodeState,
                           Sync, Wrench, WrenchForce, WrenchTorque, database, decode, encode, fd_frame_bits,
                           fd_length, frame_bits)
from hand_protocol.bus_load import DEFAULT_DATA_BITRATE
from hand_protocol.e2e_check import P02_MAX_NO_NEW_OR_REPEATED
from hand_protocol.messages import Emergency, GeometryPage
from hand_protocol.secoc import (AUTH_BURST_S, AUTH_EMCY_CODE, AuthError, Keys, SecOC, controller_secured_ids, layouts,
                                 node_name, refused_plain_ids)

from .attacker import BusAttacker
from .faults import FaultInjector
from .node import COUNTER_AT_BOOT, FingerNode, cone_margin
from .object_view import STARTUP_TIME_CONSTANTS, after_events, after_startup
from .scenario import Contact, Scenario, parse_contact
from .watchdog import ERROR_REGISTER, Trip
from .wrench import WrenchSchedule

#: Longest wait for a frame before looking at the schedule again, s.
POLL_S = 0.002
#: Longest wait for the bus to fall idle before a watchdog check is judged anyway, s.
WATCH_DRAIN_S = 0.01
#: The EMCY error register of an authentication refusal: generic and communication error (CiA 301 bits 0, 4).
AUTH_ERROR_REGISTER = 0x11
_NMT_STATES = {NmtCommand.START: NodeState.OPERATIONAL, NmtCommand.STOP: NodeState.STOPPED,
               NmtCommand.ENTER_PREOPERATIONAL: NodeState.PRE_OPERATIONAL}


def grasp_matrix(contacts: list[Contact]) -> np.ndarray:
    """W (6, 3N): columns [d; r x d] for d in normal, tangent1, tangent2."""
    columns = [np.concatenate([d, np.cross(c.position, d)])
               for c in contacts for d in (np.array(c.normal), np.array(c.tangent1), np.array(c.tangent2))]
    return np.array(columns).T


class FingerBusSimulator:
    """The finger bus on ``bus`` for ``scenario``; ``clock`` gives s.

    Use as a context manager, or call :meth:`start` and :meth:`shutdown`
    (safe twice). ``summary_path``: where shutdown writes the JSON summary.
    ``fd``: the CAN FD bus profile; ``data_bitrate``: its data-phase bit/s
    for the scenario's bus timing model (``bus_timing.bitrate`` is the
    nominal rate then). ``keys``: secure the force frames (needs ``fd``):
    the key of every finger of the scenario and of the wrench source, of
    which it keeps only those.
    """

    def __init__(self, bus: can.BusABC, scenario: Scenario, *, clock: Callable[[], float] = time.monotonic,
                 summary_path: str | Path | None = None, fd: bool = False,
                 data_bitrate: int = DEFAULT_DATA_BITRATE, keys: Keys | None = None):
        nodes = [*range(1, len(scenario.contacts) + 1), WRENCH_NODE]
        if keys is not None and not fd:
            raise ValueError("auth needs the CAN FD profile (--fd): a secured frame is longer than 8 bytes")
        if keys is not None and (missing := keys.missing(nodes)):
            raise ValueError(f"auth: no key for {', '.join(map(node_name, missing))}")
        self.secoc = None if keys is None else SecOC(keys.only(nodes))
        self.attacker = BusAttacker(scenario.attacks) if scenario.attacks else None
        self.auth_rejected: Counter = Counter()
        self.auth_emergencies = 0
        self.forged_applied = 0
        self._auth_burst: dict[int, float] = {}  # node -> its last refusal (clock s)
        self.bus = bus
        self.fd = fd
        self.data_bitrate = data_bitrate
        self.scenario = scenario
        self.clock = clock
        self.summary_path = summary_path
        rng = np.random.default_rng(scenario.seed)
        self.fingers = [FingerNode(index + 1, contact, scenario.actuator_of(index + 1), rng, scenario.watchdog)
                        for index, contact in enumerate(scenario.contacts)]
        self.grasp_matrix = grasp_matrix(list(scenario.contacts))
        self.wrench = WrenchSchedule(scenario.wrench, scenario.external_wrench)
        self.wrench_state = NodeState.BOOT
        self.wrench_counter = COUNTER_AT_BOOT
        self.wrench_count = SYNC_OVERFLOW  # the CAN FD wrench's counter: the first after boot carries 1
        self.injector = FaultInjector(scenario.faults, np.random.default_rng(scenario.seed + 1))
        # the controller sends a finger no setpoint while it has taken it out (lost, regrasping): a
        # silence is no fault of the link, so the fingers never resynchronise on silence alone
        self.decoder = Decoder(max_no_new_data=P02_MAX_NO_NEW_OR_REPEATED)
        self.dropped_until: dict[int, float] = {}
        self.sent: Counter = Counter()
        self.received: Counter = Counter()
        self.rx_errors: Counter = Counter()
        self.events_applied: Counter = Counter()
        self.ticks_served = 0
        self.max_residual = 0.0
        self.last_residual = None
        self.residuals: list[tuple[float, float]] = []  # (s from start, residual) per SYNC
        self.margins: list[float] = []  # the smallest applied cone margin (N) per SYNC
        self.controlled_at: float | None = None  # s from start when every finger had taken a setpoint
        self.events_log: list[tuple[float, str, int]] = []  # (s from start, kind, finger) as applied
        self.min_margin = np.inf
        self.late_frames = 0
        self.max_lateness_s = 0.0
        self.internal_errors = 0
        self.watchdog_log: list[dict] = []  # each trip: at_s (from start), finger, code, timeout_s
        self._watch_at: float | None = None  # when the next watchdog check is due (clock s)
        self._judge_from: float | None = None  # when the check waiting for an idle bus fell due (clock s)
        self._bus_free_at = 0.0
        self._queue: list = []
        self._sequence = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_at = 0.0

    # lifecycle -------------------------------------------------------------

    def start(self) -> "FingerBusSimulator":
        """Power the nodes up and start answering the bus."""
        if self._thread is not None:
            return self
        self.started_at = now = self.clock()
        for finger in self.fingers:
            self._send_all(finger.boot(now))
        self._boot_wrench_source()
        for event in self.scenario.events:
            self._at(self.started_at + event.at, lambda event=event: self._apply_event(event))
        for at in self.wrench.step_times():  # a load step is an event the object feels too
            self._at(self.started_at + at, lambda: self.events_log.append((self.clock() - self.started_at,
                                                                           "wrench_step", None)))
        self._at(now + self.scenario.heartbeat_period_s, self._heartbeats)
        self._thread = threading.Thread(target=self._run, name="firmware-sim", daemon=True)
        self._thread.start()
        return self

    def shutdown(self) -> None:
        """Stop answering; write the summary if a path was given. Idempotent."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._thread = None
        if self.secoc is not None:
            self.secoc.close()  # the freshness accepted, for the next run under these keys
        if self.summary_path is not None:
            Path(self.summary_path).write_text(json.dumps(self.summary(), indent=2))

    def __enter__(self) -> "FingerBusSimulator":
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.shutdown()

    # reporting -------------------------------------------------------------

    def summary(self) -> dict:
        """Counts of the run so far (JSON-ready)."""
        with self._lock:
            return {
                "scenario": self.scenario.name,
                "duration_s": self.clock() - self.started_at,
                "ticks_served": self.ticks_served,
                "slip_events": sum(finger.slip_events for finger in self.fingers),
                "slip_events_per_finger": [finger.slip_events for finger in self.fingers],
                "max_residual": self.max_residual,
                "last_residual": self.last_residual,
                "after_events": after_events(self.events_log, self.residuals, self.margins),
                "after_startup": after_startup(self.residuals, self.margins, self.controlled_at,
                                               STARTUP_TIME_CONSTANTS * self.scenario.actuator.time_constant_s),
                "min_cone_margin": None if not np.isfinite(self.min_margin) else self.min_margin,
                "frames_sent": dict(self.sent),
                "frames_received": dict(self.received),
                "rx_errors": dict(self.rx_errors),
                "faults_injected": dict(self.injector.injected),
                "faults_expected_detections": dict(self.injector.expected),
                "events_applied": dict(self.events_applied),
                "setpoints_accepted": sum(finger.setpoints_accepted for finger in self.fingers),
                "setpoints_ignored": sum(finger.setpoints_ignored for finger in self.fingers),
                "node_states": {finger.node: finger.state.name for finger in self.fingers},
                "late_frames": self.late_frames,
                "max_lateness_s": self.max_lateness_s,
                "internal_errors": self.internal_errors,
                "watchdog_trips": sum(finger.watchdog.trips for finger in self.fingers),
                "watchdog_trips_per_finger": [finger.watchdog.trips for finger in self.fingers],
                "watchdog_log": list(self.watchdog_log),
                "auth": self.secoc is not None,
                "auth_rejected": sum(self.auth_rejected.values()),
                "auth_rejected_by_kind": dict(self.auth_rejected),
                "auth_emergencies": self.auth_emergencies,
                "attacks_sent": {} if self.attacker is None else dict(self.attacker.sent),
                "forged_applied": self.forged_applied,
            }

    # the loop --------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            while self._queue and self._queue[0][0] <= now:
                _, _, action = heapq.heappop(self._queue)
                self._guarded(action)
            wait = POLL_S if not self._queue else min(POLL_S, max(0.0, self._queue[0][0] - self.clock()))
            try:
                message = self.bus.recv(timeout=wait)
            except can.CanError:
                self.rx_errors["bus"] += 1
                continue
            if message is not None:
                self._guarded(lambda: self._handle(message))
            if self._judge_from is not None and (message is None or self.clock() >= self._judge_from + WATCH_DRAIN_S):
                self._guarded(self._judge)

    def _guarded(self, action: Callable[[], None]) -> None:
        """Run an action; nothing the bus sends may stop the simulator."""
        try:
            with self._lock:
                action()
        except Exception:  # counted, and the loop goes on
            self.internal_errors += 1

    def _at(self, when: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._queue, (when, next(self._sequence), action))

    def _handle(self, frame: can.Message, from_attacker: bool = False) -> None:
        """A frame from the bus (``from_attacker``: the attacker's, which it hears as every node does)."""
        now = self.clock()
        self._bus_free_at = max(self._bus_free_at, now)
        if self.attacker is not None and not from_attacker:
            self._attack(self.attacker.hear(frame.arbitration_id, frame.data, frame.is_fd, now - self.started_at))
        frame_id, data, accepting = frame.arbitration_id, bytes(frame.data), None
        try:
            if self.secoc is not None and not frame.is_extended_id:
                verified = self._verified(frame_id, data, now)
                if verified is None:
                    return
                frame_id, data, accepting = verified
            message = self.decoder.decode(frame_id, data, extended=frame.is_extended_id,
                                          remote=frame.is_remote_frame)
        except DecodeError as error:  # counter errors too: E2E refused the frame
            self.rx_errors[type(error).__name__] += 1
            return
        self.received[type(message).__name__] += 1
        if isinstance(message, Sync):
            self._on_sync(message, now, accepting)
        elif isinstance(message, ForceSetpoint):
            self._command(message.node, (message.normal, message.tangent1, message.tangent2), now, from_attacker)
        elif isinstance(message, AllSetpoints):  # the CAN FD profile: every finger's setpoint in one frame
            for node, force in message.forces().items():
                self._command(node, force, now, from_attacker)
        elif isinstance(message, ControllerStatus):
            for finger in self._listening(now):
                finger.watchdog.heard_status(now, lost=bool(message.lost_fingers >> (finger.node - 1) & 1))
            self._schedule_watch()
        elif isinstance(message, Heartbeat) and message.node == CONTROLLER_NODE:
            if message.state == NodeState.BOOT:  # a new controller: its counters start afresh (docs/can.md)
                self.decoder.reset_sender("CONTROLLER")
            for finger in self._listening(now):
                finger.watchdog.heard_heartbeat(now)
            self._schedule_watch()
        elif isinstance(message, Nmt):
            self._on_nmt(message, now, accepting)
        elif isinstance(message, GeometryRequest):
            for finger in self.fingers:
                if message.node in (0, finger.node) and not self._dropped(finger, now):
                    self._send_all(finger.geometry())

    def _verified(self, frame_id: int, data: bytes, now: float) -> tuple[int, bytes, set[int] | None] | None:
        """The authentic frame of a received one, and the nodes a broadcast
        verified for (None: every node); None when refused or not for these
        nodes (their own kinds of frame, heard back). A plain frame of the
        controller's that travels secured is refused by the nodes it addresses."""
        layout = layouts().get(frame_id)
        if layout is None:
            if frame_id not in refused_plain_ids():
                return frame_id, data, None
            if "CONTROLLER" in database().get_message_by_frame_id(frame_id).senders:
                self._refuse("unauthenticated", self._addressed(frame_id, data), frame_id, now)
            return None  # a plain frame of a kind these nodes send: not theirs to take, nor to refuse
        if frame_id not in controller_secured_ids():
            return None  # a state or wrench frame: these nodes send them, they do not take them
        receivers = [node for node in layout.slots if node in self.secoc.nodes()]
        accepted, refused = set(), {}
        for node in receivers:
            try:
                authentic_id, authentic = self.secoc.verify(frame_id, data, node)
                accepted.add(node)
            except AuthError as error:
                refused[node] = error.kind
        if refused:
            self._refuse(next(iter(refused.values())), list(refused), frame_id, now)
        if not accepted:
            return None
        return authentic_id, authentic, None if len(layout.slots) == 1 else accepted

    @staticmethod
    def _addressed(frame_id: int, data: bytes) -> list[int]:
        """The nodes a plain frame addresses (every node if it does not decode)."""
        try:
            message = decode(frame_id, data)
        except DecodeError:
            message = None
        if isinstance(message, ForceSetpoint):
            return [message.node]
        if isinstance(message, AllSetpoints):
            return list(message.forces())
        if isinstance(message, Nmt) and message.node:
            return [message.node]
        return list(range(1, 9)) + [WRENCH_NODE]

    def _refuse(self, kind: str, nodes: list[int], frame_id: int, now: float) -> None:
        """A frame refused by authentication: counted once; each refusing node
        here sends its EMCY at the start of a burst of refusals."""
        self.auth_rejected[kind] += 1
        for node in nodes:
            if node != WRENCH_NODE and self._finger(node) is None:
                continue
            if now - self._auth_burst.get(node, -float("inf")) > AUTH_BURST_S:
                self.auth_emergencies += 1
                self._send(Emergency(node, AUTH_EMCY_CODE, AUTH_ERROR_REGISTER, frame_id), "emergency")
            self._auth_burst[node] = now

    def _attack(self, frames: list[tuple[int, bytes, str]]) -> None:
        """The attacker's frames: on the bus, and to the nodes here. An
        attack's first frame is an event the object may feel (``after_events``)."""
        logged = sum(1 for _, kind, _ in self.events_log if kind.startswith("attack_"))
        for at, kind, finger in self.attacker.started[logged:]:
            self.events_log.append((at, f"attack_{kind}", finger))
        for frame_id, data, _ in frames:
            frame = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=self.fd,
                                bitrate_switch=self.fd)
            try:
                self.bus.send(frame)
                self.sent["attack"] += 1
            except can.CanError:
                self.rx_errors["send"] += 1
            self._handle(frame, from_attacker=True)

    def _command(self, node: int, force: tuple[float, float, float], now: float, forged: bool = False) -> None:
        """Finger ``node``'s setpoint (N, contact frame), if it hears it
        (``forged``: the attacker's, counted when applied)."""
        finger = self._finger(node)
        if finger is not None and not self._dropped(finger, now):
            if finger.command(*force, now) and forged:
                self.forged_applied += 1
            if self.controlled_at is None and all(each.setpoints_accepted for each in self.fingers):
                self.controlled_at = now - self.started_at  # every finger has taken a setpoint
            self._schedule_watch()

    def _on_sync(self, sync: Sync, now: float, accepting: set[int] | None = None) -> None:
        """A SYNC, answered by the nodes in ``accepting`` (None: all); it ends
        the fingers' E2E check cycle of the setpoints."""
        self.decoder.cycle()
        self.ticks_served += 1
        delay = self.scenario.actuator.response_delay_s
        if delay > 0:
            self._at(now + delay, lambda: self._answer_sync(sync, accepting))
        else:
            self._answer_sync(sync, accepting)

    def _answer_sync(self, sync: Sync, accepting: set[int] | None = None) -> None:
        """The object's view at the SYNC, then the state of every finger
        operational or in FAULT (not dropped out) and the wrench, each with
        the counter of the SYNC answered. The view comes first (the states
        report the same instant), so that the simulator's own work is done
        before the controller, woken by the last answer, computes: in one
        process the two threads share the GIL."""
        now = self.clock()
        self._observe_object(now)
        for finger in self.fingers:
            heard = accepting is None or finger.node in accepting
            if finger.answers_sync and heard and not self._dropped(finger, now):
                self._send(finger.contact_state(now, sync), "state")
        if self.wrench_state == NodeState.OPERATIONAL and (accepting is None or WRENCH_NODE in accepting):
            self._send_wrench(sync)

    def _on_nmt(self, message: Nmt, now: float, accepting: set[int] | None = None) -> None:
        """An NMT command for the nodes it addresses, of those in ``accepting`` (None: all)."""
        targets = [finger for finger in self.fingers if message.node in (0, finger.node)
                   and (accepting is None or finger.node in accepting)]
        for finger in targets:
            if self._dropped(finger, now):
                continue
            if message.command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
                self._reboot(finger, now)
            else:
                finger.set_state(_NMT_STATES[message.command], now)
        if message.node in (0, WRENCH_NODE) and (accepting is None or WRENCH_NODE in accepting):
            if message.command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
                self._boot_wrench_source()
            else:
                self.wrench_state = _NMT_STATES[message.command]

    def _observe_object(self, now: float) -> None:
        """The object's view at this tick: residual wrench and cone margins."""
        for finger in self.fingers:
            finger.advance(now)
        applied = np.concatenate([finger.applied for finger in self.fingers])
        residual = float(np.linalg.norm(self.grasp_matrix @ applied
                                        + np.array(self.wrench.at(now - self.started_at))))
        self.last_residual = residual
        self.max_residual = max(self.max_residual, residual)
        self.residuals.append((now - self.started_at, residual))
        margin = min(cone_margin(f.applied, f.contact.mu) for f in self.fingers)
        self.margins.append(margin)
        self.min_margin = min(self.min_margin, margin)

    # the watchdog -----------------------------------------------------------

    def _listening(self, now: float) -> list[FingerNode]:
        """The fingers whose watchdog hears the controller: operational, not dropped out."""
        return [finger for finger in self.fingers
                if finger.state == NodeState.OPERATIONAL and not self._dropped(finger, now)]

    def _schedule_watch(self) -> None:
        """Have a check fall due at the earliest deadline of an armed
        monitor, unless one is due before it (a restarted monitor's deadline
        only moves later; that check finds nothing and schedules the next)."""
        due = min((deadline for finger in self.fingers if (deadline := finger.watchdog.deadline()) is not None),
                  default=None)
        if due is not None and (self._watch_at is None or due < self._watch_at):
            self._watch_at = due
            self._at(due, self._check_due)

    def _check_due(self) -> None:
        """A check fell due: the loop judges it once the frames received so far are handled."""
        if self._judge_from is None:
            self._judge_from = self.clock()

    def _judge(self) -> None:
        """Trip every finger whose monitor expired, then schedule the next check."""
        now = self.clock()
        self._watch_at = self._judge_from = None
        for finger in self.fingers:
            trip = finger.watchdog.expire(now)
            if trip is not None:
                self._trip(finger, trip, now)
        self._schedule_watch()

    def _trip(self, finger: FingerNode, trip: Trip, now: float) -> None:
        """The finger's EMCY; its force holds, and ``then`` follows after ``hold_s``."""
        finger.advance(now)
        finger.target = finger.applied.copy()  # it holds the force it applies now
        finger.error_code = trip.code
        self.watchdog_log.append({"at_s": now - self.started_at, "finger": finger.node, "code": trip.code,
                                  "timeout_s": trip.timeout_s})
        self._send_all([Emergency(finger.node, trip.code, ERROR_REGISTER, 0)])
        config = self.scenario.watchdog
        if config.then != "hold":
            self._at(now + config.hold_s, lambda number=finger.watchdog.trips: self._after_hold(finger, number))

    def _after_hold(self, finger: FingerNode, number: int) -> None:
        """``then`` for trip ``number`` of ``finger``, if that trip still holds (no resume, no lifecycle change)."""
        if finger.watchdog.tripped is not None and finger.watchdog.trips == number:
            finger.release(self.clock(), at_once=self.scenario.watchdog.then == "open")

    # events ----------------------------------------------------------------

    def _apply_event(self, event) -> None:
        now = self.clock()
        self.events_applied[event.kind] += 1
        self.events_log.append((now - self.started_at, event.kind, event.finger))
        if event.kind == "wrench_source_reboot":
            self._boot_wrench_source()
            return
        finger = self.fingers[event.finger - 1]
        if event.kind == "contact_change":
            pages = finger.change_contact(parse_contact(event.data["contact"], "contact"))
            if not event.data.get("pages_lost", False):
                self._send_all(pages)
            self.grasp_matrix = grasp_matrix([each.contact for each in self.fingers])
        elif event.kind == "dropout":  # deaf too: its watchdog starts over when the finger is back
            self.dropped_until[finger.node] = now + float(event.data["duration"])
            finger.watchdog.disarm()
        elif event.kind == "reboot":
            self._reboot(finger, now)
        elif event.kind == "emergency":
            code = int(event.data.get("code", 0x1000))
            finger.fault(code, now)
            self._send_all([Emergency(finger.node, code, 1, 0), finger.heartbeat()])

    def _reboot(self, finger: FingerNode, now: float) -> None:
        """A finger's reset: it boots, and forgets the setpoints' counter history."""
        self.decoder.reset_node(finger.node)
        self._send_all(finger.boot(now))

    def _dropped(self, finger: FingerNode, now: float) -> bool:
        return self.dropped_until.get(finger.node, -1.0) > now

    def _finger(self, node: int) -> FingerNode | None:
        return self.fingers[node - 1] if 1 <= node <= len(self.fingers) else None

    # sending ---------------------------------------------------------------

    def _heartbeats(self) -> None:
        now = self.clock()
        for finger in self.fingers:
            if not self._dropped(finger, now):
                self._send(finger.heartbeat(), "heartbeat")
        self._send(Heartbeat(WRENCH_NODE, self.wrench_state), "heartbeat")
        self._at(now + self.scenario.heartbeat_period_s, self._heartbeats)

    def _boot_wrench_source(self) -> None:
        """Power-up or reset of node 9: its counter restarts, boot-up heartbeat, pre-operational."""
        self.wrench_counter = COUNTER_AT_BOOT
        self.wrench_count = SYNC_OVERFLOW
        self.wrench_state = NodeState.BOOT
        self._send(Heartbeat(WRENCH_NODE, NodeState.BOOT), "heartbeat")
        self.wrench_state = NodeState.PRE_OPERATIONAL

    def _send_wrench(self, sync: Sync) -> None:
        wrench = self.wrench.at(self.clock() - self.started_at)
        if self.fd:
            self.wrench_count = sync.answer_count(self.wrench_count)
            self._send(Wrench(self.wrench_count, *wrench), "wrench")
            return
        self.wrench_counter = sync.answer_counter(self.wrench_counter)
        self._send(WrenchForce(self.wrench_counter, *wrench[:3]), "wrench")
        self._send(WrenchTorque(self.wrench_counter, *wrench[3:]), "wrench")

    def _send_all(self, messages: list) -> None:
        for message in messages:
            kind = "geometry" if isinstance(message, GeometryPage) else (
                "emergency" if isinstance(message, Emergency) else "heartbeat")
            self._send(message, kind)

    def _send(self, message, kind: str) -> None:
        """Encode, inject faults, respect the bus timing model, send."""
        try:
            frame_id, data = encode(message)
            if self.secoc is not None:
                frame_id, data = self.secoc.protect(frame_id, data)
        except EncodeError:
            self.rx_errors["encode"] += 1  # e.g. a measured force beyond the wire range
            return
        frames = self.injector.apply(frame_id, data) if self.injector.targets(kind) else [(0.0, frame_id, data)]
        for delay, each_id, each_data in frames:
            if delay > 0:
                self._at(self.clock() + delay, lambda i=each_id, d=each_data: self._transmit(i, d, kind))
            else:
                self._transmit(each_id, each_data, kind)

    def _transmit(self, frame_id: int, data: bytes, kind: str) -> None:
        now = self.clock()
        if self.scenario.bitrate:
            release = max(now, self._bus_free_at)
            self._bus_free_at = release + self._frame_time_s(len(data))
            if release > now:
                self.late_frames += 1
                self.max_lateness_s = max(self.max_lateness_s, release - now)
                self._at(release, lambda: self._put(frame_id, data, kind))
                return
        self._put(frame_id, data, kind)

    def _frame_time_s(self, length: int) -> float:
        """Worst-case time (s) on the bus of a frame of ``length`` bytes at the scenario's bitrate."""
        if not self.fd:
            return frame_bits(min(length, 8)) / self.scenario.bitrate
        nominal, data = fd_frame_bits(fd_length(min(length, 64)))
        return nominal / self.scenario.bitrate + data / self.data_bitrate

    def _put(self, frame_id: int, data: bytes, kind: str) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=self.fd,
                                      bitrate_switch=self.fd))
            self.sent[kind] += 1
        except can.CanError:
            self.rx_errors["send"] += 1
            return
        if self.attacker is not None:  # it hears these nodes' frames too (a log's frames may be due then)
            self._attack(self.attacker.hear(frame_id, data, self.fd, self.clock() - self.started_at))
