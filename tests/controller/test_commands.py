# The controller's run and demo commands and real-time options.
import json
import struct
import subprocess
import sys

import pytest

from controller.cli import main
from controller.report import LATENCY_GROUPS

REPORT_KEYS = {"ticks", "tick_hz", "overruns", "missed_cycles", "latency_us", "iterations_histogram", "frames",
               "setpoints", "final_cost_gap", "faults", "bus_load", "cpu_budget", "realtime"}


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_demo_writes_a_report_and_plots(tmp_path, capsys):
    report_path = tmp_path / "report.json"
    assert main(["demo", "--duration", "0.6", "--report", str(report_path), "--plots", str(tmp_path / "plots")]) == 0
    report = json.loads(report_path.read_text())
    assert REPORT_KEYS <= set(report)
    assert report["ticks"] == 150 and report["tick_hz"] == 250.0
    for group in LATENCY_GROUPS:
        assert set(report["latency_us"][group]) == {"p50", "p99", "p999", "max"}
    latency = report["latency_us"]
    # the stages split the tick: start to SYNC sent to the last frame in, compute, setpoints sent
    assert latency["sync"]["max"] <= latency["receive"]["max"] and latency["wait"]["p50"] <= latency["receive"]["p50"]
    assert latency["send"]["p50"] <= latency["tick"]["p50"] and latency["first_tick_compute"] > 0
    assert report["setpoints"]["count"] > 0 and report["setpoints"]["min_cone_margin"] >= 0.01
    assert report["peer"]["ticks_served"] >= 150
    printed = capsys.readouterr()
    assert "latency µs" in printed.out and "tick" in printed.err
    for name in ("realtime.png",):
        width, height = _png_size(tmp_path / "plots" / name)
        assert width > 300 and height > 200 and (tmp_path / "plots" / name).stat().st_size > 10_000


def test_run_without_vcan0_says_how_to_create_it(monkeypatch, tmp_path, capsys):
    for variable in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no python-can config file of the user's
    monkeypatch.setattr("controller.cli.vcan_missing", lambda choice: True)
    assert main(["run", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "ip link add dev vcan0 type vcan" in err and "demo" in err


def test_run_refuses_a_tick_rate_the_bus_cannot_carry(capsys):
    """Four fingers at 2 kHz need 3.2 Mbit/s; a 1 Mbit/s bus cannot carry them."""
    import can

    from firmware_sim.peer import start_peer

    with can.Bus(interface="virtual", channel="refuse-load") as bus:
        peer = start_peer(bus)
        try:
            code = main(["run", "-i", "virtual", "-c", "refuse-load", "-b", "1000000", "--tick-hz", "2000",
                         "--duration", "0.1"])
        finally:
            peer.shutdown()
    assert code == 2 and "exceeds the bus" in capsys.readouterr().err


def test_realtime_options_apply_or_warn_and_are_undone():
    """In a child process: SCHED_FIFO and a pinned CPU must not leak into the
    test run (a FIFO qemu on one CPU starves its own I/O thread)."""
    probe = ("import os; from controller.realtime import RealtimeOptions, apply_realtime, release_realtime\n"
             "before = (os.sched_getscheduler(0), os.sched_getaffinity(0))\n"
             "options = RealtimeOptions(sched_fifo=10, cpus=(0,), mlock=True, gc_freeze=True)\n"
             "result = apply_realtime(options)\n"
             "release_realtime(options)\n"
             "assert set(result) == {'sched_fifo', 'cpu_affinity', 'mlock', 'gc_freeze'}, result\n"
             "assert all(v.startswith(('applied', 'refused')) for v in result.values()), result\n"
             "assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before\n")
    completed = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr


def test_demo_with_the_literal_projector(tmp_path):
    report_path = tmp_path / "literal.json"
    assert main(["demo", "--duration", "0.3", "--projector", "literal", "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["setpoints"]["count"] > 0 and abs(report["final_cost_gap"]) < 1e-6
