# A controller that joins a running hand, a flood of frames, and a stop by SIGINT or SIGTERM, on the virtual bus.
"""In process (the vcan0 versions with real processes are in tests/system):
a second controller takes over a hand that the first one left holding the
object; a third bus peer floods the bus while the controller ticks; the
demo stopped by a signal applies its safe state and writes its report.
Each is judged by the simulator's figures and the frames an observer saw.
"""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from controller.config import ControllerConfig
from controller.safety import Fault
from controller.session import run, start
from firmware_sim import FingerBusSimulator
from hand_protocol import ControllerStatus, Emergency, decode, encode, frame_bits
from tests.controller.test_controller_bus import _scenario, assert_all_setpoints_valid, run_hand

REPOSITORY = Path(__file__).resolve().parents[2]
_channels = itertools.count()
#: The frame id of the controller's status frame, one per tick.
STATUS_ID = encode(ControllerStatus(0, 0, 0, 0, 0.0))[0]


def test_a_new_controller_takes_over_a_running_hand_from_the_measured_forces():
    """The first controller holds the object for 100 ticks and is gone (no NMT, no last word). A second
    one joins: every node is operational, so it starts none, and it starts from the forces the fingers
    measure (bumpless): its first setpoints differ from them by a few mN, the fingers take them (no
    CounterError), and the object never slips."""
    channel = f"takeover-{next(_channels)}"
    config = ControllerConfig(tick_hz=100.0)
    sim_bus = can.Bus(interface="virtual", channel=channel)
    simulator = FingerBusSimulator(sim_bus, _scenario()).start()
    try:
        with can.Bus(interface="virtual", channel=channel) as first_bus:
            first = run(start(first_bus, config), 100)
        with can.Bus(interface="virtual", channel=channel) as second_bus:
            second = run(start(second_bus, config), 100)
    finally:
        simulator.shutdown()
        sim_bus.shutdown()
    summary = simulator.summary()
    assert first["takeover"]["start_point"] == "phase_one" and first["takeover"]["nmt_start_to"] == [1, 2, 3, 4, 9]
    takeover = second["takeover"]
    assert takeover["operational_at_start"] == [1, 2, 3, 4, 9] and takeover["nmt_start_to"] == []
    assert takeover["start_point"] == "measured" and takeover["ticks_to_first_setpoint"] == 1
    assert takeover["first_setpoint_jump_n"] <= 0.05, takeover
    assert summary["slip_events"] == 0 and summary["after_startup"]["max_residual"] <= 0.05
    assert second["setpoints"]["min_cone_margin"] >= config.cone_margin_n
    # the second controller's boot-up heartbeat re-initialised the fingers' E2E checks of its frames:
    # none of its SYNCs and setpoints is refused, though its counters start over (docs/can.md)
    assert summary["rx_errors"].get("CounterError", 0) == 0, summary["rx_errors"]


class TickedPeer:
    """A third bus peer whose frames are timed in the ticks the controller ran, not in seconds:
    ``frames_after(n)`` gives the (id, data) it sends once the frames of the n-th tick run (from 0)
    left, so the controller finds them all waiting at its next tick however late it runs. ``join``
    is run_hand's third_peer, ``after_tick`` its progress; ``sent`` counts the frames sent."""

    def __init__(self, frames_after):
        self.frames_after = frames_after
        self.sent = self.ticks_run = 0
        self.bus = None

    def join(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)
        return self.bus.shutdown

    def after_tick(self, simulator, record) -> None:
        for frame_id, data in self.frames_after(self.ticks_run):
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            self.sent += 1
        self.ticks_run += 1


def test_a_burst_of_unknown_frames_is_dropped_beyond_the_drain_budget_and_the_tick_goes_on():
    """3000 frames of an unknown id at once after tick 50: the drain handles 128 and drops as many more
    per tick (counted, a frame error of those ticks) until the flood is gone; every tick runs, every
    setpoint stays valid, and the object does not slip. (A start-up slow enough to queue more than the
    budget, a first numba compile on a loaded machine, can make tick 0 drop frames too: not judged.)"""
    config = ControllerConfig(tick_hz=100.0, stale_ticks=10, hold_ticks=50)
    burst = TickedPeer(lambda tick: [(0x7AB, bytes(8))] * 3000 if tick == 50 else [])
    report, session, summary, frames = run_hand(150, config, third_peer=burst.join, progress=burst.after_tick)
    assert report["ticks"] == 150 and burst.sent == 3000
    handled = report["frames"]["flood_dropped"] + report["frames"]["unknown"]
    assert report["frames"]["flood_dropped"] > 0 and report["frames"]["unknown"] >= 128
    # every frame of the burst decoded or dropped unread; those dropped can include the fingers' own
    # that were queued among them
    assert handled >= 3000
    assert_all_setpoints_valid(frames)
    statuses = [decode(f.arbitration_id, f.data) for f in frames if f.arbitration_id == STATUS_ID]
    flagged = {index for index, status in enumerate(statuses) if status.faults & Fault.FRAME_ERROR}
    # a frame error from the tick after the burst on (each drain handles 128 and drops up to 128), none
    # before it but at start-up, and the loop clean again well before the end; between, a finger's frames
    # dropped unread with the flood can make its next ones a counter error a few ticks later
    assert 51 in flagged and not {tick for tick in flagged if 0 < tick < 51}, sorted(flagged)
    assert not {tick for tick in flagged if tick >= 130}, sorted(flagged)
    assert summary["slip_events"] == 0


def test_valid_frames_from_a_third_peer_at_line_rate_do_not_starve_the_tick():
    """A third peer sends well-formed EMCY frames of an absent finger 8 at classic CAN's line rate at
    1 Mbit/s (as many 8-byte frames each tick as one period carries, 74 at 100 Hz, 7.4 kHz): each is
    decoded, counted and of no consequence; every tick runs, its status frame goes out, every
    setpoint stays valid and the object does not slip. The frames go out after each tick but the
    last (what arrives after it is read by the final drain, which counts no events)."""
    config = ControllerConfig(tick_hz=100.0)
    line_rate = math.floor(config.period_s * config.bitrate / frame_bits(8))
    emergency = encode(Emergency(8, 0x1000, 1, 0))
    flood = TickedPeer(lambda tick: [emergency] * line_rate if tick < 149 else [])
    report, session, summary, frames = run_hand(150, config, third_peer=flood.join, progress=flood.after_tick)
    assert report["ticks"] == 150 and line_rate == 74 and flood.sent == 149 * line_rate
    statuses = [decode(STATUS_ID, frame.data) for frame in frames if frame.arbitration_id == STATUS_ID]
    assert [status.tick for status in statuses] == sorted({status.tick for status in statuses}) and len(statuses) == 150
    emergency_ids = [frame.arbitration_id for frame in frames if frame.arbitration_id & ~0x7F == 0x080 and
                     frame.arbitration_id != 0x080]
    assert emergency_ids.count(emergency[0]) == flood.sent
    fingers_own = len(emergency_ids) - flood.sent  # a finger's watchdog trip (a loaded machine can cause one)
    # each decoded and counted, but those a tick's drain read beyond its budget and dropped unread
    # (counted; none while the queue at a tick's start holds a period's frames and the fingers' few)
    counted = report["faults"]["events"]["emergencies"]
    assert flood.sent - report["frames"]["flood_dropped"] <= counted <= flood.sent + fingers_own
    assert fingers_own or not any(status.faults & Fault.NODE_FAULT for status in statuses)  # finger 8's: nothing
    assert_all_setpoints_valid(frames)
    assert summary["slip_events"] == 0


@pytest.mark.parametrize("stop_signal,safe_state", [(signal.SIGTERM, "release"), (signal.SIGINT, "grip")])
def test_a_signal_stops_the_demo_at_a_tick_boundary_with_its_safe_state_and_its_report(tmp_path, stop_signal,
                                                                                        safe_state):
    report_path = tmp_path / "report.json"
    process = subprocess.Popen([sys.executable, "-m", "controller", "demo", "--duration", "120", "--tick-hz", "100",
                                "--safe-state", safe_state, "--report", str(report_path)], cwd=REPOSITORY,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in process.stderr:
            if line.startswith("controller: fingers"):
                break
        time.sleep(1.0)
        process.send_signal(stop_signal)
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    report = json.loads(report_path.read_text())
    stop = report["stopped_by_signal"]
    assert stop["signal"] == stop_signal.name and stop["safe_state"] == safe_state
    assert 50 <= report["ticks"] == stop["after_ticks"] < 12_000
    states = report["peer"]["node_states"]
    if safe_state == "release":
        assert stop["nmt_stop_to"] == [1, 2, 3, 4] and set(states.values()) == {"STOPPED"}
    else:
        assert stop["nmt_stop_to"] == [] and "STOPPED" not in states.values()
    assert f"{stop_signal.name} after {report['ticks']} ticks" in err


#: The faults the hold counts (a lost finger's own are excused while the others take its load).
HOLD_COUNTS = Fault.STALE_NODE | Fault.STALE_WRENCH | Fault.INFEASIBLE_WRENCH | Fault.NODE_FAULT | Fault.REGRASP


def test_a_simulator_that_dies_brings_the_controller_to_its_safe_state_within_the_hold():
    """The finger bus stops answering after the controller's tick 50 (its process killed): every
    finger and the wrench go stale after ``stale_ticks``, the last valid setpoints hold for
    ``hold_ticks`` and then the safe state follows, tick by tick as the status frames say. With
    max_lost 0 every fault a status flags counts toward the hold, so the rule is checked on every
    status of the run: a stale stretch that a loaded machine causes before the loss too."""
    config = ControllerConfig(tick_hz=100.0, stale_ticks=3, hold_ticks=10, max_lost=0)
    killed_after, ticks_run = 50, []

    def kill(simulator, record):
        ticks_run.append(record.tick)
        if len(ticks_run) == killed_after:
            simulator.shutdown()  # its thread joined: it answers no SYNC of a later tick

    report, session, summary, frames = run_hand(100, config, progress=kill)
    statuses = [decode(STATUS_ID, frame.data) for frame in frames if frame.arbitration_id == STATUS_ID]
    assert report["ticks"] == len(statuses) == len(ticks_run) == 100
    hold = 0
    for index, status in enumerate(statuses):  # the hold rule, status by status
        hold = hold + 1 if status.faults & HOLD_COUNTS else 0
        assert bool(status.faults & Fault.SAFE_STATE) == (hold > config.hold_ticks), (index, hold)
    both = Fault.STALE_NODE | Fault.STALE_WRENCH
    gone = next(index for index in range(len(statuses)) if all(s.faults & both == both for s in statuses[index:]))
    # the last answers are to the SYNC of the tick the simulator died after (index killed_after - 1),
    # read at the latest by the next tick; silent more than stale_ticks ticks after that one is stale
    assert gone <= killed_after + config.stale_ticks + 1, gone
    assert all(status.faults & Fault.SAFE_STATE for status in statuses[gone + config.hold_ticks:])
    assert_all_setpoints_valid(frames)


class FailingBus(can.BusABC):
    """A python-can bus that raises CanOperationError on every send and receive while the link is
    down (gone, an adapter unplugged), and otherwise passes through to ``bus``. The link goes down as
    the controller sends the status frame of its tick number ``down_ticks.start`` (counting from 0 the
    ticks it ran, one status frame each: a late loop skips deadlines, not ticks) and is back for that
    of tick ``down_ticks.stop``: the window is counted in ticks, not seconds. ``status_ticks``: the
    tick field of every status frame the controller tried to send; ``refused``: what it refused, by
    operation ("send", "recv")."""

    def __init__(self, bus: can.BusABC, down_ticks: range):
        self.bus, self.down_ticks = bus, down_ticks
        self.down = False
        self.status_ticks: list[int] = []
        self.refused: Counter = Counter()
        super().__init__(channel=None)

    def send(self, message, timeout=None):
        if message.arbitration_id == STATUS_ID:
            self.down = len(self.status_ticks) in self.down_ticks
            self.status_ticks.append(decode(message.arbitration_id, message.data).tick)
        if self.down:
            self.refused["send"] += 1
            raise can.CanOperationError("Network is down", 100)
        self.bus.send(message, timeout)

    def _recv_internal(self, timeout):
        if self.down:
            self.refused["recv"] += 1
            raise can.CanOperationError("Network is down", 100)
        return self.bus.recv(timeout), False

    def shutdown(self):
        super().shutdown()
        self.bus.shutdown()


def test_a_bus_that_goes_down_is_a_bus_error_and_the_run_resumes():
    """The controller's bus raises CanOperationError for 30 of its 150 ticks mid-run (the link gone,
    an adapter unplugged): every refused send and receive is one bus error of the report, those ticks'
    status frames never leave, the loop goes on ticking, the first status frame after the link returns
    flags BUS_ERROR, and setpoints go out again; the fingers keep their setpoints, so the object is
    held throughout. The window is in ticks run, so every count is exact however late they run (a
    loaded machine delays the simulator's frames too: STALE_WRENCH then comes and goes, so the faults
    other than BUS_ERROR are not judged here)."""
    down_ticks = range(50, 80)
    holder = []

    def wrap(bus):
        holder.append(FailingBus(bus, down_ticks))
        return holder[0]

    report, session, summary, frames = run_hand(150, ControllerConfig(tick_hz=100.0), controller_bus_as=wrap)
    failing = holder[0]
    attempted = failing.status_ticks
    assert report["ticks"] == len(attempted) == 150 and attempted == sorted(set(attempted))
    assert failing.refused["send"] >= len(down_ticks) and failing.refused["recv"] > 0
    assert report["bus_errors"] == failing.refused["send"] + failing.refused["recv"]
    statuses = [decode(frame.arbitration_id, frame.data) for frame in frames if frame.arbitration_id == STATUS_ID]
    assert [status.tick for status in statuses] == [tick for run, tick in enumerate(attempted) if run not in down_ticks]
    flagged = [status.tick for status in statuses if status.faults & Fault.BUS_ERROR]
    assert flagged == [attempted[down_ticks.stop]]  # the first status out after the link returns, only that one
    back = next(index for index, frame in enumerate(frames)
                if frame.arbitration_id == STATUS_ID and decode(STATUS_ID, frame.data).tick == flagged[0])
    assert any(index > back for index, _, _ in assert_all_setpoints_valid(frames))  # setpoints again after it
    assert summary["slip_events"] == 0 and summary["after_startup"]["max_residual"] <= 0.05
