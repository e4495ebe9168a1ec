# The controller over a virtual bus against the simulated finger bus, checked by an outside observer.
import itertools
import json
import math

from dataclasses import replace

import can
import numpy as np
import pytest

from controller.buslog import BusLog
from controller.config import ControllerConfig
from controller.safety import Fault
from controller.session import run, start
from firmware_sim import FingerBusSimulator, scenario_from_dict
from firmware_sim.object_view import STARTUP_TIME_CONSTANTS
from firmware_sim.scenario import DEFAULT_SCENARIO
from hand_protocol import decode

_channels = itertools.count()
MARGIN = 0.01


def _scenario(**changes):
    data = json.loads(DEFAULT_SCENARIO.read_text())
    data.update(changes)
    return scenario_from_dict(data, base=DEFAULT_SCENARIO.parent, name="test")


#: Start-up waits of the in-process runs (s): bounds of a failure, never a wait when the finger bus answers.
STARTUP_WAIT_S = 1.0


def run_hand(ticks, config=None, *, third_peer=None, controller_bus_as=None, log_paths=(), keys=None,
             controller_keys=None, progress=None, tick_events=None, **scenario_changes):
    """Simulator, observer and controller on one virtual channel (CAN FD
    when the config's profile is); returns (report, session, simulator
    summary, observed frames). ``third_peer``: called with the channel name
    once the controller has started, it returns the function that stops it
    after the run; ``controller_bus_as``: wraps the controller's bus (a
    failing adapter, say); ``log_paths``: the controller logs every frame
    there; ``keys``: both sides' keys, for a config with auth
    (``controller_keys``: the controller's, when they differ); ``progress``:
    called with the simulator and each tick's record once the tick's frames
    left (an event timed in ticks run, not in seconds); ``tick_events``:
    scenario events (without ``at``) by the tick run (from 0) after which
    the simulator plays them, so a start-up slowed by a loaded machine
    cannot move them before the run or out of it."""
    # the start-up waits bound a failure only (an answer ends them): at least STARTUP_WAIT_S here, as the
    # system tests' 1 s, since the simulator's thread can miss 0.1 s on a loaded machine
    config = config or ControllerConfig()
    config = replace(config, wrench_timeout_s=max(config.wrench_timeout_s, STARTUP_WAIT_S),
                     geometry_timeout_s=max(config.geometry_timeout_s, STARTUP_WAIT_S))
    if tick_events:
        progress = _playing(tick_events, progress)
    channel = f"controller-test-{next(_channels)}"
    protocol = can.CanProtocol.CAN_FD if config.fd else can.CanProtocol.CAN_20
    buses = [can.Bus(interface="virtual", channel=channel, protocol=protocol) for _ in range(3)]
    if controller_bus_as is not None:
        buses[2] = controller_bus_as(buses[2])
    sim_bus, observer_bus, controller_bus = buses  # the observer's queue keeps every frame until read, in order
    simulator = FingerBusSimulator(sim_bus, _scenario(**scenario_changes), fd=config.fd, keys=keys).start()
    stop_peer = lambda: None  # noqa: E731
    log = BusLog(log_paths, "vcan0") if log_paths else None
    try:
        session = start(controller_bus, config, log=log, keys=keys if controller_keys is None else controller_keys)
        if third_peer is not None:
            stop_peer = third_peer(channel)
        report = run(session, ticks, progress=None if progress is None else lambda record: progress(simulator, record))
    finally:
        if log is not None:
            log.close()
        stop_peer()
        simulator.shutdown()
        frames = list(iter(lambda: observer_bus.recv(0.0), None))  # all of them: no listener thread to lag behind
        for bus in buses:
            bus.shutdown()
    summary = simulator.summary()
    # the object's residual (N, N m) at each SYNC answered, start-up's first, and when (s from its start)
    summary["residuals"] = [residual for _, residual in simulator.residuals]
    summary["residual_times_s"] = [at for at, _ in simulator.residuals]
    return report, session, summary, frames


def _playing(tick_events, progress):
    """A run_hand progress that has the simulator play ``tick_events`` (tick -> event dicts) after
    that tick, on its own thread, then calls ``progress``."""
    parsed = {tick: _scenario(events=[{"at": 0.0} | event for event in events]).events
              for tick, events in tick_events.items()}
    ticks_run = []

    def after_tick(simulator, record):
        for event in parsed.get(len(ticks_run), ()):
            simulator._at(simulator.clock(), lambda event=event: simulator._apply_event(event))
        ticks_run.append(record.tick)
        if progress is not None:
            progress(simulator, record)
    return after_tick


STATUS_ID = 0x490


def statuses_of(frames):
    """The controller's status frames seen, one per tick run, in order."""
    return [decode(frame.arbitration_id, frame.data) for frame in frames if frame.arbitration_id == STATUS_ID]


def switch_ticks(statuses) -> list[int]:
    """The ticks (run, from 0) whose status names other lost fingers than the tick before."""
    return [index for index in range(1, len(statuses))
            if statuses[index].lost_fingers != statuses[index - 1].lost_fingers]


def settle_ticks(config, time_constant_s=0.005) -> int:
    """Ticks the object may take to settle after the setpoints jump: STARTUP_TIME_CONSTANTS of the
    actuators' first-order lag (the scenario's time_constant_s) at the tick rate, and the tick whose
    SYNC sees the jump."""
    return math.ceil(STARTUP_TIME_CONSTANTS * time_constant_s * config.tick_hz) + 1


def residuals_between_switches(summary, statuses, config, start_tick=0):
    """The object's residual (N, N m; the simulator's, at each SYNC) at every tick run from
    ``start_tick`` but those within settle_ticks after a switch of the lost fingers: a loaded machine
    can delay a finger past stale_ticks, and the load it then moves takes the actuators' lag to settle.
    SYNC 0 is start-up's, SYNC k + 1 that of tick k."""
    switches = switch_ticks(statuses)
    window = settle_ticks(config)
    return [residual for tick, residual in enumerate(summary["residuals"][1:]) if tick >= start_tick
            and not any(0 <= tick - switch < window for switch in switches)]


def observed_setpoints(frames):
    """(index, node, (3,) force) of every setpoint frame seen, in order."""
    out = []
    for index, frame in enumerate(frames):
        if 0x201 <= frame.arbitration_id <= 0x208:
            message = decode(frame.arbitration_id, frame.data)
            out.append((index, message.node, np.array([message.normal, message.tangent1, message.tangent2])))
    return out


def assert_all_setpoints_valid(frames, mu=0.4, limit=25.0):
    setpoints = observed_setpoints(frames)
    assert setpoints
    for _, node, force in setpoints:
        assert np.all(np.isfinite(force))
        assert mu * force[0] - np.hypot(force[1], force[2]) >= MARGIN - 1e-9, (node, force)
        assert force[0] <= limit and np.all(np.abs(force[1:]) <= limit)
    return setpoints


def test_from_the_papers_start_the_setpoints_reach_the_papers_optimum(paper, paper_data):
    config = ControllerConfig(max_iterations=2, initial_forces=tuple(paper.initial_forces))
    report, session, summary, frames = run_hand(150, config)
    setpoints = assert_all_setpoints_valid(frames)
    last = {node: force for _, node, force in setpoints}
    sent = np.concatenate([last[node] for node in (1, 2, 3, 4)])
    assert np.max(np.abs(sent - paper_data["expected"]["phi_optimum"])) <= paper_data["expected"]["abs_tolerance"] + 5e-4
    # within the paper's tolerance before rounding to the wire's 1 mN
    assert np.max(np.abs(session.core.grasp.setpoints().ravel() - paper_data["expected"]["phi_optimum"])) \
        <= paper_data["expected"]["abs_tolerance"]
    first = np.concatenate([force for _, _, force in setpoints[:4]])
    assert np.max(np.abs(first - paper.initial_forces)) < 2.0  # it started near the paper's start point
    assert report["setpoints"]["min_cone_margin"] >= MARGIN
    assert report["final_cost_gap"] < 1e-6
    assert summary["setpoints_accepted"] == report["setpoints"]["count"]


def test_wrench_steps_and_ramps_are_tracked_with_valid_setpoints():
    wrench = [{"at": 0.0, "kind": "constant", "value": [-1.0, -1.0, 1.0, 0.0, -0.5, -0.5]},
              {"at": 0.3, "kind": "step", "value": [-1.0, -1.0, 3.0, 0.0, -0.5, -0.5]},
              {"at": 0.6, "kind": "ramp", "to": [1.0, -2.0, -2.0, 0.05, 0.2, -0.5], "duration": 0.4}]
    report, session, summary, frames = run_hand(300, wrench=wrench)
    assert_all_setpoints_valid(frames)
    assert report["faults"]["ticks_with"].get("INFEASIBLE_WRENCH", 0) == 0
    # the setpoints of each tick balance the wrench that tick's controller saw: residual is rounding only
    assert report["setpoints"]["max_residual"] < 5e-3
    assert summary["last_residual"] < 0.05


def test_regrasp_completes_within_a_bounded_number_of_ticks():
    contact = {"position": [0.12, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
               "tangent2": [0.0, 0.0, -1.0], "mu": 0.4}
    report, session, summary, frames = run_hand(200, events=[{"at": 0.3, "kind": "contact_change", "finger": 2,
                                                               "contact": contact}])
    assert_all_setpoints_valid(frames, mu=0.4)
    assert len(report["regrasp_ticks"]) == 1 and 0 <= report["regrasp_ticks"][0] <= 50
    assert session.core.grasp.versions[2] == 1
    assert session.core.grasp.grasp_matrix[5, 3] == pytest.approx(0.12 * 1.0)  # the new position


def test_dropout_is_a_stale_node_and_operation_resumes():
    config = ControllerConfig(hold_ticks=10, max_lost=0)  # a lost finger is a fault (test_lost_fingers: not so)
    report, session, summary, frames = run_hand(250, config, events=[{"at": 0.3, "kind": "dropout", "finger": 3,
                                                                      "duration": 0.2}])
    assert_all_setpoints_valid(frames)
    records = session.loop.records
    stale = "".join("S" if record.faults & Fault.STALE_NODE else "." for record in records)
    # the longest stale stretch in schedule time (skipped cycles on a loaded machine shorten it in ticks)
    first = stale.index(max(stale.split("."), key=len))
    last = first + len(max(stale.split("."), key=len)) - 1
    stretch_s = records[last].due - records[first].due + session.config.period_s
    assert 0.14 <= stretch_s <= 0.26                     # 0.2 s of dropout, less the 3 stale ticks (12 ms)
    # the first 10 stale ticks hold the last setpoint, every later one is the safe grip, and only those
    # (counted in ticks run, so a loaded machine that skips cycles shortens the safe stretch, never the hold)
    safe = "".join("F" if record.faults & Fault.SAFE_STATE else "." for record in records)
    expected = "." * (first + config.hold_ticks) + "F" * (last + 1 - first - config.hold_ticks)
    assert safe == expected.ljust(len(records), ".")
    assert report["faults"]["ticks_with"]["SAFE_STATE"] == safe.count("F") >= 1
    assert stale.endswith("." * 20) and session.core.hold == 0  # and back to normal


@pytest.mark.parametrize("fault,counter", [("bad_crc", "bad_crc"), ("corrupt", "bad_crc"), ("wrong_dlc", "bad_dlc"),
                                           ("duplicate", "duplicate"), ("unknown_id", "unknown")])
def test_each_injected_fault_is_detected_and_counted(fault, counter):
    report, session, summary, frames = run_hand(150, faults={fault: 0.05, "frames": ["state", "wrench"]})
    injected = summary["faults_injected"][fault]
    assert injected > 0
    assert report["frames"][counter] == injected
    assert_all_setpoints_valid(frames)


def test_noise_bursts_and_drops_are_counted():
    report, session, summary, frames = run_hand(150, faults={"noise_burst": 0.02, "burst_length": 3, "drop": 0.05})
    injected = summary["faults_injected"]
    assert report["frames"]["unknown"] == 3 * injected["noise_burst"] > 0
    assert report["frames"]["missing"] >= injected["drop"] > 0
    assert_all_setpoints_valid(frames)


def test_an_infeasible_wrench_is_a_fault_not_a_guess():
    # a pull along +y far beyond what friction allows without squeezing past the 25 N limit
    wrench = [{"at": 0.2, "kind": "step", "value": [30.0, -1.0, 30.0, 0.0, 0.0, 0.0]}]
    report, session, summary, frames = run_hand(120, ControllerConfig(hold_ticks=10), wrench=wrench)
    assert_all_setpoints_valid(frames)
    assert report["faults"]["ticks_with"]["INFEASIBLE_WRENCH"] > 0
    assert report["faults"]["ticks_with"]["SAFE_STATE"] > 0


ALL_FAULTS = {"drop": 0.01, "delay": 0.01, "delay_s": 0.003, "duplicate": 0.01, "corrupt": 0.01, "bad_crc": 0.01,
              "wrong_dlc": 0.01, "unknown_id": 0.01, "noise_burst": 0.005, "burst_length": 4,
              "frames": ["state", "wrench", "heartbeat", "geometry"]}


def test_soak_20000_ticks_with_every_fault(paper):
    config = ControllerConfig(tick_hz=500.0, max_iterations=1, bitrate=2_000_000, hold_ticks=25)
    wrench = [{"at": 2.0 * k, "kind": "sine", "amplitude": [0.5, 0.0, 0.5, 0.0, 0.05, 0.0], "frequency_hz": 1.0,
               "duration": 1.0} for k in range(25)]
    report, session, summary, frames = run_hand(20_000, config, faults=ALL_FAULTS, wrench=wrench,
                                                events=[{"at": 10.0, "kind": "dropout", "finger": 2, "duration": 0.1},
                                                        {"at": 20.0, "kind": "reboot", "finger": 4}])
    assert report["ticks"] == 20_000
    setpoints = assert_all_setpoints_valid(frames)
    injected, counted = summary["faults_injected"], report["frames"]
    assert all(injected[kind] > 0 for kind in ("drop", "duplicate", "corrupt", "bad_crc", "wrong_dlc", "unknown_id"))
    # both sides agree: what was sent to the fingers, and the faults the controller saw
    assert summary["frames_received"]["ForceSetpoint"] == len(setpoints) == report["setpoints"]["count"]
    expected = summary["faults_expected_detections"]
    # equal but for the frames still in flight when the run ends: a frame or two, or one noise burst
    # (burst_length unknown ids at once; the geometry poll's answers can be that late on a loaded
    # machine), or, once in 256 double hits, a bit flip that a CRC change undoes; and the frames a
    # stalled tick found beyond its drain budget, dropped unread (any kind)
    in_flight = 2 + ALL_FAULTS["burst_length"] + counted["flood_dropped"]
    for mine, theirs in (("bad_crc", "CrcError"), ("bad_dlc", "LengthError"), ("unknown", "UnknownFrameError"),
                         ("duplicate", "repeat")):
        assert abs(counted[mine] - expected[theirs]) <= in_flight, (mine, counted[mine], expected[theirs])
    assert report["faults"]["events"].get("node_restarts", 0) >= 1
    assert summary["internal_errors"] == 0 and summary["rx_errors"].get("CrcError", 0) == 0


def test_the_release_stops_every_finger_and_recovers_when_the_dropout_ends():
    """max_lost 0, release: a 0.2 s dropout of finger 3 leads to the safe state; NMT stop goes to each
    finger until its heartbeat confirms it (finger 3 misses the first ones), and once finger 3 is back
    and every finger stopped, they are started again and the run ends in normal operation."""
    from hand_protocol import ControllerStatus, Nmt, NmtCommand

    config = ControllerConfig(tick_hz=100.0, hold_ticks=5, safe_state="release", max_lost=0)
    report, session, summary, frames = run_hand(150, config, events=[{"at": 0.5, "kind": "dropout", "finger": 3,
                                                                      "duration": 0.2}])
    assert_all_setpoints_valid(frames)
    messages = [decode(frame.arbitration_id, frame.data) for frame in frames if frame.arbitration_id in (0x000, 0x490)]
    stops = {message.node for message in messages if isinstance(message, Nmt) and message.command == NmtCommand.STOP}
    starts = [message.node for message in messages if isinstance(message, Nmt) and message.command == NmtCommand.START]
    assert stops == {1, 2, 3, 4} and set(starts) >= {1, 2, 4}   # 3 was silent for its stops: it never stopped
    statuses = [message for message in messages if isinstance(message, ControllerStatus)]
    assert any(status.faults & Fault.SAFE_STATE for status in statuses)
    assert all(status.faults == 0 for status in statuses[-20:])           # recovered
    assert summary["node_states"] == {1: "OPERATIONAL", 2: "OPERATIONAL", 3: "OPERATIONAL", 4: "OPERATIONAL"}
