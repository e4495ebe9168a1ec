# System tests on a real SocketCAN vcan0: run natively where vcan0 exists, else inside scripts/vcan-vm.
import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

VCAN0 = Path("/sys/class/net/vcan0")
#: CAN FD frames need an FD-capable vcan0 (``ip link set vcan0 mtu 72``); classic CAN's MTU is 16.
FD_MTU = 72
MTU = VCAN0 / "mtu"


@dataclass(frozen=True)
class VcanTiming:
    """The vcan tests' rates and waits for a machine ``slowdown`` times
    slower than native (scripts/vcan-vm measures it at boot and exports it
    as VCAN_VM_SLOWDOWN; 1 on a native vcan0, where today's rates hold).

    tick_hz: the native 50 Hz divided by the slowdown, never below
    MIN_TICK_HZ, what TCG sustains (on a 2-CPU host at slowdown ~18, 10 Hz
    overran every tick and most ticks ran no iteration; 5 Hz overruns about
    one tick in four and iterates in nearly all); ticks: SECONDS of them, at
    least MIN_TICKS (the fault run's bad frames need 21 ticks). Every window
    and timeout (s) is its native value times the slowdown; all but
    ``quiet_s`` (a pause) bound a failure and cost nothing when the answer
    comes. No assertion depends on how fast the ticks ran.
    """

    NATIVE_TICK_HZ = 50
    MIN_TICK_HZ = 5
    SECONDS = 4.0
    MIN_TICKS = 50

    slowdown: float = 1.0

    @classmethod
    def from_environment(cls) -> "VcanTiming":
        """From VCAN_VM_SLOWDOWN (unset: 1; below 1 counts as 1)."""
        text = os.environ.get("VCAN_VM_SLOWDOWN", "1")
        try:
            slowdown = float(text)
        except ValueError:
            raise ValueError(f"VCAN_VM_SLOWDOWN must be a number, got {text!r}") from None
        if not math.isfinite(slowdown):
            raise ValueError(f"VCAN_VM_SLOWDOWN must be finite, got {text!r}")
        return cls(max(1.0, slowdown))

    @property
    def tick_hz(self) -> int:
        return max(self.MIN_TICK_HZ, round(self.NATIVE_TICK_HZ / self.slowdown))

    @property
    def ticks(self) -> int:
        return max(self.MIN_TICKS, round(self.tick_hz * self.SECONDS))

    @property
    def duration_s(self) -> float:
        """The controller's --duration: ``ticks`` at ``tick_hz``."""
        return self.ticks / self.tick_hz

    def scaled(self, native_s: float) -> float:
        """A window or timeout of ``native_s`` s on a native vcan0, here."""
        return native_s * self.slowdown

    @property
    def geometry_timeout_s(self) -> float:
        return self.scaled(5.0)

    @property
    def wrench_timeout_s(self) -> float:
        return self.scaled(1.0)

    @property
    def ready_s(self) -> float:
        """Wait for a listener's socket, the simulator's heartbeat, the controller's first status frame."""
        return self.scaled(10.0)

    @property
    def process_s(self) -> float:
        """Timeout of the controller process (start-up, the run, the report) and of anything waiting on it."""
        return self.scaled(self.duration_s + 20.0)

    @property
    def decode_s(self) -> float:
        """Timeout of ``cantools decode`` over the candump log."""
        return self.scaled(30.0)

    @property
    def stop_s(self) -> float:
        """Wait for a process to exit after SIGINT."""
        return self.scaled(10.0)

    @property
    def quiet_s(self) -> float:
        """On a quiet bus, the observers catch up with what they were sent before they are stopped."""
        return self.scaled(0.25)

    def describe(self) -> str:
        return (f"slowdown {self.slowdown:g}: {self.ticks} ticks at {self.tick_hz} Hz ({self.duration_s:g} s); "
                f"geometry timeout {self.geometry_timeout_s:g} s, wrench timeout {self.wrench_timeout_s:g} s, "
                f"ready waits {self.ready_s:g} s, controller timeout {self.process_s:g} s, "
                f"decode timeout {self.decode_s:g} s, stop waits {self.stop_s:g} s, quiet {self.quiet_s:g} s")


TIMING = VcanTiming.from_environment()


def pytest_collection_modifyitems(config, items):
    if VCAN0.exists():
        return
    skip = pytest.mark.skip(reason="no vcan0 here: these run inside scripts/vcan-vm (tests/test_vcan_vm.py)")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if VCAN0.exists():
        terminalreporter.write_line(f"vcan timing: {TIMING.describe()}")


@pytest.fixture
def out_dir(tmp_path):
    """Where logs go: the VM's writable share when inside it, else tmp_path."""
    shared = os.environ.get("VCAN_VM_OUT")
    if shared:
        path = Path(shared) / tmp_path.name
        path.mkdir(parents=True, exist_ok=True)
        return path
    return tmp_path


@pytest.fixture
def fd_vcan0():
    """vcan0 able to carry CAN FD frames (``ip link set vcan0 mtu 72``, the
    link down for the change), its MTU restored afterwards."""
    before = int(MTU.read_text())
    if before != FD_MTU:
        _set_mtu(FD_MTU)
    yield
    if before != FD_MTU:
        _set_mtu(before)


def _set_mtu(mtu: int) -> None:
    for command in (["ip", "link", "set", "vcan0", "down"], ["ip", "link", "set", "vcan0", "mtu", str(mtu)],
                    ["ip", "link", "set", "vcan0", "up"]):
        completed = subprocess.run(command, capture_output=True, text=True, timeout=30)
        if completed.returncode != 0:
            pytest.skip(f"LOUD SKIP: cannot make vcan0 CAN FD ({' '.join(command)}: {completed.stderr.strip()}); "
                        f"run `sudo ip link set vcan0 down && sudo ip link set vcan0 mtu 72 && "
                        f"sudo ip link set vcan0 up` first")
    assert int(MTU.read_text()) == mtu
