# System tests on a bus between processes: ipcbus always, natively; SocketCAN vcan0 where it exists or in the VM.
"""Each system test takes the ``bus`` fixture, parametrised over
:func:`buses`: ``ipcbus`` on a fresh channel of its own (natively, at full
rate, in every ``pytest`` run) and ``vcan0`` (a real SocketCAN, skipped where
there is none). The ``vcan0`` cases marked ``vcan`` are the subset that needs
the kernel's CAN stack, and the ones scripts/vcan-vm runs (``-m vcan``,
tests/test_vcan_vm.py); docs/testing.md says which and why."""
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from firmware_sim.ipcbus import members
from tests.conftest import REPOSITORY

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


RECEIVERS = Path("/proc/net/can/rcvlist_all")
#: The frame the test process sends last to the observers (an extended id the protocol never uses): once every
#: observer has taken it, each has handed everything before it to its writer. Left out when a log is read.
DRAINED_ID = 0x1FFFF7FE


def pytest_collection_modifyitems(config, items):
    if VCAN0.exists():
        return
    skip_vm = pytest.mark.skip(reason="no vcan0 here: these run inside scripts/vcan-vm (tests/test_vcan_vm.py)")
    skip = pytest.mark.skip(reason="no vcan0 here: this case runs on ipcbus natively, and on vcan0 where one exists")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip_vm)
        elif getattr(item, "callspec", None) and item.callspec.params.get("bus") == "vcan0":
            item.add_marker(skip)


def buses(vm: bool = False, ipcbus: bool = True) -> list:
    """The ``bus`` parameters: ipcbus (unless ``ipcbus`` is False), then vcan0, marked ``vcan`` (run in the VM)
    when ``vm``."""
    vcan0 = pytest.param("vcan0", id="vcan0", marks=[pytest.mark.vcan] if vm else [])
    return [*([pytest.param("ipcbus", id="ipcbus")] if ipcbus else []), vcan0]


@dataclass(frozen=True)
class SystemBus:
    """The bus of one system test: SocketCAN ``vcan0``, or an ipcbus channel of the test's own."""

    interface: str
    channel: str

    @property
    def options(self) -> list[str]:
        """The command lines' bus options (python-can's)."""
        return ["-i", self.interface, "-c", self.channel]

    @property
    def is_vcan0(self) -> bool:
        return self.interface == "socketcan"

    def open(self, fd: bool = False) -> can.BusABC:
        return can.Bus(interface=self.interface, channel=self.channel, fd=fd)

    def listeners(self):
        """What to compare against once a process has started: vcan0's receiving sockets (None where procfs does
        not list them), the channel's member pids on ipcbus."""
        if not self.is_vcan0:
            return {member.pid for member in members(self.channel)}
        try:
            lines = RECEIVERS.read_text().splitlines()
        except OSError:
            return None
        return sum(1 for line in lines if line.split()[:1] == ["vcan0"])

    def listening(self, process, before, what: str) -> None:
        """Wait until ``process`` is on the bus: one receiver on vcan0 more than ``before``, its pid a member of
        the ipcbus channel."""
        if before is None:
            time.sleep(TIMING.scaled(2.0))  # no rcvlist to watch: a pause, scaled
            return
        deadline = time.monotonic() + TIMING.ready_s
        while (self.listeners() <= before) if self.is_vcan0 else (process.pid not in self.listeners()):
            assert process.poll() is None, f"{what} exited with {process.returncode} before it listened on {self}"
            assert time.monotonic() < deadline, f"{what} not listening on {self} within {TIMING.ready_s:g} s"
            time.sleep(0.05)

    def observer(self, log: Path) -> subprocess.Popen:
        """The outside observer recording every frame to ``log`` (candump's .log format), waited for: candump
        on vcan0, ``python -m can.logger --fd`` on ipcbus."""
        before = self.listeners()
        if self.is_vcan0:
            command = ["candump", "-L", "vcan0"]
        else:
            command = [sys.executable, "-m", "can.logger", *self.options, "--fd", "-f", str(log)]
        process = subprocess.Popen(command, cwd=REPOSITORY, stdout=log.open("w") if self.is_vcan0 else
                                   subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            self.listening(process, before, "candump" if self.is_vcan0 else "the observer (can.logger)")
        except BaseException:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            raise
        return process

    def drained(self) -> None:
        """On a quiet bus, wait until the observers have taken what they were sent (ipcbus: a last frame from
        here, taken by every member, :data:`DRAINED_ID`); on vcan0 they get a pause."""
        if self.is_vcan0:
            time.sleep(TIMING.quiet_s)
            return
        with can.Bus(interface="ipcbus", channel=self.channel) as last:
            last.send(can.Message(arbitration_id=DRAINED_ID, is_extended_id=True))
            deadline = time.monotonic() + TIMING.stop_s
            while last.queued_bytes():
                assert time.monotonic() < deadline, f"the observers on {self} did not drain in {TIMING.stop_s:g} s"
                time.sleep(0.01)

    def __str__(self) -> str:
        return self.channel if self.is_vcan0 else f"ipcbus {self.channel}"


def read_log(path: Path) -> list[can.Message]:
    """The frames of a candump-format log, without the test's own :data:`DRAINED_ID`."""
    return [frame for frame in can.LogReader(str(path))
            if not (frame.arbitration_id == DRAINED_ID and frame.is_extended_id)]


@pytest.fixture
def bus(request):
    """The bus of the ``buses()`` parameter: vcan0, or a fresh ipcbus channel (unique per test and run)."""
    if request.param == "vcan0":
        return SystemBus("socketcan", "vcan0")
    return SystemBus("ipcbus", f"sys-{uuid.uuid4().hex[:16]}")


@pytest.fixture
def fd_bus(bus, request):
    """``bus`` able to carry CAN FD frames (vcan0: MTU 72 for the test, restored afterwards)."""
    if bus.is_vcan0:
        request.getfixturevalue("fd_vcan0")
    return bus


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
