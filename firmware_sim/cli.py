# `python -m firmware_sim run`: the finger bus as its own process on any python-can bus.
"""Command line of the simulator.

    python -m firmware_sim run [-i INTERFACE -c CHANNEL -b BITRATE ...] [--scenario FILE]
                               [--duration S] [--summary PATH] [--log FILE ...] [--fd --auth --key-file KEYS]
    python -m firmware_sim attack [-i INTERFACE -c CHANNEL ...] --scenario FILE [--duration S] [--summary PATH]
    python -m firmware_sim slcan [--scenario FILE] [--duration S] [--summary PATH]
    python -m firmware_sim bus [CHANNEL]

Bus options are python-can's own (``can.cli.add_bus_arguments``), so
``-i socketcan -c vcan0``, ``-i virtual``, python-can config files and
``CAN_INTERFACE`` / ``CAN_CHANNEL`` all work, resolved as the controller's
(:mod:`hand_protocol.bus_config`; default SocketCAN ``vcan0``); ``--fd`` (python-can's, with
``--data-bitrate``) runs the CAN FD bus profile. ``slcan`` serves the finger
bus behind a pseudo-terminal speaking slcan, for python-can's ``slcan``
interface (see :mod:`firmware_sim.slcan`). ``attack`` plays only the
scenario's ``attacks``, as a bus peer of its own (a third process beside
the controller and the finger bus), holding no key. ``bus`` lists the
channels of ipcbus (:mod:`firmware_sim.ipcbus`), or the members of one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import tty
from collections import Counter
from pathlib import Path
from typing import Callable, Sequence

import can
import can.cli

from hand_protocol.bus_load import DEFAULT_DATA_BITRATE
from hand_protocol.bus_config import VCAN_HELP, BusChoice, BusOpenError, resolve_bus, run_identity, vcan_missing
from hand_protocol.cli_types import (ArgumentParser, add_version, check_bus_numbers, positive_float, program_name,
                                     writable_file)
from hand_protocol.interrupt import report_interrupt, sigterm_interrupts
from hand_protocol.progress import Progress
from hand_protocol.secoc import load_key_file

from .attacker import BusAttacker
from .errors import ScenarioError
from .ipcbus import check_channel, members
from .scenario import DEFAULT_SCENARIO, load_scenario
from .simulator import FingerBusSimulator
from .slcan import SlcanAdapter

PROGRESS_PERIOD_S = 1.0


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=program_name("firmware_sim"), description="Simulated finger bus of a multi-fingered hand.",
                            epilog="exit status: 0 done, also run, slcan and attack stopped by SIGINT (Ctrl-C) or "
                                   "SIGTERM (the summary printed and written first); 2 bad input; 130 (SIGINT) or 143 "
                                   "(SIGTERM) when stopped before the bus is served")
    add_version(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="answer a controller on a CAN bus (options, else python-can's "
                                          "configuration, else SocketCAN vcan0: docs/buses.md)")
    can.cli.add_bus_arguments(run)
    run.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario JSON (default: the paper's)")
    run.add_argument("--duration", type=positive_float, default=None, help="stop after S seconds (default: Ctrl-C)")
    run.add_argument("--summary", type=writable_file, default=None, help="write the JSON summary here at the end")
    run.add_argument("--log", type=writable_file, action="append", metavar="FILE",
                     help="record every frame on the bus, as an observer on a second handle of the channel, through "
                          "python-can's writers (.log candump, .asc, .blf, .csv, .trc); repeat for several formats")
    run.add_argument("--auth", action="store_true",
                     help="with --fd: the force frames travel SecOC-secured under the keys of --key-file")
    run.add_argument("--key-file", metavar="KEYS.json",
                     help="with --auth: JSON of node name to 128-bit hex key, readable by its owner only; the "
                          "simulator keeps the keys of its fingers and of the wrench source")
    attack = commands.add_parser("attack", help="an attacker without keys on a CAN bus: the scenario's attacks")
    can.cli.add_bus_arguments(attack)
    attack.add_argument("--scenario", required=True, help="scenario JSON with attacks")
    attack.add_argument("--duration", type=positive_float, default=None, help="stop after S seconds (default: Ctrl-C)")
    attack.add_argument("--summary", type=writable_file, default=None, help="write the JSON summary here at the end")
    slcan = commands.add_parser("slcan", help="serve the finger bus as an slcan (Lawicel) adapter on a pty")
    slcan.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario JSON (default: the paper's)")
    slcan.add_argument("--duration", type=positive_float, default=None, help="stop after S seconds (default: Ctrl-C)")
    slcan.add_argument("--summary", type=writable_file, default=None, help="write the JSON summary here at the end")
    bus = commands.add_parser("bus", help="list the ipcbus channels, or the members of CHANNEL (pid, command line)")
    bus.add_argument("channel", nargs="?", metavar="CHANNEL", help="an ipcbus channel (default: list the channels)")
    return parser


def _progress(summary: dict) -> str:
    return (f"t={summary['duration_s']:7.1f} s  ticks {summary['ticks_served']:7d}  "
            f"setpoints {summary['setpoints_accepted']:7d}  slips {summary['slip_events']:3d}  "
            f"rx errors {sum(summary['rx_errors'].values()):4d}  "
            f"faults {sum(summary['faults_injected'].values()):4d}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the parser's epilog)."""
    try:
        with sigterm_interrupts():  # SIGTERM ends a run as Ctrl-C does: summary, then exit 0
            return _command(build_parser().parse_args(argv))
    except KeyboardInterrupt as interrupt:
        return report_interrupt(interrupt)


def _command(arguments: argparse.Namespace) -> int:
    if arguments.command == "bus":
        return _list_ipcbus(arguments.channel)
    try:
        scenario = load_scenario(arguments.scenario)
    except ScenarioError as error:
        print(f"error: --scenario: {error}", file=sys.stderr)
        return 2
    if arguments.command == "slcan":
        return _serve_slcan(scenario, arguments)
    try:
        check_bus_numbers(arguments)
        choice = resolve_bus(arguments)
        if vcan_missing(choice):
            print(VCAN_HELP, file=sys.stderr)
            return 2
        if choice.config.get("data_bitrate") is not None and not choice.fd:
            raise ValueError(f"--data-bitrate {choice.config['data_bitrate']}: the data phase is CAN FD's, "
                             "give --fd too")
        keys = _keys(arguments, choice.fd) if arguments.command == "run" else None
        bus = choice.open()
    except (ValueError, BusOpenError) as error:  # BusConfigError is a ValueError
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"firmware_sim: bus {choice.describe()}", file=sys.stderr)
    if arguments.command == "attack":
        with bus:
            return _attack(bus, scenario, arguments)
    with bus, contextlib.ExitStack() as cleanup:
        try:
            for path in arguments.log or []:
                _observe(choice, path, cleanup)
        except (ValueError, OSError, can.CanError, BusOpenError) as error:
            print(f"error: --log: {error}", file=sys.stderr)
            return 2
        profile = {"fd": True, "data_bitrate": choice.config.get("data_bitrate") or DEFAULT_DATA_BITRATE} \
            if choice.fd else {}
        try:
            simulator = FingerBusSimulator(bus, scenario, keys=keys, **profile)
        except ValueError as error:  # keys that do not cover the scenario's nodes
            print(f"error: --key-file: {error}", file=sys.stderr)
            return 2
        return _run(simulator, arguments.duration, arguments.summary, run_identity(choice.summary()))


def _keys(arguments: argparse.Namespace, fd: bool):
    """The keys of ``--key-file`` for ``--auth`` (None without); ValueError
    for a refused file or flags that do not go together."""
    if arguments.auth and not fd:
        raise ValueError("--auth needs --fd: a secured frame is longer than the 8 bytes of classic CAN")
    if arguments.key_file is not None and not arguments.auth:
        raise ValueError("--key-file: the keys serve --auth, which was not given")
    if arguments.auth and arguments.key_file is None:
        raise ValueError("--auth: give the keys with --key-file KEYS.json")
    return None if arguments.key_file is None else load_key_file(arguments.key_file)


def _list_ipcbus(channel: str | None) -> int:
    """Print this user's ipcbus channels and their member counts, or the members of ``channel``."""
    if channel is None:
        counts = Counter(member.channel for member in members())
        for name, count in sorted(counts.items()):
            print(f"{name}  {count} member{'s' * (count != 1)}")
        if not counts:
            print("no ipcbus channel is up")
        return 0
    try:
        check_channel(channel)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    found = members(channel)
    print(f"ipcbus channel {channel}: {len(found)} member{'s' * (len(found) != 1)}" if found else
          f"ipcbus channel {channel}: no member, the channel is down")
    for member in found:
        try:
            command = Path(f"/proc/{member.pid}/cmdline").read_bytes().rstrip(b"\0").replace(b"\0", b" ").decode(
                errors="replace")
        except OSError:
            command = "(process gone)"
        print(f"{member.pid:>8}  {command}")
    return 0


def _attack(bus: can.BusABC, scenario, arguments: argparse.Namespace) -> int:
    """The scenario's attacks on ``bus`` until ``--duration`` (or Ctrl-C); prints and writes the summary."""
    if not scenario.attacks:
        print(f"error: --scenario: {arguments.scenario} has no attacks", file=sys.stderr)
        return 2
    attacker = BusAttacker(scenario.attacks)
    started = time.monotonic()
    deadline = None if arguments.duration is None else started + arguments.duration
    try:
        while deadline is None or time.monotonic() < deadline:
            frame = bus.recv(timeout=0.05)
            if frame is None or frame.is_error_frame:
                continue
            for frame_id, data, _ in attacker.hear(frame.arbitration_id, frame.data, frame.is_fd,
                                                   time.monotonic() - started):
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=attacker.fd,
                                     bitrate_switch=attacker.fd))
    except KeyboardInterrupt:
        pass
    summary = {"attacks_sent": dict(attacker.sent), "secured_bus": attacker.secured, "fd": attacker.fd}
    print(json.dumps(summary, indent=2))
    if arguments.summary:
        Path(arguments.summary).write_text(json.dumps(summary, indent=2))
    return 0


def _observe(choice: BusChoice, path: str, cleanup: contextlib.ExitStack) -> None:
    """Write every frame on the bus to ``path``, from a second handle of the
    channel: both sides' frames in bus order, as candump sees them."""
    observer = cleanup.enter_context(choice.open())
    cleanup.callback(can.Notifier(observer, [can.Logger(path)]).stop)  # stopping it closes the file


def _serve_slcan(scenario, arguments) -> int:
    """The simulator on an in-process bus, bridged to a pty speaking slcan."""
    master, slave = os.openpty()
    tty.setraw(slave)
    print(f"slcan adapter on {os.ttyname(slave)}", flush=True)
    channel = f"slcan-{os.getpid()}"
    with can.Bus(interface="virtual", channel=channel) as sim_bus, \
            can.Bus(interface="virtual", channel=channel) as adapter_bus:
        adapter = SlcanAdapter(master, adapter_bus).start()
        simulator = FingerBusSimulator(sim_bus, scenario)
        try:
            return _run(simulator, arguments.duration, arguments.summary,
                        summary=lambda: simulator.summary() | {"slcan": adapter.summary()})
        finally:
            adapter.shutdown()
            os.close(slave)
            os.close(master)


def _run(simulator: FingerBusSimulator, duration: float | None, summary_path: str | None,
         identity: dict | None = None, summary: Callable[[], dict] | None = None) -> int:
    """Answer until ``duration`` s (or SIGINT, SIGTERM) with a progress line;
    print the summary (``summary``, default the simulator's: the slcan
    adapter's counts join it so), with the run's ``identity`` (bus, start,
    host, version: :func:`hand_protocol.bus_config.run_identity`), and write
    it to ``summary_path``."""
    identity = identity or {}
    summary = summary or simulator.summary
    progress = Progress(PROGRESS_PERIOD_S)
    deadline = None if duration is None else time.monotonic() + duration
    try:
        try:
            simulator.start()
            while deadline is None or time.monotonic() < deadline:
                time.sleep(PROGRESS_PERIOD_S if deadline is None else
                           max(0.0, min(PROGRESS_PERIOD_S, deadline - time.monotonic())))
                if progress.due():
                    progress.show(_progress(summary()))
        finally:  # also after a signal inside start(), whose thread may already answer
            simulator.shutdown()
    except KeyboardInterrupt:  # SIGINT, or SIGTERM (main()): the normal end of a run without --duration
        pass
    final = summary() | identity
    progress.show(_progress(final))
    progress.end()
    text = json.dumps(final, indent=2)
    print(text)
    if summary_path:
        Path(summary_path).write_text(text)
    return 0
