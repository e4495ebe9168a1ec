# A process lost, a flood, the bus going down: real processes on ipcbus or SocketCAN vcan0, observed from outside.
"""Each test starts the outside observer (candump on vcan0, can.logger on
ipcbus) and firmware_sim (as tests/system/test_vcan.py does), then the
controller, and breaks something: kill -9 of the controller (every finger's
watchdog trips and holds; a new controller takes over), kill -9 of the
simulator (the controller reaches its safe state), a flood from a third
process, vcan0 down for a while (vcan0 only: ipcbus has no link to take
down). The observer's frames are checked: every setpoint inside its cone and
within the limits. The in-process versions are
tests/controller/test_takeover_flood_stop.py and
tests/firmware_sim/test_watchdog.py.
"""

import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from controller.grasp_model import contact_of
from controller.safety import Fault, setpoint_problems
from hand_protocol import (ControllerStatus, DecodeError, Emergency, ForceSetpoint, GeometryAssembler, GeometryPage,
                           decode)
from hand_protocol.secoc import Keys, SecOC, write_key_file
from tests.conftest import REPOSITORY
from tests.system.conftest import TIMING, buses, read_log
from tests.system.test_vcan import FINGERS, KERNEL, LIMITS, _answering, _start, scenario_file

#: CiA 301 EMCY codes of a watchdog trip: heartbeat lost, setpoints (RPDO) lost (firmware_sim.watchdog).
WATCHDOG_ERRORS = (0x8130, 0x8250)
HOLD_TICKS = 10


def _controller(bus, out_dir, name, duration_s, *extra):
    return _start(["-m", "controller", "run", *bus.options, *KERNEL, "--tick-hz", str(TIMING.tick_hz),
                   "--duration", repr(duration_s),
                   "--report", str(out_dir / f"{name}.json"), "--fingers", str(FINGERS),
                   "--geometry-timeout", repr(TIMING.geometry_timeout_s),
                   "--wrench-timeout", repr(TIMING.wrench_timeout_s), *extra],
                  (out_dir / f"{name}.txt").open("w"))


def _statuses(watcher: can.BusABC, count: int, process, what: str) -> None:
    """Wait until ``watcher`` has seen ``count`` controller status frames."""
    seen, deadline = 0, time.monotonic() + TIMING.process_s
    while seen < count:
        assert process.poll() is None, f"{what} exited with {process.returncode}"
        assert time.monotonic() < deadline, f"{what}: {seen} status frames within {TIMING.process_s:g} s"
        frame = watcher.recv(0.5)
        seen += frame is not None and frame.arbitration_id == 0x490


class Observed:
    """The outside observer, then the simulator (waited for each), as a context; ``frames()`` reads the
    observer's log. ``profile``: the simulator's and the controllers' bus profile options (``--fd
    --auth --key-file``)."""

    def __init__(self, bus, out_dir, scenario, profile=()):
        self.bus, self.out_dir, self.scenario, self.started, self.profile = bus, out_dir, scenario, [], list(profile)

    def __enter__(self):
        self.candump = self.bus.observer(self.out_dir / "candump.log")
        self.started.append(self.candump)
        self.watcher = self.bus.open(fd="--fd" in self.profile)
        self.simulator = _start(["-m", "firmware_sim", "run", *self.bus.options, *self.profile,
                                 "--summary", str(self.out_dir / "sim.json"),
                                 "--scenario", str(self.scenario)], (self.out_dir / "sim.txt").open("w"))
        self.started.append(self.simulator)
        _answering(self.watcher, self.simulator, "firmware_sim")
        return self

    def __exit__(self, *exception):
        self.watcher.shutdown()
        for process in reversed(self.started):
            if process.poll() is None and process is not self.candump:
                os.killpg(process.pid, signal.SIGKILL if exception[0] else signal.SIGINT)
                process.wait(timeout=TIMING.stop_s)
        if exception[0] is None:
            self.bus.drained()
        self.candump.send_signal(signal.SIGINT)
        self.candump.wait(timeout=TIMING.stop_s)

    def frames(self) -> list[can.Message]:
        return read_log(self.out_dir / "candump.log")


def _messages(frames):
    """(frame, message) of each frame that decodes; a secured frame's authentic one, unverified."""
    for frame in frames:
        try:
            yield frame, decode(*SecOC.strip(frame.arbitration_id, bytes(frame.data)))
        except DecodeError:
            continue


def _assert_setpoints_valid(frames) -> int:
    """Every setpoint the observer saw, inside the cone of its finger's geometry and within the limits; their count."""
    assembler, geometries, count = GeometryAssembler(), {}, 0
    for _, message in _messages(frames):
        if isinstance(message, GeometryPage) and (geometry := assembler.add(message)) is not None:
            geometries[geometry.node] = geometry
        elif isinstance(message, ForceSetpoint):
            setpoint = np.array([message.normal, message.tangent1, message.tangent2])
            problems = setpoint_problems(setpoint[None, :], np.array([contact_of(geometries[message.node]).mu]),
                                         LIMITS.cone_margin_n, LIMITS.max_normal_n, LIMITS.max_tangential_n)
            assert not problems, f"finger {message.node}: setpoint {setpoint}: {problems}"
            count += 1
    return count


def _profile(secured: bool, out_dir) -> list[str]:
    """The bus profile options of a run: none, or ``--fd --auth`` under a key file of its own."""
    if not secured:
        return []
    write_key_file(out_dir / "keys.json", Keys.ephemeral())
    return ["--fd", "--auth", "--key-file", str(out_dir / "keys.json")]


@pytest.mark.parametrize("secured", [False, True], ids=["plain", "fd-auth"])
@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_a_killed_controller_trips_every_watchdog_and_a_new_one_takes_over(bus, out_dir, secured):
    """With --auth the second controller, under the first one's key file, starts above the first one's
    freshness (the store beside the key file): the fingers take its SYNC and setpoints, refusing none."""
    profile = _profile(secured, out_dir)
    with Observed(bus, out_dir, scenario_file(out_dir), profile) as observed:
        first = _controller(bus, out_dir, "first", TIMING.process_s, *profile)
        observed.started.append(first)
        _statuses(observed.watcher, 10, first, "the first controller")
        os.killpg(first.pid, signal.SIGKILL)                        # no NMT, no last word
        killed_at = time.time()
        first.wait(timeout=TIMING.stop_s)
        second = _controller(bus, out_dir, "second", TIMING.duration_s, *profile)
        observed.started.append(second)
        assert second.wait(timeout=TIMING.process_s) == 0, (out_dir / "second.txt").read_text()
        time.sleep(TIMING.scaled(0.5))
    frames = observed.frames()
    summary = json.loads((out_dir / "sim.json").read_text())
    report = json.loads((out_dir / "second.json").read_text())
    trips = {}      # finger -> its first watchdog EMCY after the kill (the second run's end trips them again)
    for frame, message in _messages(frames):
        if isinstance(message, Emergency) and message.code in WATCHDOG_ERRORS and frame.timestamp > killed_at:
            trips.setdefault(message.node, frame.timestamp)
    assert sorted(trips) == list(range(1, FINGERS + 1)), trips
    # the first of the two monitors trips, at the latest the heartbeat timeout after the last heartbeat,
    # sent at most a tick before the kill
    assert all(at - killed_at <= TIMING.scaled(0.5) + 2 / TIMING.tick_hz + TIMING.scaled(0.1)
               for at in trips.values()), trips
    assert summary["watchdog_trips"] >= FINGERS and summary["slip_events"] == 0
    takeover = report["takeover"]
    assert takeover["operational_at_start"] == [1, 2, 3, 4, 9] and takeover["nmt_start_to"] == []
    assert takeover["start_point"] == "measured" and takeover["first_setpoint_jump_n"] <= 0.1, takeover
    assert _assert_setpoints_valid(frames) > 0
    assert summary["auth"] == secured and summary["auth_rejected"] == 0
    assert all(report["frames"].get(kind, 0) == 0 for kind in ("bad_mac", "stale_freshness", "unauthenticated"))


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_a_killed_simulator_brings_the_controller_to_its_safe_state_within_the_hold(bus, out_dir):
    with Observed(bus, out_dir, scenario_file(out_dir)) as observed:
        controller = _controller(bus, out_dir, "report", TIMING.duration_s, "--hold-ticks", str(HOLD_TICKS))
        observed.started.append(controller)
        _statuses(observed.watcher, 10, controller, "the controller")
        os.killpg(observed.simulator.pid, signal.SIGKILL)
        observed.simulator.wait(timeout=TIMING.stop_s)
        assert controller.wait(timeout=TIMING.process_s) == 0, (out_dir / "report.txt").read_text()
    report = json.loads((out_dir / "report.json").read_text())
    statuses = [message for _, message in _messages(observed.frames()) if isinstance(message, ControllerStatus)]
    stale = [index for index, status in enumerate(statuses) if status.faults & Fault.STALE_NODE]
    safe = [index for index, status in enumerate(statuses) if status.faults & Fault.SAFE_STATE]
    assert stale and safe and safe[0] - stale[0] <= HOLD_TICKS + 1, (stale[:3], safe[:3])
    assert all(status.faults & Fault.SAFE_STATE for status in statuses[safe[0]:])
    assert report["ticks"] == TIMING.ticks and _assert_setpoints_valid(observed.frames()) > 0


FLOODER = """
import sys, time, can
seconds, interface, channel = float(sys.argv[1]), sys.argv[2], sys.argv[3]
with can.Bus(interface=interface, channel=channel) as bus:
    end, sent = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        for _ in range(100):
            try:
                bus.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
                sent += 1
            except can.CanError:   # the socket's queue is full: the flood is at line rate (ipcbus drops instead)
                time.sleep(0.0005)
print(sent)
"""


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_a_flood_from_a_third_process_does_not_starve_the_tick(bus, out_dir):
    with Observed(bus, out_dir, scenario_file(out_dir)) as observed:
        controller = _controller(bus, out_dir, "report", TIMING.duration_s)
        observed.started.append(controller)
        _statuses(observed.watcher, 5, controller, "the controller")
        flooder = subprocess.run([sys.executable, "-c", FLOODER, repr(TIMING.duration_s / 3), bus.interface,
                                  bus.channel], cwd=REPOSITORY,
                                 capture_output=True, text=True, timeout=TIMING.process_s)
        assert flooder.returncode == 0, flooder.stderr
        assert controller.wait(timeout=TIMING.process_s) == 0, (out_dir / "report.txt").read_text()
    report = json.loads((out_dir / "report.json").read_text())
    sent = int(flooder.stdout)
    assert report["ticks"] == TIMING.ticks and sent > 1000
    assert report["frames"]["unknown"] + report["frames"]["flood_dropped"] > 0
    assert _assert_setpoints_valid(observed.frames()) > 0


def _clear_link_error(watcher: can.BusABC) -> None:
    """Take the error the link's going down left on ``watcher``'s socket (the kernel reports ENETDOWN once)."""
    for _ in range(3):
        try:
            watcher.recv(0.0)
            return
        except can.CanOperationError:
            continue


@pytest.mark.parametrize("bus", buses(vm=True, ipcbus=False), indirect=True)
def test_vcan0_down_and_up_mid_run_is_a_bus_error_and_the_run_resumes(bus, out_dir):
    """The run has no fixed length: the link stays down for a while however slow the machine, then the
    controller must be seen ticking on by a new observer, and only then is it stopped (SIGINT)."""
    with Observed(bus, out_dir, scenario_file(out_dir)) as observed:
        controller = _controller(bus, out_dir, "report", TIMING.process_s)
        observed.started.append(controller)
        _statuses(observed.watcher, 5, controller, "the controller")
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)   # candump ends here
        time.sleep(TIMING.scaled(0.3))
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        after_log = out_dir / "candump-after.log"
        candump = bus.observer(after_log)
        observed.started.append(candump)
        _clear_link_error(observed.watcher)
        _statuses(observed.watcher, 5, controller, "the controller after the link came back")
        controller.send_signal(signal.SIGINT)
        assert controller.wait(timeout=TIMING.stop_s) == 0, (out_dir / "report.txt").read_text()
        candump.send_signal(signal.SIGINT)
        candump.wait(timeout=TIMING.stop_s)
    report = json.loads((out_dir / "report.json").read_text())
    assert report["stopped_by_signal"] and report["bus_errors"] > 0
    assert report["faults"]["ticks_with"].get("BUS_ERROR", 0) >= 1    # the first status out after the link
    # after the link came back the controller ticked on, its status frames clean of bus errors at the end,
    # and its setpoints valid
    after = list(can.LogReader(str(after_log)))
    statuses = [message for _, message in _messages(after) if isinstance(message, ControllerStatus)]
    assert statuses and not statuses[-1].faults & Fault.BUS_ERROR
    assert _assert_setpoints_valid(observed.frames() + after) > 0
