# Live viewers on this protocol: cantools monitor and can.viewer on a terminal, fed by firmware_sim (slcan, ipcbus).
import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
import uuid

import pytest

from hand_protocol import dbc_path
from tests.conftest import REPOSITORY

ESCAPES = re.compile(rb"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][A-Z0-9]|\x1b[=>]")


@pytest.fixture
def slcan_port():
    """firmware_sim serving the finger bus as an slcan adapter; yields its pty."""
    adapter = subprocess.Popen([sys.executable, "-m", "firmware_sim", "slcan", "--duration", "60"],
                               cwd=REPOSITORY, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = adapter.stdout.readline()
        assert line.startswith("slcan adapter on /dev/"), line
        yield line.split()[-1]
    finally:
        adapter.terminate()
        adapter.wait(timeout=30)


def screen_of(command: list[str], wanted: bytes, timeout_s: float = 60.0) -> str:
    """Run a curses program on a 40 x 160 pseudo-terminal until its screen
    shows ``wanted`` (or the timeout), press q, and return what it drew."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))
    process = subprocess.Popen(command, cwd=REPOSITORY, stdin=slave, stdout=slave, stderr=slave,
                               env=dict(os.environ, TERM="xterm"), start_new_session=True)
    os.close(slave)
    screen = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and wanted not in ESCAPES.sub(b"", screen):
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    screen += os.read(master, 65536)
                except OSError:
                    break
        os.write(master, b"q")
        process.wait(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        os.close(master)
    return ESCAPES.sub(b"", screen).decode(errors="replace")


def test_cantools_monitor_decodes_the_finger_bus_with_the_shipped_dbc(slcan_port):
    screen = screen_of([sys.executable, "-m", "cantools", "monitor", str(dbc_path()), "-i", "slcan",
                        "-c", slcan_port, "-b", "1000000"], b"WRENCH_HEARTBEAT")
    assert "FINGER_1_HEARTBEAT" in screen and "WRENCH_HEARTBEAT" in screen, screen[-2000:]
    assert "Traceback" not in screen


def test_can_viewer_shows_the_heartbeat_ids(slcan_port):
    screen = screen_of([sys.executable, "-m", "can.viewer", "-i", "slcan", "-c", slcan_port, "-b", "1000000"],
                       b"0x709")
    assert "0x701" in screen and "0x709" in screen, screen[-2000:]  # fingers 1.. and the wrench source
    assert "Traceback" not in screen


def test_can_viewer_on_ipcbus_shows_the_heartbeats_of_a_finger_bus_process():
    """``python -m can.viewer -i ipcbus`` finds the interface by its entry point and shows another process's frames."""
    channel = f"viewer-{uuid.uuid4().hex[:16]}"
    simulator = subprocess.Popen([sys.executable, "-m", "firmware_sim", "run", "-i", "ipcbus", "-c", channel,
                                  "--duration", "120"], cwd=REPOSITORY, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
    try:
        screen = screen_of([sys.executable, "-m", "can.viewer", "-i", "ipcbus", "-c", channel], b"0x709")
    finally:
        simulator.terminate()
        simulator.wait(timeout=30)
    assert "0x701" in screen and "0x709" in screen, screen[-2000:]
    assert "Traceback" not in screen
