# A node that boots forgets the setpoints' counter history and answers SYNC with the SYNC's counter; the controller's BusPort forgets its history on the boot-up heartbeat.
import time

import pytest

from controller.port import BusPort
from firmware_sim import FingerBusSimulator
from hand_protocol import ForceSetpoint, Nmt, NmtCommand, Sync

from .client import eventually
from .conftest import paper_scenario

FINGERS = [1, 2, 3, 4]


def tick(port: BusPort, index: int):
    """One SYNC and its answers (drained first, as the tick loop does)."""
    inputs = port.drain()
    port.send(Sync.of_tick(index))
    return port.gather(port.clock() + 2.0, FINGERS, inputs)


def run_ticks(port: BusPort, first: int, count: int) -> list:
    return [tick(port, index) for index in range(first, first + count)]


@pytest.fixture
def port_and_simulator(buses):
    """A started simulator (paper scenario) and a BusPort on one virtual channel, every node operational."""
    sim_bus, port_bus = buses(), buses()
    simulator = FingerBusSimulator(sim_bus, paper_scenario(events=[{"at": 0.6, "kind": "reboot", "finger": 2}]))
    port = BusPort(port_bus)
    with simulator:
        port.send(Nmt(NmtCommand.START, 0))
        assert eventually(lambda: simulator.wrench_state.name == "OPERATIONAL")
        yield port, simulator
    sim_bus.shutdown()
    port_bus.shutdown()


@pytest.mark.parametrize("node", [3, 9])
def test_first_frame_after_an_nmt_reset_is_fresh(port_and_simulator, node):
    port, simulator = port_and_simulator
    run_ticks(port, 1, 7)                               # answers carry SYNC counters 2..8
    port.send(Nmt(NmtCommand.RESET_NODE, node))
    time.sleep(0.05)
    port.send(Nmt(NmtCommand.START, node))
    time.sleep(0.05)
    after = run_ticks(port, 8, 3)
    assert port.frames["bad_counter"] == 0 and port.frames["duplicate"] == 0
    if node == 9:
        assert all(inputs.wrench is not None for inputs in after)
        assert simulator.wrench_counter == Sync.of_tick(10).count % 16     # the last SYNC's, as before the reset
    else:
        assert all(node in inputs.states for inputs in after)
        assert [inputs.states[node].counter for inputs in after] == [Sync.of_tick(i).count % 16 for i in (8, 9, 10)]
    assert "CounterError" not in simulator.summary()["rx_errors"]


def test_first_frames_after_a_reboot_event_are_fresh(port_and_simulator):
    port, simulator = port_and_simulator
    port.send(ForceSetpoint(2, 5, 1.0, 0.0, 0.0))
    start = time.monotonic()
    index = 1
    while time.monotonic() - start < 0.5:               # before the reboot at 0.6 s
        tick(port, index)
        index += 1
    assert eventually(lambda: simulator.events_applied["reboot"] == 1)
    port.drain()
    port.send(Nmt(NmtCommand.START, 2))
    port.send(ForceSetpoint(2, 5, 1.0, 0.0, 0.0))       # no repeat: the finger forgot the setpoints' counter
    time.sleep(0.05)
    after = run_ticks(port, index, 3)
    assert [inputs.states[2].counter for inputs in after] == [Sync.of_tick(index + i).count % 16 for i in range(3)]
    assert port.frames["bad_counter"] == 0 and port.frames["duplicate"] == 0
    summary = simulator.summary()
    assert "CounterError" not in summary["rx_errors"] and summary["setpoints_accepted"] == 2
