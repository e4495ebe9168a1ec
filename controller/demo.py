# `run` and `demo`: the controller on a bus from the command line, or with the finger bus in-process.
"""The controller's two ways to run.

``run`` takes its bus as python-can's tools do
(:mod:`hand_protocol.bus_config`); without options or a python-can
configuration it uses SocketCAN ``vcan0``. ``demo`` starts a bus
peer, firmware_sim, never imported by name: with ``--peer thread`` found
through the ``grasp_force.bus_peers`` entry points and run in this
process, the controller with it on python-can's ``virtual`` bus, which
needs no CAN at all; with ``--peer process`` as ``python -m firmware_sim
run`` (:mod:`controller.peer_process`), both on a fresh ipcbus channel.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path
from typing import Callable, Sequence, TextIO

import can

from hand_protocol import BusLoadError
from hand_protocol.bus_config import BusChoice, run_identity
from hand_protocol.progress import LOG_EVERY_S, Progress
from hand_protocol.secoc import Keys

from .buslog import EXIT_LOG_INCOMPLETE, BusLog, BusLogError
from .config import ControllerConfig
from .loop import TickRecord
from .optim import GraspError
from .peer_process import PeerProcess, PeerProcessError
from .realtime import RealtimeOptions
from .report import plots, table
from .session import StartupError, join_note, run, start
from .stop_signals import StopOnSignals
from .tick_budget import not_fitting, retarget_note

PEER_GROUP = "grasp_force.bus_peers"
#: The finger bus's scenario of ``demo --arith m68k`` without --scenario: the paper's hand lifting its
#: object, the load stepping up 25 % twice and set down (docs/m68k.md), so that the retarget and its squeeze run on the CPU too.
M68K_SCENARIO = "paper_lift"


class ProgressLine(Progress):
    """The tick loop's progress on ``stream`` (default stderr), counting ticks
    run (a skipped cycle is not a tick) of ``ticks`` (None: a run until
    stopped), the last one always: a live line at most every ``every_s`` s
    on a terminal, else a line every ``log_every_s`` s
    (:class:`hand_protocol.progress.Progress`)."""

    def __init__(self, ticks: int | None, every_s: float = 0.5, log_every_s: float = LOG_EVERY_S,
                 stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic):
        super().__init__(every_s, log_every_s, stream, clock)
        self.ticks = ticks
        self.done = 0

    def __call__(self, record: TickRecord) -> None:
        self.done += 1
        if self.due() or self.done == self.ticks:
            of = "" if self.ticks is None else f"/{self.ticks}"
            self.show(f"tick {self.done:>7}{of}  iterations {record.iterations:>2}  "
                      f"faults 0x{record.faults:02X}  cost {record.cost:10.5f}  "
                      f"tick {1e6 * (record.sent - record.started):7.0f} µs")


def load_peer(name: str = "firmware_sim"):
    """The bus peer's start function from the entry-point group."""
    for entry in entry_points(group=PEER_GROUP):
        if entry.name == name:
            return entry.load()
    raise StartupError(f"no bus peer {name!r} installed (entry points {PEER_GROUP!r})")


def q_format_refusal(q_format: str, error: Exception) -> str:
    """The line for a Q format the fixed-point set-up cannot run in: a value
    it cannot hold, or too few fraction bits for the line search's shifts."""
    return f"--q-format {q_format}: the fixed-point tick cannot run in this format ({error})"


def execute(bus: can.BusABC, config: ControllerConfig, duration_s: float | None, report_path: str | None,
            plots_dir: str | None, realtime: RealtimeOptions, peer=None, *, log_paths: Sequence[str] = (),
            log_channel: str | None = None, keys: Keys | None = None, bus_summary: dict) -> int:
    """Start-up, tick for ``duration_s`` s (None: until SIGINT or SIGTERM),
    report, with every frame logged to ``log_paths`` (named ``log_channel``
    in the log) and, with ``config.auth``, secured under ``keys``; the report
    names the bus of ``bus_summary`` (interface, channel, bitrate, fd,
    data_bitrate: :meth:`BusChoice.summary`), when, where and by which
    version it ran. Returns the exit code."""
    identity = run_identity(bus_summary)
    try:
        log = BusLog(log_paths, log_channel, on_error=lambda line: print(f"warning: {line}", file=sys.stderr)) \
            if log_paths else None
    except BusLogError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        code = _start_and_tick(bus, config, duration_s, report_path, plots_dir, realtime, peer, log, keys, identity)
    finally:
        if log is not None:
            log.close()
            for file in log.files:
                if (problem := log.problem(file)) is None:
                    print(f"log: {file.path} ({file.written} frames)")
                else:
                    print(f"error: --log {file.path}: {problem}", file=sys.stderr)
    return EXIT_LOG_INCOMPLETE if code == 0 and log is not None and not log.complete else code


def _start_and_tick(bus: can.BusABC, config: ControllerConfig, duration_s: float | None, report_path: str | None,
                    plots_dir: str | None, realtime: RealtimeOptions, peer, log: BusLog | None,
                    keys: Keys | None, identity: dict) -> int:
    try:
        session = start(bus, config, log=log, keys=keys)
    except (GraspError, BusLoadError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except (ArithmeticError, ValueError) as error:
        if config.arith == "float":
            raise
        print(f"error: {q_format_refusal(config.q_format, error)}", file=sys.stderr)
        return 2
    ticks = None if duration_s is None else max(1, round(duration_s * config.tick_hz))
    bus_rate = (f"CAN FD {config.bitrate} / {config.data_bitrate} bit/s" if config.fd else f"{config.bitrate} bit/s") \
        + (", frames secured" if config.auth else "")
    progress = ProgressLine(ticks)
    with StopOnSignals() as stop:  # SIGINT/SIGTERM from the first line on: stop at a tick boundary, report, exit 0
        print(f"controller: fingers {session.core.grasp.nodes}, {config.tick_hz:g} Hz, "
              f"K = {session.core.max_iterations}, bus load {session.bus_load:.1%} at {bus_rate}"
              + (f" (warning: {session.load_warning})" if session.load_warning else ""), file=sys.stderr)
        if (over := not_fitting(session.core.budgets)) is not None:
            print(f"controller: warning: {over}", file=sys.stderr)
        if (note := retarget_note(session.core.budgets)) is not None:
            print(f"controller: {note}", file=sys.stderr)
        if (note := join_note(session.takeover["join"])) is not None:
            print(f"controller: warning: {note}", file=sys.stderr)
        report = run(session, math.inf if ticks is None else ticks, realtime=realtime, progress=progress, stop=stop)
    if log is not None:  # written out before the report says what the files hold
        log.close()
        report["log"] = log.summary()
    progress.end()
    # the bus as opened (bitrate None: the adapter's own), beside the rate the bus-load budget assumed
    report |= identity | {"bus": report["bus"] | identity["bus"] | {"budget_bitrate": config.bitrate}}
    if stop():
        print(f"controller: {stop.received} after {report['ticks']} ticks: safe state {config.safe_state}",
              file=sys.stderr)
    failure = None
    if peer is not None:
        peer.shutdown()
        try:
            report["peer"] = peer.summary()
        except PeerProcessError as error:  # the process peer died or left no summary: the report goes without
            failure = str(error)
    print(table(report))
    if "peer" in report:
        summary = report["peer"]
        settled = summary["after_startup"]
        print(f"finger bus: ticks served {summary['ticks_served']}, slips {summary['slip_events']}, "
              f"object residual last {summary['last_residual']:.2e}"
              + (f", after start-up largest {settled['max_residual']:.2e} and smallest applied cone margin "
                 f"{settled['min_cone_margin']:.3f} N over {settled['syncs']} SYNCs" if settled["syncs"] else "")
              + f", faults injected {sum(summary['faults_injected'].values())}")
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=2))
        print(f"report: {report_path}")
    if plots_dir:
        for path in plots(session, plots_dir):
            print(f"plot: {path}")
    if failure is not None:
        print(f"error: {failure}", file=sys.stderr)
        return 2
    return 0


def demo(config: ControllerConfig, duration_s: float, report_path: str | None, plots_dir: str | None,
         scenario: str | None, realtime: RealtimeOptions, log_paths: Sequence[str] = (),
         peer_kind: str = "thread", keys: Keys | None = None) -> int:
    """The finger bus and the controller on a bus of their own (a CAN FD
    one, with the peer in the FD profile too, for ``config.fd``; with
    ``config.auth`` both sides share ``keys``, a key file's, or else
    ephemeral ones made in memory):
    ``peer_kind`` "thread", in this process on a virtual bus, or "process",
    ``firmware_sim run`` as a second process on an ipcbus channel."""
    channel = f"grasp-demo-{os.getpid()}"
    keys = keys or (Keys.ephemeral() if config.auth else None)
    interface = "virtual" if peer_kind == "thread" else "ipcbus"
    bus_summary = BusChoice({"interface": interface, "channel": channel, "fd": config.fd, "bitrate": config.bitrate,
                             "data_bitrate": config.data_bitrate}, "demo").summary()

    def execute_with(bus: can.BusABC, peer) -> int:
        return execute(bus, config, duration_s, report_path, plots_dir, realtime, peer, log_paths=log_paths,
                       keys=keys, bus_summary=bus_summary)

    if peer_kind == "process":
        with can.Bus(interface="ipcbus", channel=channel, fd=config.fd) as bus, \
                PeerProcess(["-i", "ipcbus", "-c", channel], scenario, fd=config.fd, keys=keys) as peer:
            try:
                peer.start(bus)
            except PeerProcessError as error:
                print(f"error: {error}", file=sys.stderr)
                return 2
            return execute_with(bus, peer)
    profile = {"fd": True} if config.fd else {}
    if keys is not None:
        profile["keys"] = keys
    protocol = can.CanProtocol.CAN_FD if config.fd else can.CanProtocol.CAN_20
    with can.Bus(interface="virtual", channel=channel, protocol=protocol) as peer_bus, \
            can.Bus(interface="virtual", channel=channel, protocol=protocol) as bus:
        try:
            peer = load_peer()(peer_bus, scenario or (M68K_SCENARIO if config.arith.startswith("m68k") else None), **profile)
        except StartupError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        except ValueError as error:  # the peer's bad scenario (firmware_sim's ScenarioError is one)
            print(f"error: --scenario: {error}", file=sys.stderr)
            return 2
        try:
            return execute_with(bus, peer)
        finally:
            peer.shutdown()
