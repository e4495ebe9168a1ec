# A real adapter without hardware: python-can's slcan interface against firmware_sim serving a pty as an slcan adapter.
"""The controller at the default 250 Hz over slcan, as two processes.

Needs no vcan0 (not marked vcan): the bus is the simulator's in-process
one, behind a pseudo-terminal. Every bound here is a hang bound, far above
what a run takes: a run that deadlocks never ends, so the bounds decide
nothing else. No assertion depends on how fast the ticks ran: on a loaded
machine python-can's reader (one byte per read call) falls behind at
250 Hz, the adapter drops what overflows its outbox and the controller
counts late and missing frames and holds its grasp; it must still finish,
stop on SIGINT and send only valid setpoints.
"""

import json
import math
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import can
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.port import SEND_TIMEOUT_S
from hand_protocol import GeometryAssembler, GeometryPage, database, decode
from tests.conftest import REPOSITORY

TICK_HZ = 250
SECONDS = 10
FINGERS = 4
LIMITS = ControllerConfig()  # the cone margin and force limits the run uses (the defaults)
#: A 10 s run takes about 22 s on a 2-core machine with a load of 12 (start-up 3 s, the ticks that
#: overran late); a deadlocked one never ends.
RUN_BOUND_S = 120.0
#: SIGINT to exit took 0.5 s (0.8 s with the adapter frozen) there; a blocked write never returns.
STOP_BOUND_S = 15.0
#: How long to wait for the controller's first lines (start-up compiles nothing: numba's cache is warm).
START_BOUND_S = 60.0
#: A tick of a run whose adapter stopped reading: each of its sends (SYNC, 4 setpoints, status) waits
#: SEND_TIMEOUT_S for the serial line to take bytes, and only a full line makes a tick this long.
STALLED_TICK_US = 5 * SEND_TIMEOUT_S * 1e6


def _default_sigint() -> None:
    """A child whose SIGINT raises KeyboardInterrupt even when this process ignores SIGINT (a
    background job of a non-interactive shell), so that SIGINT stops it with its summary."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _serve_slcan(summary_path):
    """``python -m firmware_sim slcan`` and its pty's path."""
    adapter = subprocess.Popen([sys.executable, "-m", "firmware_sim", "slcan", "--summary", str(summary_path)],
                               cwd=REPOSITORY, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                               preexec_fn=_default_sigint)
    line = adapter.stdout.readline()
    assert line.startswith("slcan adapter on /dev/"), line
    return adapter, line.split()[-1]


def _stop(adapter) -> None:
    adapter.send_signal(signal.SIGCONT)
    adapter.send_signal(signal.SIGINT)
    try:
        adapter.wait(timeout=30)
    except subprocess.TimeoutExpired:
        adapter.kill()
        adapter.wait()


def _run_arguments(port, duration_s, *extra):
    return [sys.executable, "-m", "controller", "run", "-i", "slcan", "-c", port, "-b", "1000000",
            "--tick-hz", str(TICK_HZ), "--duration", str(duration_s), "--fingers", str(FINGERS), *extra]


def _check_setpoints(log_path) -> int:
    """Every setpoint in the controller's log, decoded by cantools from the
    DBC, finite, inside its finger's friction cone (mu from the geometry
    pages in the same log) by the margin, and within the force limits;
    returns how many."""
    setpoint_messages = {database().get_message_by_name(f"FINGER_{node}_SETPOINT").frame_id: node
                         for node in range(1, FINGERS + 1)}
    assembler, mu, checked = GeometryAssembler(), {}, 0
    for frame in can.LogReader(str(log_path)):
        node = setpoint_messages.get(frame.arbitration_id)
        if node is None:
            message = decode(frame.arbitration_id, frame.data)
            if isinstance(message, GeometryPage) and (geometry := assembler.add(message)) is not None:
                mu[geometry.node] = geometry.mu
            continue
        signals = database().decode_message(frame.arbitration_id, frame.data)
        force = np.array([signals["SetpointNormal"], signals["SetpointTangent1"], signals["SetpointTangent2"]])
        assert np.all(np.isfinite(force)), (node, force)
        margin = mu[node] * force[0] - math.hypot(force[1], force[2])
        assert margin >= LIMITS.cone_margin_n - 1e-9, (node, force, margin)
        assert force[0] <= LIMITS.max_normal_n and np.all(np.abs(force[1:]) <= LIMITS.max_tangential_n), (node, force)
        checked += 1
    return checked


def test_a_250_hz_run_over_slcan_finishes_with_every_setpoint_valid(tmp_path):
    adapter, port = _serve_slcan(tmp_path / "sim.json")
    try:
        controller = subprocess.run(_run_arguments(port, SECONDS, "--report", str(tmp_path / "report.json"),
                                                   "--log", str(tmp_path / "run.log")),
                                    cwd=REPOSITORY, capture_output=True, text=True, timeout=RUN_BOUND_S)
    finally:
        _stop(adapter)
    assert controller.returncode == 0 and "Traceback" not in controller.stderr, controller.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    slcan = json.loads((tmp_path / "sim.json").read_text())["slcan"]
    # skipped cycles are not ticks: the run has all its ticks however late they ran
    assert report["ticks"] == TICK_HZ * SECONDS and report["fingers"] == list(range(1, FINGERS + 1))
    # lines reach the controller whole or not at all: dropped ones show as missing or late frames
    # and as counter jumps, never as a torn frame
    assert {key: report["frames"][key] for key in ("bad_crc", "bad_dlc", "unknown", "undecodable")} == \
        {"bad_crc": 0, "bad_dlc": 0, "unknown": 0, "undecodable": 0}
    # (a starved link's stale fingers may leave a sub-grasp that cannot balance, or a setpoint that fails its
    # check, for a tick: both are held safely, which is what the log check below holds every sent force to)
    setpoints = report["setpoints"]
    assert setpoints["count"] > 0 and setpoints["min_cone_margin"] >= setpoints["cone_margin_required"]
    assert _check_setpoints(tmp_path / "run.log") == setpoints["count"]
    # every command the controller wrote was whole (no send gave up half-way through a line); the
    # adapter put no more frames on the bus than the controller wrote (those it counted sent, and any
    # whose write pyserial reported late)
    assert slcan["bad_commands"] == 0
    assert slcan["frames_to_bus"] <= report["frames"]["sent"] + report["bus_errors"]


class _Lines:
    """A process's stream read line by line on a thread, so that waiting for a line is bounded."""

    def __init__(self, stream):
        self.read: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self._queue.put(line)
        self._queue.put(None)  # the end

    def until(self, found, bound_s: float) -> None:
        """Read until ``found(line)``; fails after ``bound_s`` s or at the end of the stream."""
        deadline = time.monotonic() + bound_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self._queue.get(timeout=remaining)
            except queue.Empty:
                break
            if line is None:
                pytest.fail("the controller ended first:\n" + "".join(self.read))
            self.read.append(line)
            if found(line):
                return
        pytest.fail(f"no such line within {bound_s:g} s:\n" + "".join(self.read))

    def all(self, bound_s: float) -> str:
        """Everything the stream carried, once it ends (within ``bound_s`` s)."""
        deadline = time.monotonic() + bound_s
        while (line := self._queue.get(timeout=max(0.0, deadline - time.monotonic()))) is not None:
            self.read.append(line)
        return "".join(self.read)


def _tick_us(line: str) -> float:
    """The tick time of a progress line (µs), 0 for any other line."""
    match = re.search(r"tick +(\d+) µs$", line.rstrip())
    return float(match.group(1)) if match else 0.0


@pytest.mark.parametrize("frozen", [False, True], ids=["adapter-running", "adapter-frozen"])
def test_sigint_ends_a_250_hz_run_over_slcan_within_a_bound(tmp_path, frozen):
    """SIGINT mid-run: the controller stops at the next tick boundary,
    writes its report and exits 0 without a traceback. With the adapter
    frozen (SIGSTOP) the pty fills and stays full, so every send meets a
    line that takes nothing: each is a counted bus error after
    SEND_TIMEOUT_S instead of a write that never returns, and closing the
    bus (slcan writes its close command) is given up after a bound."""
    adapter, port = _serve_slcan(tmp_path / "sim.json")
    controller = subprocess.Popen(_run_arguments(port, 120, "--report", str(tmp_path / "report.json")),
                                  cwd=REPOSITORY, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        lines = _Lines(controller.stderr)
        lines.until(lambda line: line.startswith("controller: fingers"), START_BOUND_S)
        if frozen:
            adapter.send_signal(signal.SIGSTOP)
        # a progress line (one every 5 s): the loop is ticking, and with the adapter frozen, has stalled
        lines.until(lambda line: _tick_us(line) >= (STALLED_TICK_US if frozen else 1), START_BOUND_S)
        controller.send_signal(signal.SIGINT)
        controller.wait(timeout=STOP_BOUND_S)
        stderr = lines.all(STOP_BOUND_S)
    finally:
        controller.kill()
        controller.wait()
        _stop(adapter)
    assert controller.returncode == 0 and "Traceback" not in stderr, stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stopped_by_signal"]["signal"] == "SIGINT"
    assert f"SIGINT after {report['ticks']} ticks" in stderr
    if frozen:
        assert report["bus_errors"] > 0  # the sends met the full line and gave up
