# `controller run --log` onto a full disk (/dev/full) as a process: the run goes on, exits 3, one line says what the log misses.
import json
import os
import signal
import subprocess
import sys
import uuid

import can
import pytest

from controller.buslog import EXIT_LOG_INCOMPLETE
from tests.conftest import REPOSITORY
from tests.system.conftest import TIMING, SystemBus
from tests.system.test_vcan import FINGERS, KERNEL, _answering, _start, _stop

pytestmark = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs Linux's /dev/full")


def test_run_logging_to_a_full_disk_exits_3_with_one_line_and_never_says_the_log_was_written(tmp_path):
    bus = SystemBus("ipcbus", f"sys-{uuid.uuid4().hex[:16]}")
    full, good, report_path = tmp_path / "full.log", tmp_path / "good.log", tmp_path / "report.json"
    full.symlink_to("/dev/full")
    simulator = None
    try:
        with bus.open() as watcher:
            simulator = _start(["-m", "firmware_sim", "run", *bus.options], (tmp_path / "sim.txt").open("w"))
            _answering(watcher, simulator, "firmware_sim")
        controller = subprocess.run([sys.executable, "-m", "controller", "run", *bus.options, *KERNEL,
                                     "--duration", "0.5", "--fingers", str(FINGERS),
                                     "--geometry-timeout", repr(TIMING.geometry_timeout_s),
                                     "--wrench-timeout", repr(TIMING.wrench_timeout_s),
                                     "--log", str(full), "--log", str(good), "--report", str(report_path)],
                                    cwd=REPOSITORY, capture_output=True, text=True, timeout=TIMING.process_s)
        _stop(simulator)
    finally:
        if simulator is not None and simulator.poll() is None:
            os.killpg(simulator.pid, signal.SIGKILL)
            simulator.wait()
    output = controller.stdout + controller.stderr
    assert controller.returncode == EXIT_LOG_INCOMPLETE == 3, output
    assert "Traceback" not in output and f"log: {full}" not in output
    report = json.loads(report_path.read_text())
    written = len(list(can.LogReader(good)))
    assert report["ticks"] == 125 and report["log"]["complete"] is False and report["log"]["dropped"] == 0
    assert report["log"]["files"] == [
        {"path": str(full), "frames": report["log"]["files"][0]["frames"], "error": "No space left on device"},
        {"path": str(good), "frames": written, "error": None}]
    assert report["log"]["frames"] == written > 125 * FINGERS
    errors = [line for line in controller.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: --log {full}: No space left on device; the file holds at most "
                      f"{report['log']['files'][0]['frames']} of {written} frames"]
    assert f"warning: --log {full}: No space left on device; the run goes on without this file" in controller.stderr
    assert f"log: {good} ({written} frames)" in controller.stdout.splitlines()
