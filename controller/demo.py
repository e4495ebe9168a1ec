# `run` and `demo`: the controller on a bus from the command line, or with the finger bus in-process.
"""The controller's two ways to run.

``run`` takes its bus as python-can's tools do; without options or a
python-can configuration it uses SocketCAN ``vcan0``. ``demo`` starts a bus
peer (firmware_sim, found through the ``grasp_force.bus_peers`` entry
points, never imported by name) and the controller on python-can's
``virtual`` bus, which needs no CAN at all.
"""

from __future__ import annotations

import json
import os
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

import can

from hand_protocol import BusLoadError

from .config import ControllerConfig
from .loop import TickRecord
from .realtime import RealtimeOptions
from .report import plots, table
from .session import StartupError, run, start

PEER_GROUP = "grasp_force.bus_peers"
VCAN_HELP = ("SocketCAN vcan0 does not exist. Create it with\n"
             "    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0\n"
             "or pass bus options (-i/-c, e.g. -i pcan -c PCAN_USBBUS1). "
             "`python -m controller demo` needs no CAN at all.")


class ProgressLine:
    """A live line on stderr, at most every ``every_s`` s, counting ticks run
    (a skipped cycle is not a tick), and the last one always."""

    def __init__(self, ticks: int, every_s: float = 0.5):
        self.ticks = ticks
        self.every_s = every_s
        self.shown = 0.0
        self.done = 0

    def __call__(self, record: TickRecord) -> None:
        now = time.monotonic()
        self.done += 1
        if now - self.shown >= self.every_s or self.done == self.ticks:
            self.shown = now
            print(f"\rtick {self.done:>7}/{self.ticks}  iterations {record.iterations:>2}  "
                  f"faults 0x{record.faults:02X}  cost {record.cost:10.5f}  "
                  f"tick {1e6 * (record.sent - record.started):7.0f} µs", end="", file=sys.stderr, flush=True)


def load_peer(name: str = "firmware_sim"):
    """The bus peer's start function from the entry-point group."""
    for entry in entry_points(group=PEER_GROUP):
        if entry.name == name:
            return entry.load()
    raise StartupError(f"no bus peer {name!r} installed (entry points {PEER_GROUP!r})")


def default_bus_config(namespace) -> dict:
    """Bus options for ``run``: the command line's, else python-can's
    configuration, else SocketCAN vcan0."""
    if "interface" in namespace or "channel" in namespace or can.util.load_config().get("interface"):
        return {}
    return {"interface": "socketcan", "channel": "vcan0"}


def vcan_missing(config: dict) -> bool:
    """True when the default SocketCAN vcan0 is asked for and absent."""
    return config.get("channel") == "vcan0" and not os.path.exists("/sys/class/net/vcan0")


def execute(bus: can.BusABC, config: ControllerConfig, duration_s: float, report_path: str | None,
            plots_dir: str | None, realtime: RealtimeOptions, peer=None) -> int:
    """Start-up, tick, report; returns the exit code."""
    try:
        session = start(bus, config)
    except (StartupError, BusLoadError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    ticks = max(1, round(duration_s * config.tick_hz))
    print(f"controller: fingers {session.core.grasp.nodes}, {config.tick_hz:g} Hz, "
          f"K = {session.core.max_iterations}, bus load {session.bus_load:.1%} at {config.bitrate} bit/s"
          + (f" (warning: {session.load_warning})" if session.load_warning else ""), file=sys.stderr)
    report = run(session, ticks, realtime=realtime, progress=ProgressLine(ticks))
    print(file=sys.stderr)
    if peer is not None:
        peer.shutdown()
        report["peer"] = peer.summary()
    print(table(report))
    if peer is not None:
        summary = report["peer"]
        print(f"finger bus: ticks served {summary['ticks_served']}, slips {summary['slip_events']}, "
              f"object residual last {summary['last_residual']:.2e}, "
              f"faults injected {sum(summary['faults_injected'].values())}")
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=2))
        print(f"report: {report_path}")
    if plots_dir:
        for path in plots(session, plots_dir):
            print(f"plot: {path}")
    return 0


def demo(config: ControllerConfig, duration_s: float, report_path: str | None, plots_dir: str | None,
         scenario: str | None, realtime: RealtimeOptions) -> int:
    """The finger bus in-process and the controller on a virtual bus."""
    channel = f"grasp-demo-{os.getpid()}"
    with can.Bus(interface="virtual", channel=channel) as peer_bus, \
            can.Bus(interface="virtual", channel=channel) as bus:
        peer = load_peer()(peer_bus, scenario)
        try:
            return execute(bus, config, duration_s, report_path, plots_dir, realtime, peer)
        finally:
            peer.shutdown()
