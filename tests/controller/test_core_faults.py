# ControllerCore.update tick by tick on a fake clock: every fault flag, the held setpoint, both safe states.
"""Each test drives :meth:`controller.core.ControllerCore.update` with hand-made
:class:`controller.port.TickInputs` (no bus), except the BUS_ERROR and
release tests, which run :class:`controller.loop.TickLoop` over a
:class:`controller.port.BusPort` on a tiny scripted bus. The core is built
as :func:`controller.session.prepare_core` builds it, from the paper's four
contacts and wrench; it starts at the paper's initial forces, so the
iterate visibly moves from tick to tick and a held setpoint is told apart
from an iterated one. Every output of every core in this file passes
:func:`assert_valid_outputs`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter, deque

import can
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.core import ControllerCore, TickOutputs
from controller.loop import TickLoop
from controller.port import BusPort, TickInputs
from controller.replay import LoggedRegrasps
from controller.safety import Fault, quantize, wire_resolution_n
from controller.session import prepare_core
from hand_protocol import (EMCY_ERROR_RESET, ContactState, ControllerStatus, Emergency, ForceSetpoint, Nmt, NmtCommand, NodeState,
                           Sync, WrenchForce, WrenchTorque, decode, encode)

NODES = [1, 2, 3, 4]
ITERATIONS = 3          # K per tick
NO_DEADLINE = math.inf
#: A wrench the grasp balances only with normal forces far beyond the 25 N limit.
OVER_THE_LIMIT = np.array([30.0, -1.0, 30.0, 0.0, 0.0, 0.0])
#: A wrench no squeeze up to 1e6 N balances: retarget refuses it.
UNBALANCEABLE = np.array([1e7, 0.0, 0.0, 0.0, 0.0, 0.0])


class FakeClock:
    """Seconds that pass only when slept through, or by ``step`` on every reading."""

    def __init__(self, step: float = 0.0):
        self.now = 100.0
        self.step = step
        self.readings = 0

    def __call__(self) -> float:
        self.readings += 1
        now = self.now
        self.now += self.step
        return now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def assert_valid_outputs(core: ControllerCore, out: TickOutputs) -> None:
    """What the core may send: every controlled finger or none, never a lost
    one nor one whose geometry changed since its setpoint was computed or
    which reports a geometry version the core does not hold; each
    setpoint finite, on the wire grid, inside its cone by ``cone_margin_n``
    and within the limits."""
    config = core.config
    assert set(out.setpoints) in (set(), set(core.plan.nodes) - core.regrasping - core.found - core.mismatched), \
        out.setpoints
    assert not set(out.setpoints) & out.lost and out.lost == core.lost
    for index, node in enumerate(core.plan.nodes):
        if node not in out.setpoints:
            continue
        force = np.asarray(out.setpoints[node])
        assert force.shape == (3,), (node, force)
        assert np.all(np.isfinite(force)), (node, force)
        np.testing.assert_array_equal(force, quantize(force, wire_resolution_n()))
        margin = core.plan.mu[index] * force[0] - math.hypot(force[1], force[2])
        assert margin >= config.cone_margin_n - 1e-12, (node, force, margin)
        assert force[0] <= config.max_normal_n, (node, force)
        assert np.all(np.abs(force[1:]) <= config.max_tangential_n), (node, force)


def _watched(core: ControllerCore) -> ControllerCore:
    """The core with every update's outputs checked by assert_valid_outputs."""
    update = core.update

    def checked_update(inputs: TickInputs, compute_deadline: float) -> TickOutputs:
        out = update(inputs, compute_deadline)
        assert_valid_outputs(core, out)
        return out

    core.update = checked_update
    return core


@pytest.fixture
def make_core(paper, paper_geometries):
    """Builds a watched core as prepare_core does, from the paper's grasp;
    keyword arguments replace config fields. A lost finger is a fault here
    (max_lost 0); tests/controller/test_lost_fingers.py covers the others
    taking its load. Closes every core it made."""
    made = []

    def make(*, clock=None, executor=None, **changes) -> ControllerCore:
        settings = {"max_iterations": ITERATIONS, "initial_forces": tuple(paper.initial_forces), "stale_ticks": 3,
                    "hold_ticks": 4, "max_lost": 0} | changes
        config = ControllerConfig(**settings)
        core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()),
                            clock or FakeClock(), LoggedRegrasps() if executor is None else executor)
        made.append(core)
        return _watched(core)

    yield make
    for core in made:
        core.close()


@pytest.fixture
def wrench(paper):
    return paper.external_wrench.copy()


#: node -> the geometry version each finger reports in its state frames: that of the last geometry
#: a test handed in for it (as a finger reports the geometry it sent), else 0.
REPORTED_VERSIONS: dict[int, int] = {}


@pytest.fixture(autouse=True)
def fingers_report_version_zero():
    REPORTED_VERSIONS.clear()


def states(nodes=NODES, **bits) -> dict[int, ContactState]:
    """A contact state (1 N measured, counter 0, the version in REPORTED_VERSIONS) for each node."""
    return {node: ContactState(node, 0, 1.0, 0.0, 0.0, **({"geometry_version": REPORTED_VERSIONS.get(node, 0)} | bits))
            for node in nodes}


def healthy(wrench, /, **fields) -> TickInputs:
    """Every finger's state and the wrench, plus ``fields``; the fingers of
    ``geometries`` report those versions from this tick on."""
    REPORTED_VERSIONS.update({geometry.node: geometry.version for geometry in fields.get("geometries", ())})
    return TickInputs(**({"states": states(), "wrench": np.array(wrench, float)} | fields))


def as_array(out: TickOutputs) -> np.ndarray:
    """Setpoints (N, 3) in node order."""
    return np.array([out.setpoints[node] for node in NODES])


def fault_sequence(outputs) -> list[Fault]:
    return [out.faults for out in outputs]


def assert_balances(grasp, setpoints: np.ndarray, wrench: np.ndarray, roundings: int = 1) -> None:
    """|W c + f_ext| per row within what rounding each component to the wire can leave."""
    residual = grasp.grasp_matrix @ setpoints.ravel() + wrench
    bound = np.abs(grasp.grasp_matrix).sum(axis=1) * roundings * wire_resolution_n() / 2 + 1e-9
    assert np.all(np.abs(residual) <= bound), (residual, bound)


# healthy ticks and the compute deadline ------------------------------------------

def test_healthy_ticks_send_iterated_setpoints_to_every_finger_without_faults(make_core, wrench):
    core = make_core()
    outputs = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(3)]
    for out in outputs:
        assert out.faults == Fault(0) and out.iterations == ITERATIONS
        assert out.start_nodes == [] and out.stop_nodes == []
        assert sorted(out.setpoints) == NODES
        assert_balances(core.grasp, as_array(out), wrench)
    assert not np.array_equal(as_array(outputs[0]), as_array(outputs[1]))  # the iterate moves
    assert outputs[0].cost > outputs[1].cost > outputs[2].cost
    assert core.hold == 0 and not core.fault_ticks


def test_iterations_stop_when_the_clock_passes_the_compute_deadline(make_core, wrench):
    clock = FakeClock(step=1e-3)        # every reading of the clock costs 1 ms
    core = make_core(clock=clock, max_iterations=10)
    # readings at +0, +1, +2, +3 ms are before +3.5 ms; the one at +4 ms is not
    out = core.update(healthy(wrench), clock.now + 3.5e-3)
    assert out.iterations == 4 and out.faults == Fault(0) and sorted(out.setpoints) == NODES
    assert clock.readings == 5


def test_a_deadline_already_passed_runs_no_iteration_and_resends_the_setpoints(make_core, wrench):
    clock = FakeClock(step=1e-3)
    core = make_core(clock=clock, max_iterations=10)
    first = core.update(healthy(wrench), NO_DEADLINE)
    assert first.iterations == 10
    late = core.update(healthy(wrench), clock.now - 1e-3)
    assert late.iterations == 0 and late.faults == Fault(0)
    np.testing.assert_array_equal(as_array(late), as_array(first))


def test_iterations_are_capped_at_k_when_time_is_left(make_core, wrench):
    core = make_core(clock=FakeClock(step=1e-6), max_iterations=7)
    assert core.update(healthy(wrench), NO_DEADLINE).iterations == 7


# STALE_NODE, STALE_WRENCH, late data ---------------------------------------------

def test_a_finger_missing_more_than_stale_ticks_is_a_stale_node(make_core, wrench):
    core = make_core(stale_ticks=3, hold_ticks=10)
    core.update(healthy(wrench), NO_DEADLINE)                     # tick 1: finger 3 last seen
    missing = [core.update(healthy(wrench, states=states([1, 2, 4])), NO_DEADLINE) for _ in range(5)]
    # ticks 2-4 are 1-3 ticks after finger 3 was seen: not yet stale; ticks 5, 6 are
    assert fault_sequence(missing) == [Fault(0)] * 3 + [Fault.STALE_NODE] * 2
    for out in missing:                 # a silent finger does not stop the others' commands
        assert sorted(out.setpoints) == NODES and out.iterations == ITERATIONS
    back = core.update(healthy(wrench), NO_DEADLINE)
    assert back.faults == Fault(0) and core.hold == 0
    assert core.fault_ticks["STALE_NODE"] == 2


def test_a_state_from_a_node_outside_the_grasp_does_not_keep_a_finger_alive(make_core, wrench):
    core = make_core(stale_ticks=1)
    outputs = [core.update(healthy(wrench, states=states([1, 2, 3, 7])), NO_DEADLINE) for _ in range(2)]
    assert fault_sequence(outputs) == [Fault(0), Fault.STALE_NODE]


def test_a_wrench_missing_more_than_stale_ticks_is_a_stale_wrench(make_core, wrench):
    core = make_core(stale_ticks=3, hold_ticks=10)
    core.update(healthy(wrench), NO_DEADLINE)
    missing = [core.update(healthy(wrench, wrench=None), NO_DEADLINE) for _ in range(5)]
    assert fault_sequence(missing) == [Fault(0)] * 3 + [Fault.STALE_WRENCH] * 2
    for out in missing:                 # the last wrench is still balanced meanwhile
        assert sorted(out.setpoints) == NODES and out.iterations == ITERATIONS
        assert_balances(core.grasp, as_array(out), wrench)
    assert core.update(healthy(wrench), NO_DEADLINE).faults == Fault(0)
    assert core.fault_ticks["STALE_WRENCH"] == 2


def test_late_states_count_as_alive(make_core, wrench):
    core = make_core(stale_ticks=1)
    outputs = [core.update(healthy(wrench, states={}, late_states=states()), NO_DEADLINE) for _ in range(6)]
    assert fault_sequence(outputs) == [Fault(0)] * 6
    assert all(sorted(out.setpoints) == NODES for out in outputs)


def test_a_late_wrench_counts_as_seen_and_is_the_newest_wrench(make_core, wrench):
    core = make_core(stale_ticks=1)
    newer = wrench + [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
    outputs = [core.update(healthy(wrench, wrench=None, late_wrench=newer.copy()), NO_DEADLINE) for _ in range(4)]
    assert fault_sequence(outputs) == [Fault(0)] * 4
    np.testing.assert_array_equal(core.grasp.wrench, newer)
    assert_balances(core.grasp, as_array(outputs[-1]), newer)


def test_the_tick_s_own_wrench_wins_over_a_late_one(make_core, wrench):
    core = make_core()
    newer = wrench + [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    out = core.update(healthy(newer, late_wrench=wrench.copy()), NO_DEADLINE)
    assert out.faults == Fault(0)
    np.testing.assert_array_equal(core.grasp.wrench, newer)
    assert_balances(core.grasp, as_array(out), newer)


# FRAME_ERROR -------------------------------------------------------------------

def test_decode_errors_of_the_tick_are_a_frame_error_and_commands_go_on(make_core, wrench):
    core = make_core()
    bad = core.update(healthy(wrench, errors=Counter(bad_crc=2, duplicate=1)), NO_DEADLINE)
    assert bad.faults == Fault.FRAME_ERROR
    assert bad.iterations == ITERATIONS and sorted(bad.setpoints) == NODES
    assert core.update(healthy(wrench), NO_DEADLINE).faults == Fault(0)


def test_frame_errors_alone_never_lead_to_the_safe_state(make_core, wrench):
    core = make_core(hold_ticks=1)
    outputs = [core.update(healthy(wrench, errors=Counter(bad_crc=1)), NO_DEADLINE) for _ in range(5)]
    assert fault_sequence(outputs) == [Fault.FRAME_ERROR] * 5
    assert core.hold == 0 and all(out.iterations == ITERATIONS for out in outputs)


# NODE_FAULT ----------------------------------------------------------------------

def test_an_emergency_is_a_node_fault_that_holds_the_last_setpoints(make_core, wrench):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    out = core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    assert out.faults == Fault.NODE_FAULT and out.iterations == 0
    np.testing.assert_array_equal(as_array(out), held)
    assert core.node_states[2] == NodeState.FAULT and core.events["emergencies"] == 1


def test_a_node_in_emergency_stays_in_fault_until_it_reports_operational(make_core, wrench):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    still = core.update(healthy(wrench), NO_DEADLINE)               # good states, no heartbeat yet
    assert still.faults == Fault.NODE_FAULT and still.iterations == 0
    np.testing.assert_array_equal(as_array(still), held)
    back = core.update(healthy(wrench, heartbeats={2: NodeState.OPERATIONAL}), NO_DEADLINE)
    assert back.faults == Fault(0) and back.iterations == ITERATIONS
    assert not np.array_equal(as_array(back), held)                 # iterating again


def test_an_emcy_error_reset_clears_the_node_fault_at_once(make_core, wrench):
    """CiA 301's EMCY 0x0000 ("error reset or no error"): the node's error is gone, and the next tick
    iterates again without waiting for the node's heartbeat."""
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    back = core.update(healthy(wrench, emergencies=[Emergency(2, EMCY_ERROR_RESET, 0, 0)]), NO_DEADLINE)
    assert back.faults == Fault(0) and back.iterations == ITERATIONS
    assert not np.array_equal(as_array(back), held)
    assert core.node_states[2] == NodeState.OPERATIONAL
    assert core.events["emergencies"] == 1 and core.events["emergency_resets"] == 1


def test_an_emcy_error_reset_of_a_healthy_node_is_no_fault(make_core, wrench):
    core = make_core(hold_ticks=10)
    core.update(healthy(wrench), NO_DEADLINE)
    out = core.update(healthy(wrench, emergencies=[Emergency(3, EMCY_ERROR_RESET, 0, 0)]), NO_DEADLINE)
    assert out.faults == Fault(0) and out.iterations == ITERATIONS and not out.lost
    assert core.node_states[3] == NodeState.OPERATIONAL and core.events["emergencies"] == 0


def test_the_canopen_emcy_producer_s_error_and_reset_fault_and_clear_the_node(make_core, wrench):
    """canopen's EmcyProducer as the node (an independent CiA 301 peer): its EMCY 0x1000 is a node fault,
    its EMCY reset (code 0x0000) clears it; the controller's port decodes both from the bus."""
    canopen = pytest.importorskip("canopen")
    channel = "emcy-reset"
    with can.Bus(interface="virtual", channel=channel) as node_bus, \
            can.Bus(interface="virtual", channel=channel) as controller_bus:
        network = canopen.Network(node_bus)
        producer = network.add_node(canopen.LocalNode(2, canopen.ObjectDictionary())).emcy
        port = BusPort(controller_bus)
        core = make_core(hold_ticks=10)
        core.update(healthy(wrench), NO_DEADLINE)
        producer.send(0x1000, 1)
        faulted = core.update(healthy(wrench, emergencies=_emergencies(port)), NO_DEADLINE)
        producer.reset()
        cleared = core.update(healthy(wrench, emergencies=_emergencies(port)), NO_DEADLINE)
    assert faulted.faults == Fault.NODE_FAULT and cleared.faults == Fault(0)
    assert core.events["emergencies"] == 1 and core.events["emergency_resets"] == 1


def _emergencies(port: BusPort, timeout_s: float = 2.0) -> list[Emergency]:
    """The emergencies the port reads within ``timeout_s`` (the first one to arrive)."""
    for _ in range(int(timeout_s / 0.01)):
        if emergencies := port.drain().emergencies:
            return emergencies
        time.sleep(0.01)
    return []


def test_an_emergency_from_a_node_outside_the_grasp_is_counted_not_a_finger_fault(make_core, wrench):
    core = make_core()
    out = core.update(healthy(wrench, emergencies=[Emergency(7, 0x1000, 1, 0)]), NO_DEADLINE)
    assert out.faults == Fault(0) and out.iterations == ITERATIONS
    assert core.events["emergencies"] == 1


@pytest.mark.parametrize("where", ["states", "late_states"])
def test_the_fault_bit_of_a_contact_state_is_a_node_fault(make_core, wrench, where):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    reported = states() | {4: ContactState(4, 0, 1.0, 0.0, 0.0, fault=True)}
    inputs = healthy(wrench, states={}, late_states=reported) if where == "late_states" else \
        healthy(wrench, states=reported)
    out = core.update(inputs, NO_DEADLINE)
    assert out.faults == Fault.NODE_FAULT and out.iterations == 0
    np.testing.assert_array_equal(as_array(out), held)
    assert core.node_states[4] == NodeState.FAULT
    # a later state without the bit does not clear it: only the node's heartbeat does
    assert core.update(healthy(wrench), NO_DEADLINE).faults == Fault.NODE_FAULT
    assert core.update(healthy(wrench, heartbeats={4: NodeState.OPERATIONAL}), NO_DEADLINE).faults == Fault(0)


@pytest.mark.parametrize("state", [NodeState.STOPPED, NodeState.FAULT])
def test_a_heartbeat_stopped_or_in_fault_is_a_node_fault_without_a_restart(make_core, wrench, state):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    out = core.update(healthy(wrench, heartbeats={3: state}), NO_DEADLINE)
    assert out.faults == Fault.NODE_FAULT and out.start_nodes == [] and out.iterations == 0
    np.testing.assert_array_equal(as_array(out), held)
    assert core.events["node_restarts"] == 0


@pytest.mark.parametrize("state", [NodeState.PRE_OPERATIONAL, NodeState.BOOT])
def test_a_pre_operational_or_booting_node_is_a_node_fault_and_gets_nmt_start(make_core, wrench, state):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    out = core.update(healthy(wrench, heartbeats={1: NodeState.OPERATIONAL, 3: state}), NO_DEADLINE)
    assert out.faults == Fault.NODE_FAULT and out.start_nodes == [3] and out.iterations == 0
    np.testing.assert_array_equal(as_array(out), held)
    assert core.events["node_restarts"] == 1
    again = core.update(healthy(wrench, heartbeats={3: state}), NO_DEADLINE)
    assert again.start_nodes == [3] and core.events["node_restarts"] == 1  # asked again, one restart
    started = core.update(healthy(wrench, heartbeats={3: NodeState.OPERATIONAL}), NO_DEADLINE)
    assert started.faults == Fault(0) and started.start_nodes == [] and started.iterations == ITERATIONS


def test_a_heartbeat_of_a_node_outside_the_grasp_is_ignored(make_core, wrench):
    core = make_core()
    out = core.update(healthy(wrench, heartbeats={7: NodeState.PRE_OPERATIONAL}), NO_DEADLINE)
    assert out.faults == Fault(0) and out.start_nodes == []


# INFEASIBLE_WRENCH -------------------------------------------------------------

def test_a_wrench_needing_forces_beyond_the_limits_is_infeasible_and_the_last_setpoints_hold(make_core, wrench):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    rejected = core.events["setpoints_rejected"]
    outputs = [core.update(healthy(OVER_THE_LIMIT), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(outputs) == [Fault.INFEASIBLE_WRENCH] * 3
    for out in outputs:
        np.testing.assert_array_equal(as_array(out), held)
    assert core.events["setpoints_rejected"] == rejected + 3


def test_a_wrench_the_grasp_cannot_balance_is_refused_and_the_grasp_is_unchanged(make_core, wrench):
    core = make_core(hold_ticks=10)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    out = core.update(healthy(UNBALANCEABLE), NO_DEADLINE)
    assert out.faults == Fault.INFEASIBLE_WRENCH and out.iterations == 0
    np.testing.assert_array_equal(as_array(out), held)
    np.testing.assert_array_equal(core.grasp.wrench, wrench)
    back = core.update(healthy(wrench), NO_DEADLINE)
    assert back.faults == Fault(0) and back.iterations == ITERATIONS


@pytest.mark.filterwarnings("error::RuntimeWarning")    # refused up front: no NaN arithmetic in the grasp
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "+inf", "-inf"])
@pytest.mark.parametrize("component", [0, 4])
def test_a_non_finite_wrench_is_infeasible_and_the_last_setpoints_hold(make_core, wrench, bad, component):
    core = make_core(hold_ticks=10, stale_ticks=1)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    broken = wrench.copy()
    broken[component] = bad
    outputs = [core.update(healthy(broken), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(outputs) == [Fault.INFEASIBLE_WRENCH] * 3   # seen, so not stale
    for out in outputs:
        assert out.iterations == 0
        np.testing.assert_array_equal(as_array(out), held)
    np.testing.assert_array_equal(core.grasp.wrench, wrench)


# REGRASP -------------------------------------------------------------------------

def _moved(geometry, version=1, position=(0.12, -0.02, 0.0)):
    return dataclasses.replace(geometry, version=version, position=position)


def test_a_pending_regrasp_takes_the_finger_out_and_the_others_follow_the_wrench(make_core, wrench,
                                                                                 paper_geometries):
    regrasps = LoggedRegrasps()
    regrasps.finished = False
    core = make_core(executor=regrasps, max_lost=1)
    core.update(healthy(wrench), NO_DEADLINE)
    newer = wrench + [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    pending = [core.update(healthy(wrench, geometries=[_moved(paper_geometries[3], position=(0.04, 0.02, 0.0))]), NO_DEADLINE),
               core.update(healthy(newer), NO_DEADLINE)]
    assert fault_sequence(pending) == [Fault.REGRASP] * 2 and core.events["regrasps"] == 1
    for out in pending:     # no setpoint for finger 3's old contact; the others iterate on their sub-grasp
        assert sorted(out.setpoints) == [1, 2, 4] and out.lost == {3} and out.iterations == ITERATIONS
    np.testing.assert_array_equal(core.wrench, newer)                  # followed while regrasping
    assert pending[1].residual <= 4 * wire_resolution_n()              # with finger 3's measured force
    assert core.degraded.summary()["events"][0]["reasons"] == {"3": "regrasp"}


def test_a_pending_regrasp_without_sub_grasps_holds_the_others_and_reaches_the_safe_state(make_core, wrench,
                                                                                         paper_geometries):
    regrasps = LoggedRegrasps()
    regrasps.finished = False
    core = make_core(executor=regrasps, hold_ticks=1)                 # max_lost 0
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    outputs = [core.update(healthy(wrench, geometries=[_moved(paper_geometries[2])]), NO_DEADLINE)]
    outputs += [core.update(healthy(wrench), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(outputs) == [Fault.REGRASP] + [Fault.REGRASP | Fault.SAFE_STATE] * 3
    for out in outputs:     # the others hold (no squeeze: finger 2's share would be missing), finger 2 gets none
        assert sorted(out.setpoints) == [1, 3, 4] and out.iterations == 0
        np.testing.assert_array_equal(np.array([out.setpoints[n] for n in (1, 3, 4)]), held[[0, 2, 3]])


def test_a_finished_regrasp_is_used_from_the_next_tick(make_core, wrench, paper_geometries):
    regrasps = LoggedRegrasps()
    regrasps.finished = False
    core = make_core(executor=regrasps)
    core.update(healthy(wrench), NO_DEADLINE)                          # tick 1
    core.update(healthy(wrench, geometries=[_moved(paper_geometries[2])]), NO_DEADLINE)   # tick 2: started
    core.update(healthy(wrench), NO_DEADLINE)                          # tick 3: pending
    regrasps.finish()
    newer = wrench + [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    out = core.update(healthy(newer), NO_DEADLINE)                     # tick 4: the new grasp
    assert out.faults == Fault(0) and out.iterations == ITERATIONS
    assert core.grasp.versions == {1: 0, 2: 1, 3: 0, 4: 0}
    assert core.grasp.grasp_matrix[5, 3] == pytest.approx(0.12)       # finger 2's new position
    assert list(core.regrasp_ticks) == [2]
    assert_balances(core.grasp, as_array(out), newer)


def test_a_long_regrasp_held_by_the_others_does_not_lead_to_the_safe_state(make_core, wrench, paper_geometries):
    regrasps = LoggedRegrasps()
    regrasps.finished = False
    core = make_core(executor=regrasps, hold_ticks=1, max_lost=1)
    core.update(healthy(wrench), NO_DEADLINE)
    outputs = [core.update(healthy(wrench, geometries=[_moved(paper_geometries[3], position=(0.04, 0.02, 0.0))]), NO_DEADLINE)]
    outputs += [core.update(healthy(wrench), NO_DEADLINE) for _ in range(4)]
    assert fault_sequence(outputs) == [Fault.REGRASP] * 5 and core.hold == 0
    regrasps.finish()
    back = core.update(healthy(wrench), NO_DEADLINE)                   # found: through the new full grasp
    assert back.faults == Fault(0) and sorted(back.setpoints) == NODES and back.lost == frozenset()
    assert core.grasp.versions[3] == 1 and core.degraded.summary()["events"][-1]["returned"] == [3]


def test_a_state_frame_naming_a_geometry_version_not_held_takes_the_finger_out_at_once(make_core, wrench,
                                                                                      paper_geometries):
    """Finger 3 moved and no page of its change arrived: its state frames name version 1, so it is out
    of control from that tick (never a setpoint of the old geometry), the others hold the object, it is
    asked for its geometry every tick, and it comes back through the new grasp once the pages arrive."""
    core = make_core(max_lost=1, hold_ticks=1)
    core.update(healthy(wrench), NO_DEADLINE)
    REPORTED_VERSIONS[3] = 1
    outputs = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(4)]
    assert fault_sequence(outputs) == [Fault.REGRASP] * 4 and core.hold == 0        # held: no safe state
    assert all(sorted(out.setpoints) == [1, 2, 4] and out.lost == {3} and out.geometry_wanted == [3]
               for out in outputs)
    assert core.events["geometry_mismatches"] == 1 and core.events["regrasps"] == 0
    core.update(healthy(wrench, geometries=[_moved(paper_geometries[3], position=(0.04, 0.02, 0.0))]), NO_DEADLINE)
    back = core.update(healthy(wrench), NO_DEADLINE)
    assert back.faults == Fault(0) and sorted(back.setpoints) == NODES and back.geometry_wanted == []
    assert core.grasp.versions[3] == 1 and core.events["regrasps"] == 1


def test_a_geometry_version_not_held_without_sub_grasps_holds_the_others_then_the_safe_state(make_core, wrench):
    core = make_core(hold_ticks=1)                                     # max_lost 0
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    REPORTED_VERSIONS[2] = 1
    outputs = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(4)]
    assert fault_sequence(outputs) == [Fault.REGRASP] + [Fault.REGRASP | Fault.SAFE_STATE] * 3
    for out in outputs:     # the others hold (no squeeze: finger 2's share would be missing), finger 2 gets none
        assert sorted(out.setpoints) == [1, 3, 4] and out.iterations == 0 and out.geometry_wanted == [2]
        np.testing.assert_array_equal(np.array([out.setpoints[n] for n in (1, 3, 4)]), held[[0, 2, 3]])


def test_a_geometry_of_the_same_version_or_an_unknown_node_is_no_regrasp(make_core, wrench, paper_geometries):
    core = make_core()
    same_version = _moved(paper_geometries[2], version=0)
    stranger = dataclasses.replace(_moved(paper_geometries[2]), node=7)
    out = core.update(healthy(wrench, geometries=[same_version, stranger]), NO_DEADLINE)
    assert out.faults == Fault(0) and out.iterations == ITERATIONS
    assert core.events["regrasps"] == 0 and core.grasp.grasp_matrix[5, 3] == pytest.approx(0.15)


def _parallel_normals(geometries):
    """Every normal along -y: no force can push the object along +y, as the wrench needs."""
    return [dataclasses.replace(geometries[node], version=1, normal=(0.0, -1.0, 0.0), left_handed=False)
            for node in (1, 2)]


def _zero_normal(geometries):
    return [dataclasses.replace(geometries[3], version=1, normal=(0.0, 0.0, 0.0))]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")      # numpy on a zero-length normal
@pytest.mark.parametrize("bad_geometry,flag", [(_parallel_normals, Fault.INFEASIBLE_WRENCH), (_zero_normal, Fault.REGRASP)],
                         ids=["parallel-normals", "zero-normal"])
def test_a_failed_regrasp_stays_a_fault_until_a_valid_geometry_arrives(make_core, wrench, paper_geometries,
                                                                     bad_geometry, flag):
    core = make_core(hold_ticks=3)
    core.update(healthy(wrench), NO_DEADLINE)
    bad = bad_geometry(paper_geometries)
    changed = {geometry.node for geometry in bad}
    outputs = [core.update(healthy(wrench, geometries=bad), NO_DEADLINE)]
    outputs += [core.update(healthy(wrench, geometries=bad), NO_DEADLINE) for _ in range(5)]   # again: no new regrasp
    assert all(out.faults & flag and out.iterations == 0 for out in outputs)
    assert outputs[-1].faults & Fault.SAFE_STATE and core.events["regrasps"] == 1
    assert all(not changed & set(out.setpoints) for out in outputs)     # never a setpoint for another geometry
    valid = [dataclasses.replace(paper_geometries[node], version=2) for node in changed]
    core.update(healthy(wrench, geometries=valid), NO_DEADLINE)
    back = core.update(healthy(wrench), NO_DEADLINE)
    assert back.faults == Fault(0) and sorted(back.setpoints) == NODES and core.hold == 0


# the safe states -----------------------------------------------------------------

#: A wrench frame with NaN in it: INFEASIBLE_WRENCH every tick it comes, with every finger still controlled.
BAD_WRENCH = np.full(6, np.nan)


def test_after_hold_ticks_the_safe_grip_squeezes_the_held_setpoints(make_core, wrench):
    core = make_core(hold_ticks=2, safe_state="grip", safe_squeeze_n=1.0)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    fault = healthy(wrench, wrench=BAD_WRENCH)
    holding = [core.update(fault, NO_DEADLINE) for _ in range(2)]
    assert fault_sequence(holding) == [Fault.INFEASIBLE_WRENCH] * 2
    assert all(np.array_equal(as_array(out), held) for out in holding)
    gripping = [core.update(fault, NO_DEADLINE) for _ in range(2)]
    assert fault_sequence(gripping) == [Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE] * 2
    squeezed = as_array(gripping[0])
    np.testing.assert_array_equal(as_array(gripping[1]), squeezed)
    assert np.all(squeezed[:, 0] > held[:, 0])                          # every finger presses harder
    assert np.mean(squeezed[:, 0] - held[:, 0]) == pytest.approx(1.0, abs=wire_resolution_n())
    np.testing.assert_array_equal(squeezed, quantize(core.grasp.squeezed(1.0), wire_resolution_n()))
    assert_balances(core.grasp, squeezed, wrench)                       # the squeeze is internal
    assert all(out.stop_nodes == [] and out.start_nodes == [] for out in holding + gripping)


def test_a_lost_finger_beyond_max_lost_gets_no_squeeze_that_its_share_would_miss(make_core, wrench):
    core = make_core(hold_ticks=1, safe_state="grip")
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    gripping = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(gripping) == [Fault.NODE_FAULT | Fault.SAFE_STATE] * 3
    assert all(np.array_equal(as_array(out), held) for out in gripping)    # held, not squeezed


def test_the_safe_grip_ends_when_the_fault_does(make_core, wrench):
    core = make_core(hold_ticks=1, safe_state="grip")
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    core.update(healthy(wrench, wrench=BAD_WRENCH), NO_DEADLINE)
    gripping = core.update(healthy(wrench, wrench=BAD_WRENCH), NO_DEADLINE)
    assert gripping.faults == Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE
    back = core.update(healthy(wrench), NO_DEADLINE)
    assert back.faults == Fault(0) and back.iterations == ITERATIONS and core.hold == 0
    assert np.all(as_array(back)[:, 0] < as_array(gripping)[:, 0])     # the squeeze is gone
    assert_balances(core.grasp, as_array(back), wrench)
    assert not np.array_equal(as_array(back), held)


def test_a_safe_grip_that_would_break_a_limit_keeps_the_held_setpoints(make_core, wrench):
    # the paper's start has normals up to 7.32 N: within 7.5 N, but 5 N of squeeze is not
    core = make_core(hold_ticks=0, safe_state="grip", safe_squeeze_n=5.0, max_normal_n=7.5)
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    rejected = core.events["setpoints_rejected"]
    out = core.update(healthy(wrench, wrench=BAD_WRENCH), NO_DEADLINE)
    assert out.faults == Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE
    np.testing.assert_array_equal(as_array(out), held)
    assert core.events["setpoints_rejected"] == rejected + 1


def _release_core(make_core, wrench):
    """A release core one tick before its safe state: stale_ticks 1, hold_ticks 2, data gone."""
    core = make_core(safe_state="release", stale_ticks=1, hold_ticks=2)
    core.update(healthy(wrench), NO_DEADLINE)                           # tick 1
    silent = [core.update(TickInputs(), NO_DEADLINE) for _ in range(3)]  # ticks 2, 3, 4
    assert fault_sequence(silent) == [Fault(0)] + [Fault.STALE_NODE | Fault.STALE_WRENCH] * 2
    assert all(sorted(out.setpoints) == NODES and not out.stop_nodes for out in silent)
    return core


def test_the_release_repeats_nmt_stop_to_each_finger_until_its_heartbeat_says_stopped(make_core, wrench):
    core = _release_core(make_core, wrench)
    released = [core.update(TickInputs(), NO_DEADLINE) for _ in range(2)]
    released.append(core.update(TickInputs(heartbeats={1: NodeState.STOPPED, 2: NodeState.STOPPED}), NO_DEADLINE))
    released.append(core.update(TickInputs(heartbeats={3: NodeState.STOPPED}), NO_DEADLINE))
    assert all(out.faults & Fault.SAFE_STATE and out.setpoints == {} for out in released)
    assert [out.stop_nodes for out in released] == [NODES, NODES, [3, 4], [4]]


def test_a_released_core_does_not_restart_the_nodes_it_stopped_while_the_fault_lasts(make_core, wrench):
    core = _release_core(make_core, wrench)
    core.update(TickInputs(), NO_DEADLINE)                              # released
    out = core.update(TickInputs(heartbeats={node: NodeState.PRE_OPERATIONAL for node in NODES}), NO_DEADLINE)
    assert out.start_nodes == [] and out.setpoints == {} and out.faults & Fault.SAFE_STATE


def test_after_a_release_returning_data_brings_the_setpoints_back(make_core, wrench):
    core = _release_core(make_core, wrench)
    assert core.update(TickInputs(), NO_DEADLINE).stop_nodes == NODES
    back = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(2)]  # they missed the stop: still answering
    assert fault_sequence(back) == [Fault(0)] * 2
    assert all(sorted(out.setpoints) == NODES and not out.stop_nodes for out in back)
    assert back[0].iterations == ITERATIONS and core.hold == 0 and not core.released
    assert_balances(core.grasp, as_array(back[-1]), wrench)
    # a second release stops the nodes again
    again = [core.update(TickInputs(), NO_DEADLINE) for _ in range(5)]
    assert [bool(out.stop_nodes) for out in again] == [False, False, False, True, True]


def test_after_a_release_the_stopped_fingers_are_started_again_when_the_fault_ends(make_core, wrench):
    core = _release_core(make_core, wrench)
    core.update(TickInputs(), NO_DEADLINE)                              # released: NMT stop to every finger
    stopped = core.update(TickInputs(heartbeats={node: NodeState.STOPPED for node in NODES}), NO_DEADLINE)
    assert stopped.stop_nodes == [] and stopped.faults & Fault.SAFE_STATE
    # the wrench is back; the stopped fingers are silent by our own doing, which is no fault
    recovered = core.update(TickInputs(wrench=wrench.copy()), NO_DEADLINE)
    assert recovered.start_nodes == NODES and not recovered.faults & Fault.SAFE_STATE and not core.released
    back = core.update(healthy(wrench), NO_DEADLINE)                    # they answer SYNC: operational again
    assert back.faults == Fault(0) and sorted(back.setpoints) == NODES
    assert all(state == NodeState.OPERATIONAL for state in core.node_states.values())


# BUS_ERROR and the release on the bus: TickLoop over BusPort on a scripted bus ----------

class AnsweringBus:
    """A stand-in finger bus: answers every SYNC before tick ``silent_from``
    with each finger's state and the wrench (counters: the SYNC's mod 16);
    ``refuse(tick, message)`` True makes that send raise can.CanError, and
    the first recv in tick ``failing_recv_tick`` raises it too. A recv with
    nothing queued lets its timeout pass on the fake clock."""

    def __init__(self, clock: FakeClock, wrench: np.ndarray):
        self.clock = clock
        self.wrench = [float(value) for value in wrench]
        self.silent_from = math.inf
        self.refuse = lambda tick, message: False
        self.failing_recv_tick = None
        self.sent: list = []
        self.tick = -1
        self._queue: deque = deque()

    def send(self, frame: can.Message, timeout=None) -> None:
        message = decode(frame.arbitration_id, frame.data)
        if isinstance(message, Sync):
            self.tick = message.count - 1  # tick k's SYNC counts k + 1 (CiA 301: 1..240)
        if self.refuse(self.tick, message):
            raise can.CanError("bus-off")
        self.sent.append((self.tick, message))
        if isinstance(message, Sync) and self.tick < self.silent_from:
            counter = message.count % 16
            answers = [ContactState(node, counter, 1.0, 0.0, 0.0) for node in NODES]
            answers += [WrenchForce(counter, *self.wrench[:3]), WrenchTorque(counter, *self.wrench[3:])]
            self._queue.extend(encode(answer) for answer in answers)

    def recv(self, timeout=None) -> can.Message | None:
        if self.tick == self.failing_recv_tick:
            self.failing_recv_tick = None
            raise can.CanError("receive error")
        if self._queue:
            frame_id, data = self._queue.popleft()
            return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
        self.clock.now += timeout or 0.0
        return None

    def of_kind(self, kind) -> list:
        return [(tick, message) for tick, message in self.sent if isinstance(message, kind)]


@pytest.fixture
def bus_loop(make_core, wrench, paper):
    """(loop, bus, port) of a TickLoop over a BusPort on an AnsweringBus; keyword arguments change the config."""
    def make(**changes):
        clock = FakeClock()
        core = make_core(clock=clock, **changes)
        bus = AnsweringBus(clock, paper.external_wrench)
        port = BusPort(bus, clock)
        return TickLoop(port, core, core.config, clock=clock, sleep=clock.sleep), bus, port
    return make


def _statuses(bus: AnsweringBus) -> list[Fault]:
    return [Fault(message.faults) for _, message in bus.of_kind(ControllerStatus)]


def test_a_refused_setpoint_send_is_a_bus_error_in_that_tick_s_status(bus_loop):
    loop, bus, port = bus_loop()
    bus.refuse = lambda tick, message: isinstance(message, ForceSetpoint) and message.node == 2 and tick == 1
    loop.run(3)
    assert _statuses(bus) == [Fault(0), Fault.BUS_ERROR, Fault(0)]
    assert port.bus_errors == 1
    assert Counter(message.node for _, message in bus.of_kind(ForceSetpoint)) == {1: 3, 2: 2, 3: 3, 4: 3}
    assert [record.faults for record in loop.records] == [0, 0, 0]     # the core saw no fault


def test_a_failed_receive_is_a_bus_error_in_that_tick_s_status(bus_loop):
    loop, bus, port = bus_loop()
    bus.failing_recv_tick = 1
    loop.run(3)
    assert _statuses(bus) == [Fault(0), Fault.BUS_ERROR, Fault(0)]
    assert port.bus_errors == 1 and len(bus.of_kind(ForceSetpoint)) == 12


def test_the_loop_sends_the_release_s_nmt_stop_once_and_then_no_setpoints(bus_loop):
    loop, bus, port = bus_loop(safe_state="release", stale_ticks=1, hold_ticks=2)
    bus.silent_from = 2                     # the fingers and the wrench source fall silent at tick 2
    loop.run(8)
    stale = Fault.STALE_NODE | Fault.STALE_WRENCH
    # tick 2 is 1 tick after the data: not stale; ticks 3, 4 hold; tick 5 is the third stale tick
    assert _statuses(bus) == [Fault(0)] * 3 + [stale] * 2 + [stale | Fault.SAFE_STATE] * 3
    stops = [(tick, message.command, message.node) for tick, message in bus.of_kind(Nmt)]
    # to each finger, every tick, until its heartbeat says STOPPED (this bus sends none)
    assert stops == [(tick, NmtCommand.STOP, node) for tick in (5, 6, 7) for node in NODES]
    assert sorted({tick for tick, _ in bus.of_kind(ForceSetpoint)}) == [0, 1, 2, 3, 4]


# found by mutation testing (docs/testing.md) ------------------------------------------
# start-up state: the staleness, hold and release bookkeeping count from tick 0

def test_a_wrench_that_never_comes_after_start_up_is_stale_after_stale_ticks(make_core):
    core = make_core(stale_ticks=3, hold_ticks=10)    # prepare_core's wrench counts as seen at tick 0
    outputs = [core.update(TickInputs(states=states()), NO_DEADLINE) for _ in range(5)]
    assert fault_sequence(outputs) == [Fault(0)] * 3 + [Fault.STALE_WRENCH] * 2


def test_a_fault_from_the_first_tick_reaches_the_safe_state_after_hold_ticks(make_core, wrench):
    core = make_core(hold_ticks=2, safe_state="grip")
    fault = healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)])
    outputs = [core.update(fault, NO_DEADLINE)] + [core.update(healthy(wrench), NO_DEADLINE) for _ in range(2)]
    assert fault_sequence(outputs) == [Fault.NODE_FAULT] * 2 + [Fault.NODE_FAULT | Fault.SAFE_STATE]


def test_a_node_booting_at_start_up_gets_nmt_start_on_the_first_tick(make_core, wrench):
    core = make_core()
    out = core.update(healthy(wrench, heartbeats={3: NodeState.PRE_OPERATIONAL}), NO_DEADLINE)
    assert out.start_nodes == [3] and out.faults == Fault.NODE_FAULT


def test_a_deadline_equal_to_the_clock_reading_runs_no_iteration(make_core, wrench):
    clock = FakeClock(step=0.0)
    core = make_core(clock=clock, max_iterations=5)
    out = core.update(healthy(wrench), clock.now)
    assert out.iterations == 0 and out.faults == Fault(0) and sorted(out.setpoints) == NODES


# several faults in one tick: every flag is reported, none replaces another

def test_a_non_finite_wrench_with_a_frame_error_and_an_emergency_reports_all_three(make_core, wrench):
    core = make_core(hold_ticks=10)
    broken = wrench.copy()
    broken[0] = math.nan
    out = core.update(healthy(broken, errors=Counter(bad_crc=1), emergencies=[Emergency(2, 0x1000, 1, 0)]),
                      NO_DEADLINE)
    assert out.faults == Fault.FRAME_ERROR | Fault.NODE_FAULT | Fault.INFEASIBLE_WRENCH


@pytest.mark.parametrize("bad_wrench", [UNBALANCEABLE, OVER_THE_LIMIT], ids=["unbalanceable", "rejected-setpoint"])
def test_an_infeasible_wrench_with_a_frame_error_and_a_stale_finger_reports_all_three(make_core, wrench, bad_wrench):
    """Retarget refuses the unbalanceable wrench; the one over the limit gives setpoints that fail their check."""
    core = make_core(stale_ticks=1, hold_ticks=10)
    core.update(healthy(wrench), NO_DEADLINE)
    core.update(healthy(wrench, states=states([1, 2, 4])), NO_DEADLINE)
    out = core.update(healthy(bad_wrench, states=states([1, 2, 4]), errors=Counter(bad_crc=1)), NO_DEADLINE)
    assert out.faults == Fault.FRAME_ERROR | Fault.STALE_NODE | Fault.INFEASIBLE_WRENCH


def test_a_node_fault_during_a_pending_regrasp_is_reported_and_leads_to_the_safe_state(make_core, wrench,
                                                                                       paper_geometries):
    regrasps = LoggedRegrasps()
    regrasps.finished = False
    core = make_core(executor=regrasps, hold_ticks=1, safe_state="grip")
    held = as_array(core.update(healthy(wrench), NO_DEADLINE))
    fault = {"errors": Counter(bad_crc=1), "emergencies": [Emergency(2, 0x1000, 1, 0)]}
    outputs = [core.update(healthy(wrench, geometries=[_moved(paper_geometries[2])], **fault), NO_DEADLINE),
               core.update(healthy(wrench), NO_DEADLINE)]
    pending = Fault.NODE_FAULT | Fault.REGRASP
    assert fault_sequence(outputs) == [Fault.FRAME_ERROR | pending, pending | Fault.SAFE_STATE]
    for out in outputs:     # finger 2 is lost and regrasping: no setpoint, and no squeeze of the others
        assert sorted(out.setpoints) == [1, 3, 4]
        np.testing.assert_array_equal(np.array([out.setpoints[n] for n in (1, 3, 4)]), held[[0, 2, 3]])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")      # numpy on a zero-length normal
def test_a_failed_regrasp_with_a_frame_error_and_an_emergency_reports_all_three(make_core, wrench,
                                                                                paper_geometries):
    core = make_core(hold_ticks=10)
    out = core.update(healthy(wrench, geometries=_zero_normal(paper_geometries), errors=Counter(bad_crc=1),
                              emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    assert out.faults == Fault.FRAME_ERROR | Fault.NODE_FAULT | Fault.REGRASP


# the counters the report shows

def test_every_emergency_is_counted(make_core, wrench):
    core = make_core(hold_ticks=10)
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0), Emergency(3, 0x1000, 1, 0)]), NO_DEADLINE)
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    assert core.events["emergencies"] == 3


def test_every_restart_of_an_operational_node_is_counted(make_core, wrench):
    core = make_core(hold_ticks=10)
    for _ in range(2):
        core.update(healthy(wrench, heartbeats={3: NodeState.PRE_OPERATIONAL}), NO_DEADLINE)
        core.update(healthy(wrench, heartbeats={3: NodeState.OPERATIONAL}), NO_DEADLINE)
    assert core.events["node_restarts"] == 2


@pytest.mark.filterwarnings("ignore::RuntimeWarning")      # numpy on a zero-length normal
def test_every_regrasp_and_every_failed_regrasp_is_counted(make_core, wrench, paper_geometries):
    core = make_core(hold_ticks=10)
    for version in (1, 2):
        core.update(healthy(wrench, geometries=[_moved(paper_geometries[2], version=version)]), NO_DEADLINE)
    for version in (3, 4):
        zero_normal = dataclasses.replace(_zero_normal(paper_geometries)[0], version=version)
        core.update(healthy(wrench, geometries=[zero_normal]), NO_DEADLINE)
    assert core.events["regrasps"] == 4 and core.events["regrasps_failed"] == 2
    assert list(core.regrasp_ticks) == [0, 0, 0, 0]


def test_slip_reports_count_every_state_with_the_slip_bit(make_core, wrench):
    core = make_core()
    assert core.slip_reports == 0
    slipping = states() | {node: ContactState(node, 0, 1.0, 0.0, 0.0, slip=True) for node in (2, 4)}
    core.update(healthy(wrench, states=slipping), NO_DEADLINE)
    core.update(healthy(wrench, states={}, late_states=slipping), NO_DEADLINE)
    core.update(healthy(wrench), NO_DEADLINE)
    assert core.slip_reports == 4


def test_the_iterations_histogram_counts_ticks_by_iterations_run(make_core, wrench):
    core = make_core(hold_ticks=10)
    for _ in range(3):
        core.update(healthy(wrench), NO_DEADLINE)
    core.update(healthy(wrench, emergencies=[Emergency(2, 0x1000, 1, 0)]), NO_DEADLINE)
    assert core.iterations_histogram == Counter({ITERATIONS: 3, 0: 1})


# fixed-point arithmetic: the wrench's wire integers reach the grasp, a regrasp keeps the configuration

def _wire(wrench) -> tuple[int, ...]:
    """The wire integers of a wrench, as decode sets them."""
    force = decode(*encode(WrenchForce(1, *(float(value) for value in wrench[:3]))))
    torque = decode(*encode(WrenchTorque(1, *(float(value) for value in wrench[3:]))))
    return force.wire + torque.wire


@pytest.mark.parametrize("where", ["wrench", "late_wrench"])
def test_a_fixed_point_core_retargets_a_new_wrench_with_its_wire_integers(make_core, wrench, where):
    core = make_core(arith="fixed", q_format="Q6.26")
    newer = wrench + [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    fields = {"wrench": newer, "wrench_wire": _wire(newer)} if where == "wrench" else \
        {"wrench": None, "late_wrench": newer, "late_wrench_wire": _wire(newer)}
    out = core.update(healthy(wrench, **fields), NO_DEADLINE)
    assert out.faults == Fault(0) and out.iterations == ITERATIONS
    np.testing.assert_array_equal(core.grasp.wrench, newer)
    assert core.grasp.wrench_wire == _wire(newer)
    assert_balances(core.grasp, as_array(out), newer, roundings=4)


def test_a_repeated_wrench_leaves_the_fixed_point_iterate_alone(make_core, wrench):
    """The same wrench every tick (as the bus delivers it) steps exactly as one seen only once."""
    repeated = make_core(arith="fixed", q_format="Q6.26", stale_ticks=100)
    once = make_core(arith="fixed", q_format="Q6.26", stale_ticks=100)
    wire = _wire(wrench)
    for tick in range(6):
        a = repeated.update(healthy(wrench, wrench_wire=wire), NO_DEADLINE)
        b = once.update(healthy(wrench, wrench_wire=wire) if tick == 0 else healthy(wrench, wrench=None),
                        NO_DEADLINE)
        np.testing.assert_array_equal(repeated.grasp.state.words, once.grasp.state.words)
        np.testing.assert_array_equal(as_array(a), as_array(b))


def test_a_fixed_point_regrasp_keeps_the_arithmetic_the_q_format_and_the_wire_wrench(make_core, wrench,
                                                                                   paper_geometries):
    # "auto" picks the format from the force limits, mu, wi and the margin: with a small wi, 12 N gives
    # Q7.25 where 25 N would give Q9.23
    core = make_core(arith="fixed", q_format="auto", wi=0.002, max_normal_n=12.0, max_tangential_n=12.0)
    chosen = core.grasp.state.q_format
    newer = wrench + [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    core.update(healthy(newer, wrench_wire=_wire(newer)), NO_DEADLINE)
    core.update(healthy(newer, wrench_wire=_wire(newer), geometries=[_moved(paper_geometries[2])]), NO_DEADLINE)
    outputs = [core.update(healthy(newer, wrench_wire=_wire(newer)), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(outputs) == [Fault(0)] * 3 and core.grasp.versions[2] == 1
    assert core.events["regrasps_failed"] == 0
    assert core.grasp.state.q_format == chosen == "Q7.25"
    assert core.grasp.wrench_wire == _wire(newer)
    np.testing.assert_array_equal(core.grasp.state.recursion.wrench,
                                  core.grasp.state.wrench_words.to_words(_wire(newer)))
    for out in outputs:
        assert_balances(core.grasp, as_array(out), newer, roundings=4)


def test_a_float_regrasp_keeps_the_configured_weights_and_projector(make_core, wrench, paper_geometries):
    core = make_core(wp=2.0, wi=0.3, projector="literal")
    core.update(healthy(wrench), NO_DEADLINE)
    moved = dict(paper_geometries) | {2: _moved(paper_geometries[2])}
    core.update(healthy(wrench, geometries=[moved[2]]), NO_DEADLINE)
    outputs = [core.update(healthy(wrench), NO_DEADLINE) for _ in range(3)]
    assert fault_sequence(outputs) == [Fault(0)] * 3 and core.grasp.versions[2] == 1
    plan = core.grasp.plan
    np.testing.assert_array_equal(plan.problem.wp, 2.0 * np.tile(np.eye(3), (4, 1, 1)))
    np.testing.assert_array_equal(plan.problem.wi, 0.3 * np.tile(np.eye(3), (4, 1, 1)))
    assert plan.recursion.form == "literal" and outputs[0].cost > outputs[1].cost > outputs[2].cost


@pytest.mark.parametrize("state", [NodeState.BOOT, NodeState.PRE_OPERATIONAL])
def test_a_rebooted_wrench_source_gets_nmt_start_even_in_a_release(make_core, wrench, state):
    from hand_protocol import WRENCH_NODE

    core = make_core()
    out = core.update(healthy(wrench, heartbeats={WRENCH_NODE: state}), NO_DEADLINE)
    assert out.start_nodes == [WRENCH_NODE] and core.events["wrench_source_restarts"] == 1
    released = _release_core(make_core, wrench)
    released.update(TickInputs(), NO_DEADLINE)
    out = released.update(TickInputs(heartbeats={WRENCH_NODE: state}), NO_DEADLINE)
    assert out.start_nodes == [WRENCH_NODE] and out.stop_nodes == NODES   # the release stops fingers only
