# Wrench schedules (constant, step, ramp, sine) and scenario events (regrasp, dropout, reboot, emergency).
import math

import pytest

from firmware_sim.wrench import WrenchSchedule
from firmware_sim import ScenarioError
from hand_protocol import ContactState, ForceSetpoint, Heartbeat, NodeState, WrenchForce, WrenchTorque
from hand_protocol.messages import Emergency, GeometryPage, PositionPage

from .client import messages_of

BASE = [-1.0, -1.0, 1.0, 0.0, -0.5, -0.5]


def test_constant_step_ramp_and_sine():
    schedule = WrenchSchedule([
        {"at": 1.0, "kind": "step", "value": [0, 0, 2, 0, 0, 0]},
        {"at": 2.0, "kind": "ramp", "to": [0, 0, 4, 0, 0, 0], "duration": 1.0},
        {"at": 4.0, "kind": "sine", "amplitude": [1, 0, 0, 0, 0, 0], "frequency_hz": 1.0, "duration": 0.5},
        {"at": 5.0, "kind": "constant", "value": BASE},
    ], BASE)
    assert schedule.at(0.5) == tuple(BASE)
    assert schedule.at(1.5)[2] == 2.0
    assert schedule.at(2.5)[2] == pytest.approx(3.0) and schedule.at(3.5)[2] == pytest.approx(4.0)
    assert schedule.at(4.25)[0] == pytest.approx(math.sin(2 * math.pi * 0.25)) and schedule.at(4.25)[2] == 4.0
    assert schedule.at(4.75)[0] == 0.0  # the sine's 0.5 s are over
    assert schedule.at(6.0) == tuple(BASE)


def test_a_ramp_after_a_ramp_starts_where_the_first_one_was():
    schedule = WrenchSchedule([{"at": 0.0, "kind": "ramp", "to": [0, 0, 10, 0, 0, 0], "duration": 2.0},
                               {"at": 1.0, "kind": "ramp", "to": [0, 0, 0, 0, 0, 0], "duration": 1.0}], [0] * 6)
    assert schedule.at(1.0)[2] == pytest.approx(5.0) and schedule.at(1.5)[2] == pytest.approx(2.5)


@pytest.mark.parametrize("segment", [{"at": 0, "kind": "wobble"}, {"at": 0, "kind": "ramp", "to": [0] * 6},
                                     {"at": -1, "kind": "step", "value": [0] * 6},
                                     {"at": 0, "kind": "step", "value": [0] * 5},
                                     {"at": 0, "kind": "sine", "amplitude": [0] * 6, "frequency_hz": 0}])
def test_bad_segments_are_scenario_errors(segment):
    with pytest.raises(ScenarioError, match=r"wrench\[0\]"):
        WrenchSchedule([segment], BASE)


def test_wrench_frames_follow_the_schedule(simulated):
    simulator, client = simulated(wrench=[{"at": 0.0, "kind": "ramp", "to": [0.0, 0.0, 4.0, 0.0, 0.0, 0.5],
                                           "duration": 0.4}])
    client.start_all()
    readings = []
    for _ in range(8):
        sent, items = client.sync_and_collect(0.05)
        force = messages_of(items, WrenchForce)[0]
        torque = messages_of(items, WrenchTorque)[0]
        assert force.counter == torque.counter
        readings.append((sent - simulator.started_at, force.fz, torque.tz))
    for elapsed, fz, tz in readings:
        fraction = min(1.0, elapsed / 0.4)
        assert fz == pytest.approx(1.0 + 3.0 * fraction, abs=0.1)
        assert tz == pytest.approx(-0.5 + 1.0 * fraction, abs=0.03)


def _contact(x):
    return {"position": [x, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
            "tangent2": [0.0, 0.0, 1.0], "mu": 0.6}


def test_contact_change_sends_a_new_geometry_version(simulated):
    simulator, client = simulated(events=[{"at": 0.1, "kind": "contact_change", "finger": 2, "contact": _contact(0.12)}])
    items = client.collect(0.2)
    pages = [page for page in messages_of(items, GeometryPage) if page.node == 2]
    assert [page.version for page in pages] == [0] * 4 + [1] * 4
    assert [page for page in pages if isinstance(page, PositionPage)][-1].x == pytest.approx(0.12)
    assert simulator.summary()["events_applied"] == {"contact_change": 1}


def test_dropout_and_return(simulated):
    simulator, client = simulated(events=[{"at": 0.1, "kind": "dropout", "finger": 3, "duration": 0.2}])
    client.start_all()
    answered = []
    for _ in range(30):
        sent, items = client.sync_and_collect(0.015)
        answered.append((sent - simulator.started_at, 3 in {s.node for s in messages_of(items, ContactState)}))
    outside = [present for elapsed, present in answered if elapsed < 0.09 or elapsed > 0.33]
    assert len(outside) >= 5 and sum(outside) >= 0.8 * len(outside)
    assert not any(present for elapsed, present in answered if 0.12 < elapsed < 0.29)
    beats = [item.time - simulator.started_at for item in client.log
             if isinstance(item.message, Heartbeat) and item.message.node == 3]
    assert not [t for t in beats if 0.11 < t < 0.29]


def test_reboot_needs_a_new_start(simulated):
    simulator, client = simulated(events=[{"at": 0.15, "kind": "reboot", "finger": 1}])
    client.start_all()
    client.send(ForceSetpoint(1, 0, 3.0, 0.0, 0.0))
    client.collect(0.2)
    boots = [item.message for item in client.log if isinstance(item.message, Heartbeat)
             and item.message.node == 1 and item.message.state == NodeState.BOOT]
    assert len(boots) == 2  # power-up and the reboot
    assert simulator.fingers[0].state == NodeState.PRE_OPERATIONAL and simulator.fingers[0].target[0] == 0.0
    _, items = client.sync_and_collect()
    assert 1 not in {s.node for s in messages_of(items, ContactState)}


def test_emergency_puts_the_node_in_fault(simulated):
    simulator, client = simulated(events=[{"at": 0.05, "kind": "emergency", "finger": 4, "code": 0x8110}])
    client.start_all()
    items = client.collect(0.1)

    def fault_heartbeat():
        return any(beat.node == 4 and beat.state == NodeState.FAULT and beat.error_code == 0x8110
                   for beat in messages_of(items, Heartbeat))

    for _ in range(20):  # the heartbeat's cycle may end after the window on a loaded machine
        if fault_heartbeat():
            break
        items += client.collect(0.05)
    emergencies = messages_of(items, Emergency)
    assert [(e.node, e.code) for e in emergencies] == [(4, 0x8110)]
    assert fault_heartbeat()
    client.send(ForceSetpoint(4, 0, 3.0, 0.0, 0.0))
    client.collect(0.02)
    assert simulator.summary()["setpoints_ignored"] == 1
