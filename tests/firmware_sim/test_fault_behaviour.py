# A finger after an emergency, seen on the bus: it keeps answering SYNC with the fault bit, holds or goes limp.
"""The simulator and the scripted client share ``time.monotonic``, so each
bound below is exact whatever the machine's load: a state computed after its
SYNC was sent and before it was received, a fault applied no earlier than
its scheduled time and before its EMCY frame was received."""

import math
import time

import pytest

from hand_protocol import ContactState, ForceSetpoint, Heartbeat, Nmt, NmtCommand, NodeState
from hand_protocol.messages import Emergency

from .client import eventually, messages_of

TAU = 0.05
FORCE = 5.0
FAULT_AT = 0.6
#: Wire quantisation of a measured force, N.
WIRE = 0.002


def _gripping(simulated, behaviour: str, **changes):
    """Fingers started, finger 4 at FORCE N, then an emergency on it at
    FAULT_AT s; returns (simulator, client, state before, EMCY receive time)."""
    simulator, client = simulated(actuator={"time_constant_s": TAU, "noise_n": 0.0, "fault_behaviour": behaviour},
                                  events=[{"at": FAULT_AT, "kind": "emergency", "finger": 4, "code": 0x8110}],
                                  **changes)
    client.start_all()
    client.collect(0.02)
    client.send(ForceSetpoint(4, 0, FORCE, 0.0, 0.0))
    client.collect(8 * TAU)
    before = _state_of(client.sync_and_await([1, 2, 3, 4]), 4)
    assert client.wait_for(Emergency, timeout=5.0)
    emergency_at = next(item.time for item in client.log if isinstance(item.message, Emergency))
    return simulator, client, before, emergency_at


def _state_of(items, node: int) -> ContactState:
    return next(state for state in messages_of(items, ContactState) if state.node == node)


def _faulted_states(client, duration: float) -> list[tuple[float, float, ContactState]]:
    """(SYNC sent, state received, finger 4's state) for SYNCs over ``duration`` s."""
    samples, end = [], time.monotonic() + duration
    while time.monotonic() < end:
        sent = time.monotonic()
        items = client.sync_and_await([1, 2, 3, 4])
        received = next(item.time for item in items if isinstance(item.message, ContactState)
                        and item.message.node == 4)
        samples.append((sent, received, _state_of(items, 4)))
        client.collect(TAU / 4)
    return samples


def test_hold_keeps_the_force_and_answers_with_the_fault_bit(simulated):
    simulator, client, before, _ = _gripping(simulated, "hold")
    assert not before.fault and before.normal == pytest.approx(FORCE, abs=WIRE)
    samples = _faulted_states(client, 4 * TAU)
    assert len(samples) >= 4
    assert all(state.fault and state.normal == pytest.approx(FORCE, abs=WIRE) for _, _, state in samples)
    summary = simulator.summary()
    assert summary["node_states"][4] == "FAULT" and summary["events_applied"] == {"emergency": 1}
    client.collect(0.05)
    assert simulator.summary()["frames_sent"]["state"] == len(messages_of(client.log, ContactState))


def test_limp_decays_through_the_lag_to_below_one_percent(simulated):
    simulator, client, before, emergency_at = _gripping(simulated, "limp")
    fault_earliest = simulator.started_at + FAULT_AT
    samples = _faulted_states(client, 7 * TAU)
    assert all(state.fault for _, _, state in samples)
    for sent, received, state in samples:  # F exp(-t / tau) with t between the two bounds
        assert state.normal <= FORCE * math.exp(-(sent - emergency_at) / TAU) + WIRE
        assert state.normal >= before.normal * math.exp(-(received - fault_earliest) / TAU) - WIRE
    normals = [state.normal for _, _, state in samples]
    assert all(b <= a + WIRE for a, b in zip(normals, normals[1:]))
    assert max(normals) > 0.1 * before.normal  # seen on its way down, not dropped at once
    late = [state.normal for sent, _, state in samples if sent - emergency_at >= 5 * TAU]
    assert late and all(normal < 0.01 * before.normal for normal in late)
    assert simulator.summary()["node_states"][4] == "FAULT"


@pytest.mark.parametrize("behaviour", ["hold", "limp"])
def test_a_faulted_finger_ignores_setpoints(simulated, behaviour):
    simulator, client, _, _ = _gripping(simulated, behaviour)
    client.collect(6 * TAU)
    settled = _faulted_states(client, TAU)[-1][2].normal
    client.send(ForceSetpoint(4, 1, 1.0, 0.0, 0.0))
    assert eventually(lambda: simulator.summary()["setpoints_ignored"] == 1)
    client.collect(2 * TAU)
    samples = _faulted_states(client, TAU)
    assert all(state.fault and state.normal == pytest.approx(settled, abs=0.01 * FORCE) for _, _, state in samples)
    assert simulator.summary()["setpoints_accepted"] == 1  # only the one before the fault


def test_a_reset_reboots_a_faulted_finger(simulated):
    simulator, client, _, _ = _gripping(simulated, "hold")
    client.send(Nmt(NmtCommand.RESET_NODE, 4))
    # a FAULT heartbeat sent before the reset was handled may still arrive first (a loaded machine);
    # the node's next heartbeats are its boot-up, and none says FAULT again
    states: list[NodeState] = []
    deadline = time.monotonic() + 5.0
    while NodeState.BOOT not in states and time.monotonic() < deadline:
        states += [beat.state for beat in messages_of(client.collect(0.01), Heartbeat) if beat.node == 4]
    assert NodeState.BOOT in states, states
    assert set(states[:states.index(NodeState.BOOT)]) <= {NodeState.FAULT}, states
    later = [beat.state for beat in messages_of(client.collect(0.05), Heartbeat) if beat.node == 4]
    assert NodeState.FAULT not in later, later
    assert eventually(lambda: simulator.summary()["node_states"][4] == "PRE_OPERATIONAL")
    items = client.sync_and_await([1, 2, 3])
    assert sorted(state.node for state in messages_of(items, ContactState)) == [1, 2, 3]


@pytest.mark.parametrize("behaviour", ["hold", "limp"])
def test_a_dropout_keeps_its_last_force(simulated, behaviour):
    simulator, client = simulated(actuator={"time_constant_s": TAU, "noise_n": 0.0, "fault_behaviour": behaviour},
                                  events=[{"at": 0.3, "kind": "dropout", "finger": 3, "duration": 0.1}])
    client.start_all()
    client.collect(0.02)
    client.send(ForceSetpoint(3, 0, FORCE, 0.0, 0.0))
    client.collect(simulator.started_at + 0.32 - time.monotonic())
    sent = time.monotonic()
    items = client.sync_and_await([1, 2, 4])
    returned = simulator.started_at + 0.4
    assert sent > simulator.started_at + 0.3
    assert not [item for item in items if isinstance(item.message, ContactState) and item.message.node == 3
                and item.time < returned]  # silent while dropped out
    client.collect(returned + 0.05 - time.monotonic())
    state = _state_of(client.sync_and_await([1, 2, 3, 4]), 3)
    assert not state.fault and state.normal == pytest.approx(FORCE, abs=WIRE)
    summary = simulator.summary()
    assert summary["events_applied"] == {"dropout": 1} and summary["node_states"][3] == "OPERATIONAL"


@pytest.mark.parametrize("behaviour", ["hold", "limp"])
def test_a_stopped_finger_follows_its_safe_behaviour(simulated, behaviour):
    simulator, client = simulated(actuator={"time_constant_s": TAU, "noise_n": 0.0, "fault_behaviour": behaviour})
    client.start_all()
    client.collect(0.02)
    client.send(ForceSetpoint(4, 0, FORCE, 0.0, 0.0))
    client.collect(8 * TAU)
    client.send(Nmt(NmtCommand.STOP, 4))
    assert eventually(lambda: simulator.fingers[3].state == NodeState.STOPPED)
    client.collect(8 * TAU)
    with simulator._lock:
        finger = simulator.fingers[3]
        finger.advance(time.monotonic())
        target, applied = finger.target.tolist(), float(finger.applied[0])
    if behaviour == "hold":
        assert target == [FORCE, 0.0, 0.0] and applied == pytest.approx(FORCE, abs=0.01)
    else:  # limp: the force decays through the lag, exp(-8) of it left
        assert target == [0.0, 0.0, 0.0] and applied < FORCE * math.exp(-7)
