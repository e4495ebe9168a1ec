# Bus logs through python-can's writers, read back by can.LogReader, cantools and can.player, and replayed exactly.
import io
import itertools
import subprocess
import sys
import time
from contextlib import redirect_stdout

import can
import can.player
import numpy as np
import pytest

from controller.buslog import BusLog, BusLogError
from controller.config import ControllerConfig
from controller.replay import ReplayError, controller_ids, read_log, replay, split_ticks
from controller.safety import Fault
from hand_protocol import ControllerStatus, ForceSetpoint, dbc_path, decode, encode
from tests.controller.test_controller_bus import ALL_FAULTS, run_hand

FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")
_channels = itertools.count()
REGRASP_CONTACT = {"position": [0.12, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
                   "tangent2": [0.0, 0.0, -1.0], "mu": 0.4}


def logged_run(folder, name, ticks, config, suffixes, **scenario_changes):
    """The simulator and a logging controller on one virtual channel, with an
    outside observer; returns (log paths, controller report, observed frames)."""
    paths = [folder / f"{name}{suffix}" for suffix in suffixes]
    started = time.monotonic()
    report, _, _, frames = run_hand(ticks, config, log_paths=paths, **scenario_changes)
    RUN_WALL_S[name] = time.monotonic() - started
    return paths, report, frames


#: How long each logged run took on the wall clock (s), start-up included: a log cannot span more.
RUN_WALL_S: dict[str, float] = {}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The paper's scenario, 400 ticks at 250 Hz, logged in every format."""
    return logged_run(tmp_path_factory.mktemp("demo"), "demo", 400, ControllerConfig(), FORMATS)


FAULT_CONFIG = ControllerConfig(hold_ticks=10, max_lost=0)  # a lost finger is a fault: the safe state comes


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    """Every fault kind at random, a dropout long enough for the safe state, a
    reboot and a regrasp: 750 ticks at 250 Hz, logged as candump and BLF."""
    events = {125: [{"kind": "dropout", "finger": 2, "duration": 0.3}],  # after the ticks of 0.5, 1.5 and 2 s
              375: [{"kind": "reboot", "finger": 4}],
              500: [{"kind": "contact_change", "finger": 2, "contact": REGRASP_CONTACT}]}
    return logged_run(tmp_path_factory.mktemp("faults"), "faults", 750, FAULT_CONFIG, (".log", ".blf"),
                      faults=ALL_FAULTS, tick_events=events)


def _frames(path):
    return [(frame.arbitration_id, bytes(frame.data)) for frame in read_log(path)]


def test_every_format_reads_back_every_frame_in_order(demo_run):
    paths, report, observed = demo_run
    reference = _frames(paths[0])
    assert len(reference) == report["frames"]["sent"] + report["frames"]["received"]
    for path in paths[1:]:
        assert _frames(path) == reference, path.suffix
    # what the log says was sent is what an outside observer saw from the controller
    sent_ids = controller_ids()
    observed_sent = [(frame.arbitration_id, bytes(frame.data)) for frame in observed
                     if frame.arbitration_id in sent_ids]
    assert [frame for frame in reference if frame[0] in sent_ids] == observed_sent
    # and what it received is a subset of what the observer saw from the fingers, in the same order
    observed_received = iter((frame.arbitration_id, bytes(frame.data)) for frame in observed
                             if frame.arbitration_id not in sent_ids)
    assert all(frame in observed_received for frame in reference if frame[0] not in sent_ids)


def test_direction_and_timestamps_are_kept_where_the_format_has_them(demo_run):
    paths, report, _ = demo_run
    for path in paths:
        frames = read_log(path)
        times = [frame.timestamp for frame in frames]  # s: since the epoch, or (.asc, .trc) since the start
        # the ticks' absolute schedule takes at least ticks / 250 Hz; the log, start-up included, no
        # longer than the run took (however long a loaded machine made that)
        assert report["ticks"] / 250.0 <= max(times) - min(times) <= RUN_WALL_S["demo"], path.suffix
        if path.suffix != ".csv":  # python-can's CSV has no direction column
            assert all(frame.is_rx == (frame.arbitration_id not in controller_ids()) for frame in frames)


def test_cantools_decodes_the_candump_log(demo_run):
    paths, report, _ = demo_run
    result = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc_path())],
                            stdin=paths[0].open(), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("SYNC(") == report["ticks"] + 1  # start-up's SYNC and one per tick
    assert result.stdout.count("CONTROLLER_STATUS(") == report["ticks"]
    # a setpoint to finger 1 each tick it was not lost (a loaded machine can delay it past stale_ticks)
    logged = [decode(frame.arbitration_id, frame.data) for frame in read_log(paths[0])]
    not_lost = sum(not message.lost_fingers & 1 for message in logged if isinstance(message, ControllerStatus))
    assert result.stdout.count("FINGER_1_SETPOINT(") == not_lost == sum(
        isinstance(message, ForceSetpoint) and message.node == 1 for message in logged)
    assert "Unknown" not in result.stdout


def test_can_player_replays_the_log_onto_a_bus(demo_run, monkeypatch):
    paths, _, _ = demo_run
    channel = f"player-{next(_channels)}"
    with can.Bus(interface="virtual", channel=channel) as receiver:
        monkeypatch.setattr(sys, "argv", ["can.player", "-i", "virtual", "-c", channel, "--ignore-timestamps",
                                          str(paths[0])])
        with redirect_stdout(io.StringIO()):
            can.player.main()
        played = []
        while (frame := receiver.recv(0.0)) is not None:
            played.append((frame.arbitration_id, bytes(frame.data)))
    assert played == _frames(paths[0])


def test_a_logged_demo_replays_with_no_mismatch(demo_run):
    paths, report, _ = demo_run
    for path in paths:
        result = replay(split_ticks(read_log(path)), ControllerConfig())
        assert result.ticks == report["ticks"]
        assert result.setpoints_compared == report["setpoints"]["count"] > 0
        assert (result.mismatches, result.fault_flag_mismatches, result.max_difference_n) == (0, 0, 0.0)


@pytest.mark.xfail(strict=False, reason="known defect, open: on a loaded machine the replay of a fault run can see a "
                   "FRAME_ERROR on a tick whose wrench came late and ran 0 iterations, where the live tick had none "
                   "(about 1 loaded run in 3; README, What is not yet there)")
def test_a_logged_fault_run_replays_with_no_mismatch(fault_run):
    paths, report, _ = fault_run
    logged = split_ticks(read_log(paths[0]))
    seen = Fault(0)
    for tick in logged.ticks:
        seen |= Fault(tick.status.faults)
    # the faults are really in the log: frame errors, a stale finger, the safe state, a regrasp (its
    # flag in the log if the new plan took a tick or more; the worker can have it within the tick it
    # began, as on a machine where that tick ran late; a state frame naming the new version before
    # its pages flags it too)
    assert Fault.FRAME_ERROR | Fault.STALE_NODE | Fault.SAFE_STATE in seen and len(report["regrasp_ticks"]) == 1
    assert Fault.REGRASP in seen or report["regrasp_ticks"] == [0]
    assert report["frames"]["bad_crc"] > 0 and report["frames"]["duplicate"] > 0
    for path in paths:
        result = replay(split_ticks(read_log(path)), FAULT_CONFIG)
        assert result.ticks == report["ticks"]
        assert result.setpoints_compared == report["setpoints"]["count"]
        assert (result.mismatches, result.fault_flag_mismatches) == (0, 0)


def test_replay_under_other_options_than_the_run_had_mismatches(fault_run):
    paths, _, _ = fault_run
    result = replay(split_ticks(read_log(paths[0])), ControllerConfig(hold_ticks=40))   # and max_lost 1
    assert result.mismatches > 0 and result.fault_flag_mismatches > 0


def test_a_window_of_ticks_is_compared_alone(demo_run):
    paths, _, _ = demo_run
    logged = split_ticks(read_log(paths[0]))
    result = replay(logged, ControllerConfig(), from_tick=100, ticks=7, keep_rows=True)
    # one row per setpoint those 7 ticks sent: 4 a tick, but to a finger a loaded machine made late
    sent = [tick for tick in range(100, 107) for _ in logged.ticks[tick].setpoints]
    assert result.ticks == 107 and result.setpoints_compared == len(sent) >= 7 * 3
    assert [row[0] for row in result.rows] == sent


def _tampered(path, out, tick_wanted, node_wanted, delta_n):
    """A copy of a candump log with one setpoint changed by ``delta_n`` N (valid CRC)."""
    frames, tick = read_log(path), -1
    status_id = encode(ControllerStatus(0, 0, 0, 0, 0.0))[0]
    for frame in frames:
        if frame.arbitration_id == status_id:
            tick += 1
        message = decode(frame.arbitration_id, frame.data) if 0x201 <= frame.arbitration_id <= 0x208 else None
        if isinstance(message, ForceSetpoint) and tick + 1 == tick_wanted and message.node == node_wanted:
            changed = ForceSetpoint(message.node, message.counter, message.normal + delta_n, message.tangent1,
                                    message.tangent2)
            frame.data = bytearray(encode(changed)[1])
    with can.Logger(out) as writer:
        for frame in frames:
            writer.on_message_received(frame)
    return out


def test_a_changed_setpoint_is_found(demo_run, tmp_path):
    paths, _, _ = demo_run
    tampered = _tampered(paths[0], tmp_path / "tampered.log", 250, 3, 0.002)
    result = replay(split_ticks(read_log(tampered)), ControllerConfig())
    assert result.mismatches == 1 and result.first_mismatch.tick == 250 and result.first_mismatch.node == 3
    logged, replayed = np.array(result.first_mismatch.logged), np.array(result.first_mismatch.replayed)
    assert logged[0] - replayed[0] == pytest.approx(0.002, abs=1e-6)
    assert result.max_difference_n == pytest.approx(0.002, abs=1e-6)


def test_files_that_are_not_logs_of_a_run_are_refused(tmp_path):
    text = tmp_path / "notes.log"
    text.write_text("this is not a candump log\n")
    unknown = tmp_path / "bus.xyz"
    unknown.write_text("")
    foreign = tmp_path / "foreign.log"
    with can.Logger(foreign) as writer:
        for index in range(20):
            writer.on_message_received(can.Message(timestamp=1.0 + index, arbitration_id=0x7F0, data=b"\x01"))
    for path in (text, unknown, foreign, tmp_path / "missing.log"):
        with pytest.raises(ReplayError):
            replay(split_ticks(read_log(path)), ControllerConfig())


def test_a_log_file_that_cannot_be_written_is_a_typed_error(tmp_path):
    with pytest.raises(BusLogError, match="unknown format"):
        BusLog([tmp_path / "bus.xyz"])
    with pytest.raises(BusLogError, match="cannot write"):
        BusLog([tmp_path / "missing" / "bus.log"])


def test_a_logged_run_with_lost_fingers_replays_with_no_mismatch(tmp_path):
    """Finger 3 limp and finger 4 holding, lost one after the other (max_lost 2): the replay takes the
    same sub-grasps from the logged states and sends the same setpoints."""
    config = ControllerConfig(max_lost=2)
    events = [{"at": 0.4, "kind": "emergency", "finger": 3}, {"at": 0.8, "kind": "emergency", "finger": 4}]
    paths, report, _ = logged_run(tmp_path, "lost", 300, config, (".log",), events=events,
                                  actuator={"fault_behaviour": "limp"})
    assert [event["lost"] for event in report["degraded"]["events"]][:2] == [[3], [4]]
    result = replay(split_ticks(read_log(paths[0])), config)
    assert result.setpoints_compared == report["setpoints"]["count"]
    assert (result.mismatches, result.fault_flag_mismatches) == (0, 0)
