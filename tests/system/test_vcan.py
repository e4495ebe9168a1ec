# Controller and firmware_sim as processes on ipcbus or SocketCAN vcan0, recorded by an observer and can.logger.
"""Correctness on a bus between processes, not timing.

Each test runs on the ``bus`` fixture (tests/system/conftest.py): ipcbus at
full rate, and vcan0 where there is one (candump its outside observer; on
ipcbus ``can.logger``). Each run starts its processes in order and waits
for each to be listening (on the bus) or answering (the simulator's
heartbeat) rather than sleeping a fixed time; rates and windows come from
:data:`TIMING`, scaled by the speed scripts/vcan-vm measured. The checks
hold at any speed: every frame decodes, every setpoint is valid, the
controller's report, the simulator's summary and the observer count the
same frames and the same faulty ticks, and the fault run's bad frames are
all counted.
"""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.grasp_model import contact_of
from controller.optim.grasp import build_grasp_matrix
from controller.safety import Fault, setpoint_problems
from hand_protocol import (CONTROLLER_NODE, AllSetpoints, ContactState, ControllerStatus, CounterError, DecodeError,
                           Decoder, Emergency, ForceSetpoint, GeometryAssembler, GeometryPage, Heartbeat, NodeState,
                           Sync, Wrench, WrenchForce, WrenchTorque, dbc_path)
from tests.conftest import REPOSITORY
from tests.system.conftest import DRAINED_ID, TIMING, buses, read_log

CONTROLLER_IDS = {0x000, 0x080, 0x200, 0x290, 0x490, 0x710} | set(range(0x201, 0x209))
#: The CAN FD bus profile's options, python-can's own, for every process on the bus.
FD = ["--fd", "--data-bitrate", "5000000"]
FINGERS = 4
LIMITS = ControllerConfig()  # the cone margin and force limits the run uses (the defaults)
#: Rounds of three bad frames the fault run's third process sends, one round per controller tick.
ROUNDS = 20
#: The EMCY code of the limp fingers' faults (CiA 301: generic error).
LIMP_CODE = 0x1000
#: The simulator's kinds of frame (its summary's "frames_sent" keys) by decoded message class.
SIMULATOR_KINDS = {ContactState: "state", WrenchForce: "wrench", WrenchTorque: "wrench", Wrench: "wrench",
                   Heartbeat: "heartbeat",
                   GeometryPage: "geometry", Emergency: "emergency"}
#: After the controller's run, the last answers settle before the simulator stops (s); whatever is
#: still in flight then is at most one tick's frames, which the count comparisons allow.
SETTLE_S = 1.0
#: The numpy reference kernels: these tests check the bus, not speed, and numba's cache, keyed by the
#: CPU, does not carry over into the VM, where a cold compile takes minutes.
KERNEL = ["--kernel", "numpy"]


def _start(arguments, log=None):
    return subprocess.Popen([sys.executable, *arguments], cwd=REPOSITORY, stdout=log or subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(process):
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
    process.wait(timeout=TIMING.stop_s)


def _answering(watcher: can.BusABC, process, what: str) -> None:
    """Wait until ``watcher`` sees a heartbeat from a finger or the wrench source."""
    decoder, deadline = Decoder(), time.monotonic() + TIMING.ready_s
    while time.monotonic() < deadline:
        assert process.poll() is None, f"{what} exited with {process.returncode} before its first heartbeat"
        frame = watcher.recv(0.5)
        if frame is None:
            continue
        try:
            message = decoder.decode(frame.arbitration_id, frame.data)
        except DecodeError:
            continue
        if isinstance(message, Heartbeat) and message.node != CONTROLLER_NODE:
            return
    pytest.fail(f"{what}: no heartbeat on the bus within {TIMING.ready_s:g} s")


def scenario_file(out_dir, scenario=None):
    """``scenario`` (a JSON file; None: the paper's grasp) with the fingers'
    watchdog timeouts scaled to this machine, written to ``out_dir``: the
    default heartbeat timeout (three of the controller's 100 ms heartbeats)
    is for a native tick loop, not for one TIMING.slowdown times slower."""
    data = json.loads(Path(scenario).read_text()) if scenario else {
        "grasp": str(REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json")}
    data.setdefault("watchdog", {"heartbeat_timeout_s": TIMING.scaled(0.5), "hold_s": TIMING.scaled(0.5)})
    path = out_dir / "scenario-scaled.json"
    path.write_text(json.dumps(data))
    return path


def run_on_bus(bus, out_dir, scenario=None, inject=False, fd=False, key_file=None, attacks=None):
    """On ``bus`` (a SystemBus): observers, then the finger bus, then (with ``inject``) the third
    process, each waited for, then the controller for ``TIMING.ticks`` ticks
    (``fd``: all in the CAN FD bus profile; ``key_file``: with --auth under
    its keys; ``attacks``: a scenario file whose attacks ``firmware_sim
    attack`` plays as the third process, its summary in attack.json);
    returns the report, the observer's frames, the logger's log, the simulator's summary."""
    profile = FD if fd else []
    secured = ["--auth", "--key-file", str(key_file)] if key_file else []
    scenario = scenario_file(out_dir, scenario)
    candump_log = out_dir / "candump.log"
    logger_log = out_dir / "can_logger.log"
    started = []
    try:
        candump = bus.observer(candump_log)
        started.append(candump)
        before = bus.listeners()
        logger = _start(["-m", "can.logger", *bus.options, *profile, "-f", str(logger_log)],
                        (out_dir / "can_logger.txt").open("w"))
        started.append(logger)
        bus.listening(logger, before, "can.logger")
        with bus.open(fd=fd) as watcher:
            simulator = _start(["-m", "firmware_sim", "run", *bus.options, *profile, *secured,
                                "--summary", str(out_dir / "sim.json"), "--scenario", str(scenario)],
                               (out_dir / "sim.txt").open("w"))
            started.append(simulator)
            _answering(watcher, simulator, "firmware_sim")
        injector = None
        if inject:
            before = bus.listeners()
            injector = subprocess.Popen([sys.executable, "-c", INJECTOR, str(ROUNDS), str(TIMING.process_s),
                                         "fd" if fd else "classic", bus.interface, bus.channel],
                                        cwd=REPOSITORY, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        start_new_session=True)
            started.append(injector)
            bus.listening(injector, before, "the injector")
        attacker = None
        if attacks is not None:
            before = bus.listeners()
            attacker = _start(["-m", "firmware_sim", "attack", *bus.options, *profile, "--scenario", str(attacks),
                               "--summary", str(out_dir / "attack.json")], (out_dir / "attack.txt").open("w"))
            started.append(attacker)
            bus.listening(attacker, before, "the attacker")
        controller = subprocess.run([sys.executable, "-m", "controller", "run", *bus.options, *profile, *secured,
                                     *KERNEL,
                                     "--tick-hz", str(TIMING.tick_hz), "--duration", repr(TIMING.duration_s),
                                     "--report", str(out_dir / "report.json"), "--fingers", str(FINGERS),
                                     "--geometry-timeout", repr(TIMING.geometry_timeout_s),
                                     "--wrench-timeout", repr(TIMING.wrench_timeout_s)],
                                    cwd=REPOSITORY, capture_output=True, text=True, timeout=TIMING.process_s)
        (out_dir / "controller.txt").write_text(controller.stdout + controller.stderr)
        assert controller.returncode == 0, controller.stdout + controller.stderr
        if injector is not None:
            injected = injector.communicate(timeout=TIMING.process_s)[0]
            assert injector.returncode == 0, injected
        if attacker is not None:
            _stop(attacker)
            assert attacker.returncode == 0, (out_dir / "attack.txt").read_text()
        time.sleep(SETTLE_S)
        _stop(simulator)
        bus.drained()
        _stop(logger)
        candump.send_signal(signal.SIGINT)
        candump.wait(timeout=TIMING.stop_s)
    finally:
        for process in started:  # after a failure: none of this test's processes outlives it
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    report = json.loads((out_dir / "report.json").read_text())
    summary = json.loads((out_dir / "sim.json").read_text())
    frames = read_log(candump_log)
    return report, frames, logger_log, summary


def _check_log(report, frames, logger_log, summary):
    """Everything the observer saw, checked against physics, the report and the
    simulator's summary; returns the count of frames that did not decode."""
    decoder, assembler = Decoder(), GeometryAssembler()
    geometries, wrench, force, setpoints, errors, sent_this_tick = {}, None, None, {}, 0, set()
    worst_residual, smallest_margin, checked_ticks = 0.0, np.inf, 0
    sent_by_controller, controller_kinds, simulator_kinds, flagged = 0, Counter(), Counter(), Counter()
    syncs, answered = 0, {}  # SYNCs seen; frame id -> the SYNC its state or wrench frame last answered
    setpoints_sent = 0  # one per finger, in a frame of its own or (CAN FD) in SETPOINT_ALL
    for frame in frames:
        try:
            message = decoder.decode(frame.arbitration_id, frame.data)
        except CounterError as error:
            # a state or wrench frame carries its SYNC's counter: after a silence it skips (its data is
            # fresh), and after 16k SYNCs of silence it looks like a repeat while it answers a new SYNC
            answer = isinstance(error.message, (ContactState, WrenchForce, WrenchTorque, Wrench))
            if error.kind == "repeat" and not (answer and answered.get(frame.arbitration_id) != syncs):
                errors += 1
                continue
            message = error.message
        except DecodeError:
            errors += 1
            continue
        if isinstance(message, Heartbeat) and message.state == NodeState.BOOT:
            decoder.reset_node(message.node)  # a booted node's counters start again, as the controller's port knows
        if isinstance(message, (ContactState, WrenchForce, WrenchTorque, Wrench)):
            answered[frame.arbitration_id] = syncs
        elif isinstance(message, Sync):
            syncs += 1
        if frame.arbitration_id in CONTROLLER_IDS:
            sent_by_controller += 1
            controller_kinds[type(message).__name__] += 1
        else:
            simulator_kinds.update(kind for kind_of, kind in SIMULATOR_KINDS.items() if isinstance(message, kind_of))
        if isinstance(message, GeometryPage) and (geometry := assembler.add(message)) is not None:
            geometries[geometry.node] = geometry
        elif isinstance(message, WrenchForce):
            force = message
        elif isinstance(message, WrenchTorque) and force is not None and message.counter == force.counter:
            wrench = np.array([force.fx, force.fy, force.fz, message.tx, message.ty, message.tz])
        elif isinstance(message, Wrench):  # the CAN FD profile's: both halves in one frame
            wrench = np.array([message.fx, message.fy, message.fz, message.tx, message.ty, message.tz])
        elif isinstance(message, (ForceSetpoint, AllSetpoints)):
            forces = message.forces() if isinstance(message, AllSetpoints) else {
                message.node: (message.normal, message.tangent1, message.tangent2)}
            for node, components in forces.items():
                setpoint = np.array(components)
                setpoints[node] = setpoint
                sent_this_tick.add(node)
                setpoints_sent += 1
                contact = contact_of(geometries[node])
                problems = setpoint_problems(setpoint[None, :], np.array([contact.mu]), LIMITS.cone_margin_n,
                                             LIMITS.max_normal_n, LIMITS.max_tangential_n)
                assert not problems, f"finger {node}: setpoint {setpoint} sent: {problems}"
                smallest_margin = min(smallest_margin, contact.mu * setpoint[0] - np.hypot(*setpoint[1:]))
        elif isinstance(message, ControllerStatus) and wrench is not None:
            lost = {node for node in range(1, FINGERS + 1) if message.lost_fingers >> (node - 1) & 1}
            # a lost finger (its load on the others) gets no setpoint; every other finger gets one
            assert sent_this_tick == set(range(1, FINGERS + 1)) - lost, (sent_this_tick, lost)
            if not lost and len(setpoints) == FINGERS:
                nodes = sorted(setpoints)
                grasp = build_grasp_matrix([contact_of(geometries[node]) for node in nodes])
                forces = np.concatenate([setpoints[node] for node in nodes])
                worst_residual = max(worst_residual, float(np.linalg.norm(grasp @ forces + wrench)))
            checked_ticks += 1
            flagged.update(flag.name for flag in Fault if message.faults & flag)
        if isinstance(message, ControllerStatus):
            sent_this_tick = set()
    ticks = report["ticks"]
    assert ticks == TIMING.ticks  # skipped cycles are not ticks: the run has its ticks however late they ran
    # every tick's status frame came after a setpoint for each finger not lost, and a wrench
    assert checked_ticks == controller_kinds["ControllerStatus"] == ticks
    assert smallest_margin >= LIMITS.cone_margin_n
    assert worst_residual < 0.02  # 1 mN wire rounding on 12 forces, against the wrench of the same tick
    # the controller's own counts, and its fault flags tick by tick, as candump saw them
    assert report["frames"]["sent"] == sent_by_controller
    assert report["setpoints"]["count"] == setpoints_sent
    assert controller_kinds["Sync"] == ticks + 1  # one at start-up for the first wrench
    assert {name: count for name, count in flagged.items()} == \
        {name: count for name, count in report["faults"]["ticks_with"].items() if name != "BUS_ERROR"}
    # the simulator sent what candump saw, and received it, but for the last tick's frames in flight
    assert {kind: count for kind, count in summary["frames_sent"].items() if count} == dict(simulator_kinds)
    in_flight = {"Sync": 1, "ForceSetpoint": FINGERS, "AllSetpoints": 1, "ControllerStatus": 1}
    received = summary["frames_received"]
    for kind, count in controller_kinds.items():
        assert 0 <= count - received.get(kind, 0) <= in_flight.get(kind, 0), \
            f"{kind}: candump saw {count}, the simulator received {received.get(kind, 0)}"
    assert 0 <= controller_kinds["Sync"] - summary["ticks_served"] <= 1
    assert summary["internal_errors"] == 0
    # can.logger recorded the same frames (two senders' frames may reach two sockets in either order)
    logged = read_log(logger_log)
    assert len(logged) == len(frames)
    assert Counter((f.arbitration_id, bytes(f.data)) for f in logged) == \
        Counter((f.arbitration_id, bytes(f.data)) for f in frames)
    return errors


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_two_processes_checked_by_an_outside_observer_and_can_logger(bus, out_dir):
    report, frames, logger_log, summary = run_on_bus(bus, out_dir)
    assert _check_log(report, frames, logger_log, summary) == 0
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", dbc_path()],
                             stdin=(out_dir / "candump.log").open(), capture_output=True, text=True,
                             timeout=TIMING.decode_s)
    assert decoded.returncode == 0
    lines = [line for line in decoded.stdout.splitlines() if f"{DRAINED_ID:08x}" not in line.lower()]
    assert len(lines) == len(frames) and not [line for line in lines if "Unknown frame id" in line]


@pytest.mark.parametrize("bus", buses(vm=True), indirect=True)
def test_two_processes_in_the_can_fd_profile(fd_bus, out_dir):
    """The same run in the CAN FD bus profile: every frame CAN FD with
    bit-rate switching, one SETPOINT_ALL per tick instead of four setpoint
    frames, the wrench in one WRENCH frame; the observer writes them as FD
    (``##``) and cantools decodes the FD log."""
    report, frames, logger_log, summary = run_on_bus(fd_bus, out_dir, fd=True)
    assert _check_log(report, frames, logger_log, summary) == 0
    assert frames and all(frame.is_fd for frame in frames)
    ids = Counter(frame.arbitration_id for frame in frames)
    assert 0 < ids[0x200] <= report["ticks"] and ids[0x18B] >= report["ticks"]  # SETPOINT_ALL, WRENCH
    assert not any(ids[frame_id] for frame_id in (*range(0x201, 0x209), 0x189, 0x18A))
    text = [line for line in (out_dir / "candump.log").read_text().splitlines() if f" {DRAINED_ID:08X}#" not in line]
    # candump -L writes a CAN FD frame as ID##<flags><data>: flags bit 0 is CANFD_BRS (bit 2, FDF, on newer kernels)
    assert all("##" in line for line in text) and all(int(line.split("##")[1][0], 16) & 1 for line in text)
    assert any(" 200##" in line for line in text) and any(" 18B##" in line for line in text)
    assert report["bus_load"] < 0.70
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", dbc_path()],
                             stdin=(out_dir / "candump.log").open(), capture_output=True, text=True,
                             timeout=TIMING.decode_s)
    assert decoded.returncode == 0, decoded.stderr
    lines = [line for line in decoded.stdout.splitlines() if f"{DRAINED_ID:08x}" not in line.lower()]
    assert len(lines) == len(frames) and not [line for line in lines if "Unknown frame id" in line]
    assert sum("SETPOINT_ALL(" in line for line in lines) == ids[0x200]
    assert sum("WRENCH(" in line and "WrenchTz:" in line for line in lines) == ids[0x18B]


# The third process: one round of bad frames after each of ROUNDS controller status frames, then a check
# that the controller ticked after the last round reached the bus (kernel receive times, s since the epoch).
INJECTOR = """
import sys, time, can
from hand_protocol import ContactState, encode
rounds, timeout, fd = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == "fd"  # fd: to hear CAN FD frames
interface, channel = sys.argv[4], sys.argv[5]
frame_id, data = encode(ContactState(1, 0, 1.0, 0.0, 0.0))
bad = bytearray(data); bad[0] ^= 0xFF


def status_after(bus, since, deadline):
    while (remaining := deadline - time.monotonic()) > 0:
        seen = bus.recv(remaining)
        if seen is not None and seen.arbitration_id == 0x490 and seen.timestamp > since:
            return True
    return False


with can.Bus(interface=interface, channel=channel, fd=fd) as bus:
    deadline, sent = time.monotonic() + timeout, 0.0
    for index in range(rounds):
        if not status_after(bus, sent, deadline):
            sys.exit(f"injector: no controller status frame for round {index + 1} of {rounds} within {timeout} s")
        bus.send(can.Message(arbitration_id=0x7AB, data=[index], is_extended_id=False))       # unknown id
        bus.send(can.Message(arbitration_id=frame_id, data=bytes(bad), is_extended_id=False))  # bad CRC
        bus.send(can.Message(arbitration_id=0x202, data=bytes(3), is_extended_id=False))       # garbage: short
        sent = time.time()
    if not status_after(bus, sent, deadline):
        sys.exit("injector: the controller stopped ticking before its last round of bad frames")
    print(f"injector: {rounds} rounds of 3 bad frames, each after a controller tick, all before its last")
"""


@pytest.mark.parametrize("fd, bus", [pytest.param(False, "ipcbus", id="classic-ipcbus"),
                                     pytest.param(True, "ipcbus", id="can-fd-ipcbus"),
                                     pytest.param(False, "vcan0", id="classic-vcan0"),
                                     pytest.param(True, "vcan0", id="can-fd-vcan0")],
                         indirect=["bus"])
def test_fault_run_with_a_third_process_and_a_silent_finger(bus, out_dir, fd, request):
    """Bad frames from a third process (classic frames, which a CAN FD bus
    carries too) and a finger that falls silent, in both bus profiles."""
    if fd:
        request.getfixturevalue("fd_bus")
    scenario = out_dir / "silent.json"
    # finger 3 falls silent for at least 20 ticks so often that any run of the controller's length holds
    # a whole silence, or the end of one and the start of the next, whenever it happens to run
    silent_s = max(1.0, 20 / TIMING.tick_hz)
    every_s = TIMING.duration_s - silent_s
    events = [{"at": every_s * k + 2.0, "kind": "dropout", "finger": 3, "duration": silent_s}
              for k in range(int(3 * TIMING.process_s / every_s) + 10)]
    scenario.write_text(json.dumps({"grasp": str(REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"),
                                    "events": events}))
    report, frames, logger_log, summary = run_on_bus(bus, out_dir, scenario=scenario, inject=True, fd=fd)
    frames_counted = report["frames"]
    # the injector saw the controller tick after its last round: every bad frame reached the controller
    assert (frames_counted["unknown"], frames_counted["bad_crc"], frames_counted["bad_dlc"]) == (ROUNDS,) * 3
    assert report["faults"]["ticks_with"].get("FRAME_ERROR", 0) > 0
    assert report["faults"]["ticks_with"].get("STALE_NODE", 0) > 0 and summary["events_applied"].get("dropout", 0) > 0
    assert _check_log(report, frames, logger_log, summary) == 3 * ROUNDS


def _reactions(frames, code: int) -> list[tuple[int, int | None]]:
    """Per EMCY of ``code`` in the observer's frames, in order: its finger and the SYNCs from it to the
    controller's first status frame that has the finger lost, counting that status's SYNC (None: never)."""
    decoder, syncs, reactions, pending = Decoder(), 0, [], {}
    for frame in frames:
        try:
            message = decoder.decode(frame.arbitration_id, frame.data)
        except CounterError as error:
            message = error.message
        except DecodeError:
            continue
        if isinstance(message, Emergency) and message.code == code:
            pending[len(reactions)] = syncs
            reactions.append((message.node, None))
        elif isinstance(message, Sync):
            syncs += 1
        elif isinstance(message, ControllerStatus):
            for index, at in list(pending.items()):
                if message.lost_fingers >> (reactions[index][0] - 1) & 1:
                    reactions[index] = (reactions[index][0], syncs - at)
                    del pending[index]
    return reactions


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_limp_fingers_lost_and_rebooted_in_turn(bus, out_dir):
    """Fingers 3 and 4 in turn send an EMCY, go limp, and are rebooted a while later, again and again, so
    that whenever the controller runs it sees several losses: the controller takes each finger's load off it
    within its stale ticks (it reacts to the EMCY, not to a silence), the object (the simulator's residual)
    settles within two SYNCs of that, the lost finger gets no setpoint, and the report says the others held
    every loss. (On a loaded machine an EMCY can miss its tick's window and be taken a tick later: the object
    is judged from the controller's reaction, which the observer sees.)"""
    lost_s = max(1.0, 8 / TIMING.tick_hz)
    events, at = [], 2.0
    for cycle in range(int(3 * TIMING.process_s / (2 * lost_s)) + 10):
        finger = 3 + cycle % 2
        events += [{"at": at, "kind": "emergency", "finger": finger, "code": LIMP_CODE},
                   {"at": at + lost_s, "kind": "reboot", "finger": finger}]
        at += 2 * lost_s
    scenario = out_dir / "limp.json"
    scenario.write_text(json.dumps({"grasp": str(REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"),
                                    "actuator": {"fault_behaviour": "limp"}, "events": events}))
    report, frames, logger_log, summary = run_on_bus(bus, out_dir, scenario=scenario)
    emergencies = [window for window in summary["after_events"] if window["kind"] == "emergency"]
    reactions = _reactions(frames, LIMP_CODE)
    assert [finger for finger, _ in reactions] == [window["finger"] for window in emergencies][:len(reactions)]
    # the windows the controller ticked through from start to end (the first may hold its start-up)
    windows = [(window, reaction) for window, (_, reaction) in zip(emergencies, reactions) if window["syncs"] >= 4]
    assert len(windows[1:]) >= 1, summary["after_events"]
    for window, reaction in windows[1:]:
        assert reaction is not None and reaction <= LIMITS.stale_ticks, (window, reaction)
        assert window["syncs_to_settle"] is not None and window["syncs_to_settle"] <= reaction + 2, (window, reaction)
    degraded = report["degraded"]
    assert degraded["held"] and {finger for event in degraded["events"] for finger in event["lost"]} <= {3, 4}
    assert any(event["lost"] for event in degraded["events"]) and "SAFE_STATE" not in report["faults"]["ticks_with"]
    assert summary["slip_events_per_finger"][:2] == [0, 0]
    assert _check_log(report, frames, logger_log, summary) == 0


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_bench_loop_runs_the_finger_bus_as_a_second_process(fd_bus, out_dir):
    """``bench loop`` on a python-can bus: the controller in this process and
    ``firmware_sim run`` as a second one on the bus, in the CAN FD profile
    (timing inside the VM means nothing; the run and its accounting do)."""
    out = out_dir / "bench_loop.json"
    completed = subprocess.run([sys.executable, "-m", "controller", "bench", "loop", *fd_bus.options, "--fd",
                                "--profile",
                                "1 kHz FD", "--duration", "0.2", "--out", str(out), *KERNEL], cwd=REPOSITORY,
                               capture_output=True, text=True, timeout=TIMING.scaled(60))
    assert completed.returncode == 0, completed.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["bus"] == f"{fd_bus.interface} {fd_bus.channel}, finger bus in a second process"
    entry = report["profiles"]["1 kHz FD"]
    assert list(report["profiles"]) == ["1 kHz FD"] and "refused" not in entry
    demo = entry["demo"]
    assert demo["ticks"] == 200 and demo["frames"]["sent"] >= demo["ticks"] and demo["frames"]["received"] > 0
    assert 0 <= demo["missed_frames"] <= 1 and "goals" in entry and "demo_low_switch_interval" not in entry
    assert "1 kHz FD: tick p50 by stage" in completed.stdout
