# The simulator driven call by call (a recording bus, a hand-set clock): frame verdicts, counters, the summary.
"""These tests call the simulator's handlers directly under its lock, on a
:class:`RecordingBus` and a :class:`HandClock`, so each outcome is exact:
which frames a finger refuses, which counter a frame is judged against
after a reboot, what every counter of :meth:`FingerBusSimulator.summary`
holds. The wall-clock behaviour over ``virtual`` is in the other files.
"""

from __future__ import annotations

import json
import math
from collections import Counter, deque

import can
import numpy as np
import pytest

from firmware_sim import FingerBusSimulator
from firmware_sim.scenario import Event
from firmware_sim.simulator import grasp_matrix
from hand_protocol import (ContactState, ForceSetpoint, GeometryRequest, Heartbeat, Nmt, NmtCommand, NodeState, Sync,
                           WrenchForce, WrenchTorque, decode, encode, frame_bits)
from hand_protocol.messages import Emergency, GeometryPage

from .conftest import paper_scenario

#: No heartbeat falls due while a test moves the clock.
QUIET = {"heartbeat_period_s": 1000.0}


class HandClock:
    """Seconds that pass only when a test sets ``now``."""

    def __init__(self, now: float = 50.0):
        self.now = now

    def __call__(self) -> float:
        return self.now


class RecordingBus:
    """Keeps what is sent; ``recv`` plays ``script`` (a frame, None, an
    exception to raise, or a callable run with no result) and then returns None."""

    def __init__(self, script=()):
        self.sent: list[can.Message] = []
        self.script = deque(script)
        self.refuse_sends = 0

    def send(self, message: can.Message, timeout=None) -> None:
        if self.refuse_sends:
            self.refuse_sends -= 1
            raise can.CanError("bus-off")
        self.sent.append(message)

    def recv(self, timeout=None):
        item = self.script.popleft() if self.script else None
        if isinstance(item, Exception):
            raise item
        if callable(item):
            item()
            return None
        return item

    def messages(self) -> list:
        return [decode(frame.arbitration_id, frame.data) for frame in self.sent]


def frame(message, **flags) -> can.Message:
    frame_id, data = encode(message)
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, **flags)


def simulator(clock=None, bus=None, **changes) -> FingerBusSimulator:
    """An unstarted simulator of the paper's scenario (``changes`` to its keys)."""
    return FingerBusSimulator(bus or RecordingBus(), paper_scenario(**(QUIET | changes)), clock=clock or HandClock())


def operational(sim: FingerBusSimulator) -> FingerBusSimulator:
    """Every node booted and started, the boot frames forgotten."""
    for finger in sim.fingers:
        finger.boot(sim.clock())
    sim._handle(frame(Nmt(NmtCommand.START, 0)))
    sim.bus.sent.clear()
    sim.sent.clear()
    sim.received.clear()
    return sim


def run_once(sim: FingerBusSimulator) -> None:
    """One pass of the simulator's loop: every due action, then one receive."""
    sim.bus.script.append(sim._stop.set)
    sim._run()
    sim._stop.clear()


# frame verdicts ------------------------------------------------------------------

@pytest.mark.parametrize("flags,error", [({"is_extended_id": True}, "UnknownFrameError"),
                                         ({"is_remote_frame": True}, "UnknownFrameError")],
                         ids=["extended", "remote"])
def test_an_extended_or_remote_setpoint_frame_is_refused(flags, error):
    sim = operational(simulator())
    message = frame(ForceSetpoint(1, 0, 2.0, 0.0, 0.0))
    message.is_extended_id = flags.get("is_extended_id", False)
    message.is_remote_frame = flags.get("is_remote_frame", False)
    if message.is_remote_frame:
        message.data = bytearray()
    sim._handle(message)
    assert sim.rx_errors == Counter({error: 1})
    assert sim.fingers[0].setpoints_accepted == 0 and sim.received == Counter()


def test_a_setpoint_for_a_finger_the_hand_lacks_is_ignored():
    sim = operational(simulator())
    sim._handle(frame(ForceSetpoint(5, 0, 2.0, 0.0, 0.0)))           # 4 fingers; finger 5 is in the DBC
    assert sim.received == Counter(ForceSetpoint=1)
    assert sum(finger.setpoints_accepted + finger.setpoints_ignored for finger in sim.fingers) == 0


@pytest.mark.parametrize("how", ["nmt_reset", "reboot_event"])
def test_a_reboot_forgets_only_that_finger_s_setpoint_counter(how):
    sim = operational(simulator())
    sim._handle(frame(ForceSetpoint(1, 5, 2.0, 0.0, 0.0)))
    sim._handle(frame(ForceSetpoint(2, 5, 2.0, 0.0, 0.0)))
    if how == "nmt_reset":
        sim._handle(frame(Nmt(NmtCommand.RESET_NODE, 1)))
    else:
        sim._apply_event(Event(0.0, "reboot", 1))
    sim._handle(frame(Nmt(NmtCommand.START, 1)))
    sim._handle(frame(ForceSetpoint(1, 5, 3.0, 0.0, 0.0)))           # finger 1: a fresh history, taken
    sim._handle(frame(ForceSetpoint(2, 5, 3.0, 0.0, 0.0)))           # finger 2: still a repeat, dropped
    assert sim.rx_errors == Counter(CounterError=1)
    assert [finger.setpoints_accepted for finger in sim.fingers[:2]] == [2, 1]
    sim._handle(frame(Sync(1)))                                      # the rebooted finger answers again
    assert len([m for m in sim.bus.messages() if isinstance(m, ContactState)]) == 4
    assert sim.internal_errors == 0


def test_a_dropout_ends_at_its_end_time():
    clock = HandClock(50.0)
    sim = operational(simulator(clock))
    sim._apply_event(Event(0.0, "dropout", 3, {"duration": 0.25}))
    clock.now = 50.0 + 0.125
    sim._handle(frame(Sync(1)))
    clock.now = 50.0 + 0.25
    sim._handle(frame(Sync(2)))
    answered = [message.node for message in sim.bus.messages() if isinstance(message, ContactState)]
    assert answered == [1, 2, 4, 1, 2, 3, 4]


def test_without_a_response_delay_a_sync_is_answered_at_once_states_then_wrench():
    sim = operational(simulator())
    sim._handle(frame(Sync(1)))
    kinds = [type(message) for message in sim.bus.messages()]
    assert kinds == [ContactState] * 4 + [WrenchForce, WrenchTorque]
    assert sim.ticks_served == 1 and sim._queue == []


def test_frames_go_out_as_standard_11_bit_data_frames():
    sim = operational(simulator())
    sim._handle(frame(Sync(1)))
    assert sim.bus.sent and all(sent.is_extended_id is False for sent in sim.bus.sent)


# the object's view ------------------------------------------------------------------

def test_the_object_s_residual_uses_the_wrench_at_the_time_since_start():
    clock = HandClock(50.0)
    step = [0.0, 0.0, 7.0, 0.0, 0.0, 0.0]
    sim = operational(simulator(clock, wrench=[{"at": 1.0, "kind": "step", "value": step}]))
    sim.started_at = 49.0                       # as start() at t = 49 s would set it
    clock.now = 49.5                            # 0.5 s after the start: before the step
    sim._handle(frame(Sync(1)))                 # no setpoints yet: the fingers apply nothing
    assert sim.last_residual == pytest.approx(np.linalg.norm(sim.scenario.external_wrench))
    clock.now = 50.5                            # after the step
    sim._handle(frame(Sync(2)))
    assert sim.last_residual == pytest.approx(7.0)


def test_a_contact_change_moves_the_object_s_grasp_matrix():
    sim = operational(simulator())
    new = {"position": [0.12, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
           "tangent2": [0.0, 0.0, 1.0], "mu": 0.4}
    sim._apply_event(Event(0.0, "contact_change", 2, {"contact": new}))
    np.testing.assert_array_equal(sim.grasp_matrix, grasp_matrix([finger.contact for finger in sim.fingers]))
    assert sim.grasp_matrix[5, 3] == pytest.approx(0.12)
    sim._handle(frame(Sync(1)))
    assert sim.last_residual is not None and sim.internal_errors == 0


def test_the_same_seed_gives_the_same_measurements():
    answers = []
    for _ in range(2):
        sim = operational(simulator(actuator={"noise_n": 0.02}))   # 10 wire steps of 2 mN
        for finger in sim.fingers:
            finger.command(3.0, 0.2, -0.1, sim.clock())
        sim._handle(frame(Sync(1)))
        answers.append([(m.normal, m.tangent1, m.tangent2) for m in sim.bus.messages() if isinstance(m, ContactState)])
    assert answers[0] == answers[1]
    assert len(set(answers[0])) == 4            # the noise differs from finger to finger


# events and what they send -------------------------------------------------------------

def test_an_emergency_event_sends_the_emergency_then_the_fault_heartbeat_and_counts_it():
    sim = operational(simulator())
    for _ in range(2):
        sim._apply_event(Event(0.0, "emergency", 2))
    assert sim.bus.messages() == [Emergency(2, 0x1000, 1, 0), Heartbeat(2, NodeState.FAULT, 0x1000)] * 2
    assert sim.sent == Counter(emergency=2, heartbeat=2)
    assert sim.events_applied == Counter(emergency=2)


@pytest.mark.parametrize("behaviour", ["hold", "limp"])
def test_a_faulted_finger_answers_sync_with_its_held_or_lagging_force(behaviour):
    clock = HandClock(50.0)
    tau = 0.01
    sim = operational(simulator(clock, actuator={"time_constant_s": tau, "noise_n": 0.0,
                                                 "fault_behaviour": behaviour}))
    sim._handle(frame(ForceSetpoint(2, 0, 4.0, 0.5, -0.5)))
    clock.now += 1.0                            # 100 tau: the setpoint reached
    sim._apply_event(Event(0.0, "emergency", 2))
    decay = 1.0 if behaviour == "hold" else math.exp(-2.0)
    clock.now += 2 * tau
    sim._handle(frame(ForceSetpoint(2, 1, 9.0, 0.0, 0.0)))  # ignored in FAULT
    sim.bus.sent.clear()
    sim._handle(frame(Sync(1)))
    states = {m.node: m for m in sim.bus.messages() if isinstance(m, ContactState)}
    assert sorted(states) == [1, 2, 3, 4] and [states[n].fault for n in (1, 2, 3, 4)] == [False, True, False, False]
    assert (states[2].normal, states[2].tangent1, states[2].tangent2) == pytest.approx(
        (4.0 * decay, 0.5 * decay, -0.5 * decay), abs=1e-3)
    assert sim.summary()["setpoints_ignored"] == 1 and sim.summary()["node_states"][2] == "FAULT"


def test_frames_sent_are_counted_by_kind():
    sim = simulator()
    for finger in sim.fingers:                  # power-up: a boot heartbeat and 4 geometry pages each
        sim._send_all(finger.boot(sim.clock()))
    sim._boot_wrench_source()                   # the wrench source's boot heartbeat
    assert sim.sent == Counter(heartbeat=5, geometry=16)
    sim._handle(frame(Nmt(NmtCommand.START, 0)))
    sim._handle(frame(GeometryRequest(3)))
    sim._heartbeats()                           # 4 fingers and the wrench source
    sim._handle(frame(Sync(1)))
    assert sim.sent == Counter(heartbeat=10, geometry=20, state=4, wrench=2)
    kinds = Counter(type(message).__name__ for message in sim.bus.messages())
    assert kinds == Counter(Heartbeat=10, ContactState=4, WrenchForce=1, WrenchTorque=1) + Counter(
        {name: 5 for name in {type(m).__name__ for m in sim.bus.messages() if isinstance(m, GeometryPage)}})
    wrench_heartbeats = [m for m in sim.bus.messages() if isinstance(m, Heartbeat) and m.node == 9]
    assert [m.state for m in wrench_heartbeats] == [NodeState.BOOT, NodeState.OPERATIONAL]


# the counters and the summary ----------------------------------------------------------

def test_every_receive_error_is_counted():
    sim = simulator(bus=RecordingBus([can.CanError("rx"), None, can.CanError("rx")]))
    sim.bus.script.append(sim._stop.set)
    sim._run()
    assert sim.rx_errors == Counter(bus=2)


def test_every_refused_send_is_counted():
    sim = simulator()
    sim.bus.refuse_sends = 2
    for _ in range(3):
        sim._send(Heartbeat(1, NodeState.OPERATIONAL), "heartbeat")
    assert sim.rx_errors == Counter(send=2) and sim.sent == Counter(heartbeat=1)


def test_every_frame_that_cannot_be_encoded_is_counted():
    sim = simulator()
    for _ in range(2):
        sim._send(ContactState(1, 0, 1e6, 0.0, 0.0), "state")     # beyond the measured force's wire range
    assert sim.rx_errors == Counter(encode=2) and sim.bus.sent == []


def test_every_action_that_raises_is_counted_and_the_loop_goes_on():
    sim = simulator()
    for _ in range(2):
        sim._guarded(lambda: 1 / 0)
    assert sim.internal_errors == 2


def test_a_frame_on_a_free_bus_goes_out_at_once_and_back_to_back_frames_wait_their_turn():
    clock = HandClock(0.0)                      # a clock that starts at 0, like a fresh monotonic one
    sim = simulator(clock, bus_timing={"bitrate": 125000})
    sim._send(Heartbeat(1, NodeState.OPERATIONAL), "heartbeat")
    assert len(sim.bus.sent) == 1 and sim.late_frames == 0 and sim.max_lateness_s == 0.0
    one = frame_bits(len(encode(Heartbeat(1, NodeState.OPERATIONAL))[1])) / 125000   # a heartbeat's time on the bus
    clock.now = 10.0                            # the bus is free again
    for node in (2, 3, 4):
        sim._send(Heartbeat(node, NodeState.OPERATIONAL), "heartbeat")
    assert len(sim.bus.sent) == 2 and sim.late_frames == 2
    assert sim.max_lateness_s == pytest.approx(2 * one)
    clock.now = 10.0 + 3 * one
    run_once(sim)
    assert [message.node for message in sim.bus.messages()] == [1, 2, 3, 4]
    assert sim.sent == Counter(heartbeat=4)


class TimeoutsBus(RecordingBus):
    """A RecordingBus that notes the timeout of every receive."""

    def __init__(self, script=()):
        super().__init__(script)
        self.timeouts: list[float] = []

    def recv(self, timeout=None):
        self.timeouts.append(timeout)
        return super().recv(timeout)


def test_the_loop_runs_an_action_due_now_and_waits_for_frames_only_until_the_next_one():
    from firmware_sim.simulator import POLL_S

    clock = HandClock(50.0)
    sim = simulator(clock, bus=TimeoutsBus())
    ran = []
    sim._at(50.0, lambda: ran.append("due now"))
    sim._at(50.0 + POLL_S / 4, lambda: ran.append("later"))
    run_once(sim)
    assert ran == ["due now"] and sim.bus.timeouts == [pytest.approx(POLL_S / 4)]
    sim._queue.clear()
    run_once(sim)
    assert sim.bus.timeouts[-1] == POLL_S       # nothing scheduled: the poll period


def test_a_frame_delayed_by_an_injected_fault_goes_out_later_and_is_counted_by_kind():
    clock = HandClock(50.0)
    sim = simulator(clock, faults={"delay": 1.0, "delay_s": 0.01, "frames": ["heartbeat"]})
    sim._send(Heartbeat(1, NodeState.OPERATIONAL), "heartbeat")
    assert sim.bus.sent == []
    clock.now = 50.02
    run_once(sim)
    assert sim.bus.messages() == [Heartbeat(1, NodeState.OPERATIONAL)] and sim.sent == Counter(heartbeat=1)


def test_the_summary_before_any_sync_and_its_file(tmp_path):
    clock = HandClock(50.0)
    path = tmp_path / "summary.json"
    sim = FingerBusSimulator(RecordingBus(), paper_scenario(**QUIET), clock=clock, summary_path=path)
    assert sim.summary()["duration_s"] == 50.0 and sim.summary()["last_residual"] is None   # not started yet
    sim.start()
    clock.now = 52.5
    sim.shutdown()
    summary = sim.summary()
    assert set(summary) == {"scenario", "duration_s", "ticks_served", "slip_events", "slip_events_per_finger",
                            "max_residual", "last_residual", "min_cone_margin", "frames_sent", "frames_received",
                            "rx_errors", "faults_injected", "faults_expected_detections", "events_applied",
                            "setpoints_accepted", "setpoints_ignored", "node_states", "late_frames",
                            "max_lateness_s", "internal_errors", "after_events", "after_startup", "watchdog_trips",
                            "watchdog_trips_per_finger", "watchdog_log", "auth", "auth_rejected",
                            "auth_rejected_by_kind", "auth_emergencies", "attacks_sent", "forged_applied"}
    assert summary["watchdog_trips"] == 0 and summary["watchdog_trips_per_finger"] == [0] * 4
    assert summary["auth"] is False and summary["auth_rejected"] == summary["forged_applied"] == 0
    assert summary["attacks_sent"] == summary["auth_rejected_by_kind"] == {}
    assert summary["scenario"] == "paper" and summary["duration_s"] == 2.5 and summary["after_events"] == []
    assert summary["ticks_served"] == 0 and summary["last_residual"] is None and summary["min_cone_margin"] is None
    assert summary["late_frames"] == 0 and summary["max_lateness_s"] == 0.0 and summary["internal_errors"] == 0
    assert summary["faults_expected_detections"] == {} and summary["frames_sent"] == {"heartbeat": 5, "geometry": 16}
    assert json.loads(path.read_text()) == json.loads(json.dumps(summary))
