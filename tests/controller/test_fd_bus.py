# The CAN FD bus profile over a virtual FD bus: controller and simulator, an outside observer decoding with cantools.
import itertools
import subprocess
import sys

import can
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.replay import read_log, replay, split_ticks
from controller.session import start
from firmware_sim import FingerBusSimulator
from hand_protocol import BusLoadError, database, dbc_path, decode
from tests.controller.test_controller_bus import (MARGIN, STATUS_ID, _scenario, residuals_between_switches,
                                                  run_hand, settle_ticks, statuses_of)

_channels = itertools.count()
DBC = database()
SETPOINT_ALL = DBC.get_message_by_name("SETPOINT_ALL").frame_id
WRENCH = DBC.get_message_by_name("WRENCH").frame_id
CLASSIC_SETPOINTS = range(0x201, 0x209)
CLASSIC_WRENCH = (0x189, 0x18A)


@pytest.fixture(scope="module")
def fd_demo(tmp_path_factory):
    """The paper's scenario, 400 ticks at 250 Hz in the FD profile, logged as candump and BLF."""
    folder = tmp_path_factory.mktemp("fd")
    paths = [folder / "fd.log", folder / "fd.blf"]
    report, _, summary, frames = run_hand(400, ControllerConfig(fd=True), log_paths=paths)
    return paths, report, summary, frames


def test_the_fd_profile_holds_the_object(fd_demo):
    """The object is held: no slip, and its residual small at every SYNC after start-up but those just
    after a switch of the lost fingers (a loaded machine can make a finger late past stale_ticks at
    250 Hz: the others take its load, safely, as the lost-finger tests show); every setpoint sent
    reached the fingers, but those still queued behind the last SYNCs when the simulator stopped."""
    _, report, summary, frames = fd_demo
    config = ControllerConfig(fd=True)
    assert report["ticks"] == 400 and report["bus_load"] == pytest.approx(0.145, abs=1e-3)
    assert report["bus"] == {"profile": "fd", "auth": False, "bitrate": 1_000_000, "data_bitrate": 5_000_000}
    assert summary["slip_events"] == 0 and summary["internal_errors"] == 0 and not summary["rx_errors"]
    steady = residuals_between_switches(summary, statuses_of(frames), config, start_tick=settle_ticks(config))
    assert steady and max(steady) < 0.02, (len(steady), max(steady))
    unanswered = report["ticks"] + 1 - summary["ticks_served"]  # SYNCs (start-up's and one a tick) not handled
    handled = summary["setpoints_accepted"] + summary["setpoints_ignored"]
    assert report["setpoints"]["count"] - 4 * (unanswered + 1) <= handled <= report["setpoints"]["count"]
    assert report["setpoints"]["min_cone_margin"] >= MARGIN
    assert all(report["frames"].get(name, 0) == 0 for name in ("bad_crc", "bad_counter", "bad_dlc", "unknown"))


def test_every_frame_is_fd_and_decodes_with_cantools_and_the_setpoints_pass_the_safety_checks(fd_demo):
    _, report, _, frames = fd_demo
    assert frames and all(frame.is_fd and frame.bitrate_switch for frame in frames)
    ids = {frame.arbitration_id for frame in frames}
    assert SETPOINT_ALL in ids and WRENCH in ids
    assert not ids & {*CLASSIC_SETPOINTS, *CLASSIC_WRENCH}, "classic setpoint or wrench frames on the FD bus"
    mu = 0.4  # the paper's grasp
    setpoint_frames = wrenches = fingers_sent = 0
    mask = None  # the FingerMask of the tick's SETPOINT_ALL, which goes out before the tick's status frame
    for frame in frames:
        dbc = DBC.get_message_by_frame_id(frame.arbitration_id)
        values = dbc.decode(bytes(frame.data), decode_choices=False)  # cantools, strictly, every frame
        assert len(frame.data) == dbc.length
        if frame.arbitration_id == STATUS_ID and mask is not None:
            # every finger but those the tick's status names lost (a loaded machine can delay one)
            assert mask == 0b1111 & ~decode(frame.arbitration_id, frame.data).lost_fingers, mask
            mask = None
        if frame.arbitration_id == SETPOINT_ALL:
            setpoint_frames += 1
            mask = values["FingerMask"]
            fingers_sent += bin(mask).count("1")
            message = decode(frame.arbitration_id, frame.data)
            for node in message.forces():
                force = np.array([values[f"SetpointNormal_{node}"], values[f"SetpointTangent1_{node}"],
                                  values[f"SetpointTangent2_{node}"]])
                assert np.allclose(force, message.forces()[node])
                assert np.all(np.isfinite(force)) and force[0] <= 25.0 and np.all(np.abs(force[1:]) <= 25.0)
                assert mu * force[0] - np.hypot(force[1], force[2]) >= MARGIN - 1e-9, (node, force)
        elif frame.arbitration_id == WRENCH:
            wrenches += 1
            assert 1 <= values["Counter"] <= 240
    assert fingers_sent == report["setpoints"]["count"] and setpoint_frames >= 390
    assert wrenches >= 400


def test_counters_of_the_fd_frames_step_by_one(fd_demo):
    *_, frames = fd_demo
    setpoint_counters = [frame.data[2] for frame in frames if frame.arbitration_id == SETPOINT_ALL]
    assert all((b - a) % 256 == 1 for a, b in zip(setpoint_counters, setpoint_counters[1:]))
    syncs = [frame.data[0] for frame in frames if frame.arbitration_id == 0x080 and frame.data]
    wrench_counters = [frame.data[2] for frame in frames if frame.arbitration_id == WRENCH]
    assert wrench_counters == syncs[:len(wrench_counters)]  # each wrench carries the SYNC counter it answers
    assert set(wrench_counters) <= set(range(1, 241))


def test_an_fd_log_replays_and_cantools_decodes_it(fd_demo):
    paths, report, _, frames = fd_demo
    for path in paths:
        logged = read_log(path)
        assert any(frame.is_fd for frame in logged)
        result = replay(split_ticks(logged), ControllerConfig(fd=True))
        assert result.ticks == report["ticks"] and result.mismatches == 0, path.suffix
        assert result.setpoints_compared == report["setpoints"]["count"]
    assert "##" in paths[0].read_text().splitlines()[0]  # candump -L writes CAN FD frames with ##
    completed = subprocess.run([sys.executable, "-m", "cantools", "decode", dbc_path()], stdin=paths[0].open(),
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.count("SETPOINT_ALL(") == sum(frame.arbitration_id == SETPOINT_ALL for frame in frames)
    assert "SetpointNormal_4:" in completed.stdout and "WrenchTz:" in completed.stdout
    assert "Unknown" not in completed.stdout


def test_the_budget_accepts_4_fingers_at_1_khz_on_fd_and_refuses_it_on_classic():
    report, _, summary, _ = run_hand(200, ControllerConfig(fd=True, tick_hz=1000.0, max_iterations=1))
    assert report["bus_load"] == pytest.approx(0.571, abs=1e-3) and report["bus_load_warning"] is None
    assert summary["slip_events"] == 0
    channel = f"fd-test-{next(_channels)}"
    with can.Bus(interface="virtual", channel=channel) as sim_bus, \
            can.Bus(interface="virtual", channel=channel) as controller_bus, \
            FingerBusSimulator(sim_bus, _scenario()):
        with pytest.raises(BusLoadError, match="exceeds the bus"):
            start(controller_bus, ControllerConfig(tick_hz=1000.0))



# --- the command lines: python-can's --fd and --data-bitrate --------------------------------------

def _run(*argv, timeout=180):
    return subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=timeout)


def test_demo_fd_at_1_khz_runs_and_classic_at_1_khz_is_refused():
    completed = _run("controller", "demo", "--fd", "--tick-hz", "1000", "--duration", "0.5")
    assert completed.returncode == 0, completed.stderr
    assert "bus load 57.1% at CAN FD 1000000 / 5000000 bit/s" in completed.stderr
    assert "slips 0" in completed.stdout
    refused = _run("controller", "demo", "--tick-hz", "1000", "--duration", "0.5")
    assert refused.returncode == 2 and "exceeds the bus" in refused.stderr


@pytest.mark.parametrize("argv,named", [
    (("controller", "demo", "--data-bitrate", "5000000"), "--data-bitrate"),
    (("controller", "demo", "--fd", "--data-bitrate", "500000"), "data_bitrate"),
    (("controller", "demo", "--fd", "--data-bitrate", "0"), "--data-bitrate"),
    (("controller", "run", "-i", "virtual", "-c", "fd-cli", "--data-bitrate", "2000000"), "--data-bitrate"),
    (("firmware_sim", "run", "-i", "virtual", "-c", "fd-cli", "--data-bitrate", "2000000"), "--data-bitrate"),
])
def test_bad_fd_options_exit_2_with_one_line(argv, named):
    completed = _run(*argv)
    assert completed.returncode == 2 and named in completed.stderr, completed.stderr
    assert "Traceback" not in completed.stderr


def test_hand_protocol_budget_prints_the_table():
    completed = _run("hand_protocol", "budget")
    assert completed.returncode == 0
    assert "| 4 | 1000 Hz | 155.5% refused | 57.1% |" in completed.stdout
    assert completed.stdout.count("\n") == 8


# --- the port's E2E handling of the CAN FD wrench: late, duplicate, skipped, as for the classic halves ---

class _NoBus:
    def send(self, frame, timeout=None):
        pass


def _fd_frames(*messages):
    from hand_protocol import encode

    return [can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True)
            for frame_id, data in map(encode, messages)]


def _tick(port, sync_count, *messages):
    """One window: the SYNC of ``sync_count`` expected, then ``messages`` gathered."""
    from hand_protocol import Sync

    port.expect_answers_to(Sync(sync_count))
    return port.gathered(iter(_fd_frames(*messages)), [], port.drained([]))


def test_the_fd_wrench_is_late_duplicate_or_skipped_as_the_classic_halves_are():
    from controller.port import BusPort
    from hand_protocol import Wrench

    port = BusPort(_NoBus(), fd=True)
    assert _tick(port, 239, Wrench(239, 0, 0, 1.0, 0, 0, 0)).wrench[2] == pytest.approx(1.0)
    late = _tick(port, 240, Wrench(239, 0, 0, 9.0, 0, 0, 0), Wrench(240, 0, 0, 2.0, 0, 0, 0))
    assert late.wrench[2] == pytest.approx(2.0) and port.frames["duplicate"] == 1  # 239 again: a repeat
    wrapped = _tick(port, 1, Wrench(1, 0, 0, 3.0, 0, 0, 0))                        # 240 -> 1: in sequence
    assert wrapped.wrench[2] == pytest.approx(3.0) and port.frames["bad_counter"] == 0
    behind = _tick(port, 2, Wrench(240, 0, 0, 7.0, 0, 0, 0), Wrench(2, 0, 0, 4.0, 0, 0, 0))  # a delayed old one
    assert behind.wrench[2] == pytest.approx(4.0) and port.frames["late"] == 1  # (the repeat was a duplicate)
    skipped = _tick(port, 5, Wrench(5, 0, 0, 5.0, 0, 0, 0))                        # two SYNCs lost: within
    assert skipped.wrench[2] == pytest.approx(5.0) and port.frames["bad_counter"] == 0  # profile 5's window 7
    beyond = _tick(port, 14, Wrench(14, 0, 0, 5.5, 0, 0, 0))                       # 8 SYNCs lost: refused
    assert beyond.wrench is None and port.frames["bad_counter"] == 1
    assert _tick(port, 15, Wrench(15, 0, 0, 6.0, 0, 0, 0)).wrench[2] == pytest.approx(6.0)  # profile 5: no SYNC
    sixteen_late = _tick(port, 31, Wrench(15 + 16, 0, 0, 8.0, 0, 0, 0))           # the whole SYNC counter:
    assert sixteen_late.wrench is None                                             # 16 on is not "in sequence"


def test_port_sends_fd_frames_with_bit_rate_switching_only_in_the_fd_profile():
    from controller.port import BusPort
    from hand_protocol import Sync

    sent = []

    class Recording:
        def send(self, frame, timeout=None):
            sent.append(frame)

    BusPort(Recording(), fd=True).send(Sync(1))
    BusPort(Recording()).send(Sync(1))
    assert (sent[0].is_fd, sent[0].bitrate_switch) == (True, True)
    assert (sent[1].is_fd, sent[1].bitrate_switch) == (False, False)
