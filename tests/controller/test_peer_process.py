# demo and bench loop with the finger bus as its own process (`--peer process`): real processes on ipcbus.
"""The controller starts ``python -m firmware_sim run`` on a fresh ipcbus
channel and stops it; these tests run both as processes and look at the
channel from outside (:func:`firmware_sim.ipcbus.members`). Every wait below
bounds a failure only; nothing here depends on how fast the ticks ran."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from controller.cli import main
from controller.safety import Fault
from hand_protocol import ControllerStatus, DecodeError, decode
from firmware_sim.ipcbus import members
from firmware_sim.peer import start_peer
from tests.conftest import REPOSITORY

#: The run identity ``firmware_sim run`` adds to the simulator's summary (hand_protocol.bus_config.run_identity).
RUN_IDENTITY = {"bus", "started_utc", "host", "version"}
#: s a failing process gets before the test gives up on it (a bound, never a measurement).
BOUND_S = 120


def _demo(*options, **popen):
    return subprocess.Popen([sys.executable, "-m", "controller", "demo", "--peer", "process", *options],
                            cwd=REPOSITORY, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _wait_until(condition, what):
    deadline = time.monotonic() + BOUND_S
    while not condition():
        assert time.monotonic() < deadline, f"no {what} within {BOUND_S} s"
        time.sleep(0.05)


def _started(demo) -> None:
    """Wait for the demo's start-up line (the tick loop begins after it): its finger bus is on the bus then."""
    for line in demo.stderr:
        if line.startswith("controller: fingers"):
            return
    raise AssertionError(f"the demo ended before its tick loop (exit {demo.wait()})")


def _in_process_summary_keys() -> set:
    with can.Bus(interface="virtual", channel="peer-process-keys") as bus:
        peer = start_peer(bus)
        peer.shutdown()
        return set(peer.summary())


@pytest.mark.parametrize("profile", [[], ["--fd", "--auth"]], ids=["classic", "fd-auth"])
def test_demo_with_the_finger_bus_process_sends_valid_setpoints_and_reports_its_summary(tmp_path, profile):
    report_path = tmp_path / "report.json"
    demo = _demo(*profile, "--tick-hz", "100", "--duration", "1", "--report", str(report_path))
    out, err = demo.communicate(timeout=BOUND_S)
    assert demo.returncode == 0, err
    report = json.loads(report_path.read_text())
    channel = f"grasp-demo-{demo.pid}"
    assert report["bus"]["interface"] == "ipcbus" and report["bus"]["channel"] == channel
    assert report["ticks"] == 100 and report["setpoints"]["count"] > 0
    assert report["setpoints"]["min_cone_margin"] >= report["setpoints"]["cone_margin_required"] == 0.01
    peer = report["peer"]
    # the summary of firmware_sim run, a process of its own on the same channel: the in-process one's and its identity
    assert set(peer) == _in_process_summary_keys() | RUN_IDENTITY
    assert peer["bus"]["interface"] == "ipcbus" and peer["bus"]["channel"] == channel
    assert peer["setpoints_accepted"] > 0 and peer["slip_events"] == 0 and peer["internal_errors"] == 0
    settled = peer["after_startup"]
    assert settled["syncs"] > 0 and settled["max_residual"] <= 0.05 and settled["min_cone_margin"] > 0
    assert peer["auth"] == bool(profile) and peer["auth_rejected"] == 0
    assert all(report["frames"].get(kind, 0) == 0 for kind in ("bad_mac", "stale_freshness", "unauthenticated"))
    assert "finger bus: ticks served" in out and members(channel) == []  # the finger bus process is gone


def test_a_finger_bus_process_that_cannot_start_is_one_line_and_exit_2(tmp_path):
    demo = _demo("--scenario", str(tmp_path / "absent.json"), "--duration", "1")
    out, err = demo.communicate(timeout=BOUND_S)
    assert demo.returncode == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: the finger bus process ended at start-up (exit 2): --scenario") and "absent" in err
    assert members(f"grasp-demo-{demo.pid}") == []


def test_ctrl_c_ends_the_demo_in_its_safe_state_then_its_finger_bus_process(tmp_path):
    """SIGINT reaches the demo only (the finger bus runs in a process group of its own): the demo stops at a
    tick boundary, the finger bus still answering, then stops it and reports its summary."""
    report_path = tmp_path / "report.json"
    demo = _demo("--tick-hz", "50", "--duration", "300", "--report", str(report_path))
    _started(demo)
    channel = f"grasp-demo-{demo.pid}"
    assert len(members(channel)) == 2
    demo.send_signal(signal.SIGINT)
    out, err = demo.communicate(timeout=BOUND_S)
    assert demo.returncode == 0, err
    report = json.loads(report_path.read_text())
    assert report["stopped_by_signal"]["signal"] == "SIGINT" and report["peer"]["slip_events"] == 0
    assert "Traceback" not in err and members(channel) == []


def test_a_finger_bus_process_killed_during_the_run_is_one_error_line_after_the_report_and_exit_2(tmp_path):
    report_path = tmp_path / "report.json"
    demo = _demo("--tick-hz", "50", "--duration", "300", "--report", str(report_path))
    _started(demo)
    channel = f"grasp-demo-{demo.pid}"
    (finger_bus,) = [member.pid for member in members(channel) if member.pid != demo.pid]
    with can.Bus(interface="ipcbus", channel=channel) as watcher:
        os.kill(finger_bus, signal.SIGKILL)
        _wait_until(lambda: _faulted_status(watcher), "controller status frame with the silent fingers' fault")
    demo.send_signal(signal.SIGINT)
    out, err = demo.communicate(timeout=BOUND_S)
    assert demo.returncode == 2
    assert err.strip().splitlines()[-1].startswith(
        "error: the finger bus process died during the run (killed by SIGKILL)"), err
    assert "Traceback" not in err and "finger bus:" not in out
    report = json.loads(report_path.read_text())  # the controller's report, without the peer's
    assert "peer" not in report and report["faults"]["ticks_with"]  # the lost bus was seen as faults


def test_a_demo_killed_by_sigkill_takes_its_finger_bus_process_with_it():
    demo = _demo("--tick-hz", "50", "--duration", "300")
    _started(demo)
    channel = f"grasp-demo-{demo.pid}"
    (finger_bus,) = [member.pid for member in members(channel) if member.pid != demo.pid]
    demo.kill()
    demo.communicate(timeout=BOUND_S)
    _wait_until(lambda: members(channel) == [] and not _running(finger_bus), "end of the orphaned finger bus process")


def _faulted_status(watcher: can.BusABC) -> bool:
    """Whether a controller status frame waiting on ``watcher`` flags stale fingers."""
    while (frame := watcher.recv(0.0)) is not None:
        try:
            message = decode(frame.arbitration_id, frame.data)
        except DecodeError:
            continue
        if isinstance(message, ControllerStatus) and message.faults & Fault.STALE_NODE:
            return True
    return False


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, ended and not yet reaped by its new parent, is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def test_bench_loop_with_the_peer_process_reports_both_peers_against_one_empty_loop(tmp_path, capsys):
    out = tmp_path / "loop.json"
    assert main(["bench", "loop", "--peer", "process", "--profile", "1 kHz FD", "--duration", "0.2",
                 "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["bus"] == "virtual, in process; demo process: ipcbus, finger bus in a second process"
    entry = report["profiles"]["1 kHz FD"]
    assert "refused" not in entry
    for demo in ("demo", "demo_low_switch_interval", "demo_process"):
        assert entry[demo]["ticks"] == 200 and 0 <= entry[demo]["missed_frames"] <= 1, demo
        assert entry[demo]["frames"]["sent"] >= 200 and entry[demo]["frames"]["received"] > 0, demo
    allowed = 1.5 * entry["empty"]["overrun_rate"] + 0.002  # both against the same empty loop
    assert entry["goals"]["overrun_rate_allowed"] == entry["goals_process"]["overrun_rate_allowed"] == allowed
    assert entry["goals_process"]["overruns_met"] == (entry["demo_process"]["overrun_rate"] <= allowed)
    printed = capsys.readouterr().out
    assert "1 kHz FD        demo process" in printed and "1 kHz FD, demo process: overruns" in printed
    assert "1 kHz FD, demo process: tick p50 by stage" in printed
