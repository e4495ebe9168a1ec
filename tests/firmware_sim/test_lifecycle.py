# Node lifecycle over the bus: boot-up, NMT start/stop/reset, heartbeats, setpoints only when operational.
import pytest

from hand_protocol import (ContactState, ForceSetpoint, GeometryRequest, Heartbeat, Nmt, NmtCommand, NodeState,
                           WrenchForce)
from hand_protocol.messages import GeometryPage

from .client import eventually, messages_of


def test_boot_up_then_pre_operational_with_geometry(simulated):
    simulator, client = simulated()
    items = client.collect(0.25)
    beats = messages_of(items, Heartbeat)
    boot = [beat.node for beat in beats if beat.state == NodeState.BOOT]
    assert sorted(boot) == [1, 2, 3, 4, 9]
    assert {beat.state for beat in beats if beat.state != NodeState.BOOT} == {NodeState.PRE_OPERATIONAL}
    pages = messages_of(items, GeometryPage)
    assert sorted((page.node, page.PAGE) for page in pages) == [(n, p) for n in range(1, 5) for p in range(4)]


def test_heartbeat_period(simulated):
    simulator, client = simulated(heartbeat_period_s=0.05)
    items = client.collect(0.5)
    times = [item.time for item in items if isinstance(item.message, Heartbeat) and item.message.node == 2]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert len(gaps) >= 7 and all(0.03 < gap < 0.08 for gap in gaps[1:])


def test_no_answers_before_start_and_after_stop(simulated):
    simulator, client = simulated()
    client.collect(0.05)
    _, items = client.sync_and_collect()
    assert not messages_of(items, ContactState) and not messages_of(items, WrenchForce)
    client.send(ForceSetpoint(1, 0, 2.0, 0.0, 0.0))
    assert eventually(lambda: simulator.summary()["setpoints_ignored"] == 1)
    client.start_all()
    items = client.sync_and_await([1, 2, 3, 4])
    assert sorted(state.node for state in messages_of(items, ContactState)) == [1, 2, 3, 4]
    assert len(messages_of(items, WrenchForce)) == 1
    client.send(Nmt(NmtCommand.STOP, 2))
    assert eventually(lambda: simulator.summary()["node_states"][2] == "STOPPED")
    items = client.sync_and_await([1, 3, 4])
    assert sorted(state.node for state in messages_of(items, ContactState)) == [1, 3, 4]
    assert simulator.summary()["node_states"][2] == "STOPPED"


def test_reset_node_reboots_it(simulated):
    simulator, client = simulated()
    client.start_all()
    client.collect(0.05)
    client.send(ForceSetpoint(3, 0, 2.0, 0.0, 0.0))
    client.collect(0.05)
    client.send(Nmt(NmtCommand.RESET_NODE, 3))
    items = client.collect(0.05)
    beats = [beat for beat in messages_of(items, Heartbeat) if beat.node == 3]
    assert beats and beats[0].state == NodeState.BOOT
    assert len([page for page in messages_of(items, GeometryPage) if page.node == 3]) == 4
    assert simulator.fingers[2].state == NodeState.PRE_OPERATIONAL
    assert simulator.fingers[2].applied.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("state", [NodeState.PRE_OPERATIONAL, NodeState.STOPPED])
def test_setpoints_only_when_operational(simulated, state):
    simulator, client = simulated()
    client.start_all()
    command = NmtCommand.ENTER_PREOPERATIONAL if state == NodeState.PRE_OPERATIONAL else NmtCommand.STOP
    client.send(Nmt(command, 1))
    client.collect(0.02)
    client.send(ForceSetpoint(1, 0, 5.0, 0.0, 0.0))
    client.send(ForceSetpoint(2, 0, 5.0, 0.0, 0.0))
    client.collect(0.03)
    assert simulator.fingers[0].target.tolist() == [0.0, 0.0, 0.0]
    assert simulator.fingers[1].target[0] == pytest.approx(5.0)
    summary = simulator.summary()
    assert summary["setpoints_accepted"] == 1 and summary["setpoints_ignored"] == 1


def test_geometry_on_request(simulated):
    simulator, client = simulated()
    client.collect(0.05)
    client.send(GeometryRequest(2))
    pages = messages_of(client.collect(0.05), GeometryPage)
    assert sorted((page.node, page.PAGE) for page in pages) == [(2, p) for p in range(4)]
    client.send(GeometryRequest(0))
    pages = messages_of(client.collect(0.05), GeometryPage)
    assert len(pages) == 16 and {page.node for page in pages} == {1, 2, 3, 4}
