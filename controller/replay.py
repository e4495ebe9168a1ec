# Replay of a logged run: every tick's logged inputs through ControllerCore, no bus and no clock.
"""Reproduce the setpoints of a recorded run offline.

A log written by ``--log`` (:mod:`controller.buslog`) holds the frames in
the order the controller handled them. Each tick is SYNC, the frames it
gathered, its setpoints and its ControllerStatus; the frames between a
status and the next SYNC are the next tick's drained (late and
asynchronous) frames. The replay feeds the same frames through the same
:class:`~controller.port.BusPort` decoding (so CRC, counter and duplicate
verdicts repeat) into a :class:`~controller.core.ControllerCore` built as at
start-up, runs as many iterations of (17) as the logged status reports,
finishes a regrasp on the tick the log says it finished, and compares the
setpoints with the logged ones. Directions come from the log where its
format keeps them, else from the DBC's senders (the controller's own ids).
"""

from __future__ import annotations

import concurrent.futures
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import can
import numpy as np

from hand_protocol import AllSetpoints, ControllerStatus, DecodeError, ForceSetpoint, Sync, database, decode
from hand_protocol.secoc import Keys, SecOC

from .config import ControllerConfig
from .port import BusPort, TickInputs
from .safety import Fault, wire_resolution_n
from .session import prepare_core

#: The replay's look-ahead (epochs of 256 values) for each link's first secured frame: its verifier starts at
#: freshness 0, the run at its key file's stored values; 4096 epochs find a start up to 1 048 576 values in
#: (up to 4096 CMACs once per link; a false match about 1e-6 per link at 32-bit MACs).
REPLAY_FIRST_EPOCHS = 4096
#: Fault bits that the loop, not the core, sets (a failed send).
LOOP_FAULTS = Fault.BUS_ERROR


class ReplayError(ValueError):
    """The file is not a readable log of a controller run of this protocol."""


@dataclass
class LoggedTick:
    """One tick as logged: its SYNC, drained and gathered frames (received),
    the setpoints sent (node -> (3,) N) and the status frame (None if lost)."""

    sync: Sync = field(default_factory=Sync)
    drained: list[can.Message] = field(default_factory=list)
    gathered: list[can.Message] = field(default_factory=list)
    setpoints: dict[int, np.ndarray] = field(default_factory=dict)
    status: ControllerStatus | None = None


@dataclass
class LoggedRun:
    """Start-up frames before and after its SYNC, then the ticks; secured:
    the run's frames were SecOC-secured (``--auth``)."""

    first_sync: Sync = field(default_factory=Sync)
    startup: list[can.Message] = field(default_factory=list)
    after_sync: list[can.Message] = field(default_factory=list)
    ticks: list[LoggedTick] = field(default_factory=list)
    secured: bool = False


class LoggedRegrasps(concurrent.futures.Executor):
    """Runs a regrasp when the log says it was done: at once while
    ``finished`` is True, else when :meth:`finish` is called."""

    def __init__(self):
        self.finished = True
        self._pending: list[tuple[concurrent.futures.Future, Callable]] = []

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._pending.append((future, lambda: fn(*args, **kwargs)))
        if self.finished:
            self.finish()
        return future

    def finish(self) -> None:
        """Run every pending regrasp that was not cancelled."""
        pending, self._pending = self._pending, []
        for future, work in pending:
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(work())
                except Exception as error:  # the live worker's failure, reproduced
                    future.set_exception(error)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._pending = []


def controller_ids() -> frozenset[int]:
    """Frame ids the controller sends (the DBC's senders)."""
    return frozenset(message.frame_id for message in database().messages if "CONTROLLER" in message.senders)


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a log file in file order (any can.LogReader format)."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError("no such file")
    try:
        with can.LogReader(path) as reader:
            return list(reader)
    except Exception as error:  # python-can's unknown format, or a reader's parse error on a file that is not a log
        raise ReplayError(f"not a readable CAN log: {error}") from None


def split_ticks(frames: Iterable[can.Message]) -> LoggedRun:
    """The run's start-up and ticks, from frames in the order handled."""
    frames = list(frames)
    has_direction = any(not frame.is_rx for frame in frames)
    sent_ids = controller_ids()
    run = LoggedRun()
    received = run.startup  # where the next received frame goes
    syncs = 0
    for frame in frames:
        sent = (not frame.is_rx) if has_direction else frame.arbitration_id in sent_ids
        run.secured |= SecOC.is_secured(frame.arbitration_id)
        if not sent:
            received.append(frame)
            continue
        try:
            message = decode(*SecOC.strip(frame.arbitration_id, bytes(frame.data)), extended=frame.is_extended_id,
                             remote=frame.is_remote_frame)  # a sent secured frame: the authentic one inside
        except DecodeError:
            continue  # a foreign frame on the controller's ids
        if isinstance(message, Sync):
            syncs += 1
            if syncs == 1:
                received, run.first_sync = run.after_sync, message
                continue
            ended_between = run.ticks and received is not run.ticks[-1].gathered
            run.ticks.append(LoggedTick(message, drained=received if ended_between else []))
            received = run.ticks[-1].gathered
            continue
        if not run.ticks:
            continue  # start-up's NMT start and geometry requests
        tick = run.ticks[-1]
        if received is tick.gathered:
            received = []  # the gather ended at the tick's first frame sent; the next drain begins
        if isinstance(message, ForceSetpoint):
            tick.setpoints[message.node] = np.array([message.normal, message.tangent1, message.tangent2])
        elif isinstance(message, AllSetpoints):  # a CAN FD run's one setpoint frame for every finger
            for node, force in message.forces().items():
                tick.setpoints[node] = np.array(force)
        elif isinstance(message, ControllerStatus):
            tick.status = message
    if not syncs or not any(tick.status is not None for tick in run.ticks):
        raise ReplayError("not a log of a controller run: no SYNC followed by a ControllerStatus frame")
    if run.ticks and run.ticks[-1].status is None:
        run.ticks.pop()  # the log ended inside a tick
    return run


@dataclass
class Mismatch:
    """A setpoint the replay did not reproduce: tick (counted from 0 in the
    order run), node, and both sides (3,) N, None where one sent none."""

    tick: int
    node: int
    logged: list[float] | None
    replayed: list[float] | None

    def as_dict(self) -> dict:
        return {"tick": self.tick, "node": self.node, "logged": self.logged, "replayed": self.replayed}


@dataclass
class ReplayResult:
    """What :func:`replay` found; ``rows`` holds (tick, node, logged,
    replayed) of every compared setpoint when asked for."""

    ticks: int = 0
    setpoints_compared: int = 0
    mismatches: int = 0
    max_difference_n: float = 0.0
    first_mismatch: Mismatch | None = None
    fault_flag_mismatches: int = 0
    rows: list[tuple[int, int, np.ndarray | None, np.ndarray | None]] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "setpoints_compared": self.setpoints_compared, "mismatches": self.mismatches,
                "max_difference_n": self.max_difference_n,
                "first_mismatch": None if self.first_mismatch is None else self.first_mismatch.as_dict(),
                "fault_flag_mismatches": self.fault_flag_mismatches}


def _listed(force: np.ndarray | None) -> list[float] | None:
    return None if force is None else [round(float(value), 6) for value in force]


def replay(run: LoggedRun, config: ControllerConfig, *, from_tick: int = 0, ticks: int | None = None,
           keep_rows: bool = False, keys: Keys | None = None) -> ReplayResult:
    """Replay ``run`` under ``config`` (the options the run had) and compare
    the setpoints of ticks ``from_tick`` to ``from_tick + ticks`` (all
    later ticks when None); every earlier tick is replayed for its state.
    ``keys``: an ``--auth`` run's, so that the received frames are verified
    as they were live (the same frames refused, in the same order)."""
    end = len(run.ticks) if ticks is None else min(len(run.ticks), from_tick + ticks)
    if run.secured and keys is None:
        raise ReplayError("the run's frames were secured (--auth): give its keys with --key-file")
    port = BusPort(None, max_delta_counter=config.max_delta_counter,  # frames handed in, none sent
                   secoc=SecOC(keys, persistent=False, first_resync_epochs=REPLAY_FIRST_EPOCHS)
                   if run.secured else None)
    startup = port.drained(run.startup)
    geometries = {geometry.node: geometry for geometry in startup.geometries}
    if not geometries:
        raise ReplayError("the log has no finger geometry before its first SYNC (not the start of a run)")
    after_sync = iter(run.after_sync)
    port.expect_answers_to(run.first_sync)
    first = port.gathered(after_sync, sorted(geometries), TickInputs())
    if first.wrench is None:
        raise ReplayError("the log has no wrench after its first SYNC (not the start of a run)")
    regrasps = LoggedRegrasps()
    core = prepare_core(config, geometries, first, clock=lambda: 0.0, executor=regrasps)
    carried = list(after_sync)
    half_step = wire_resolution_n() / 2
    result = ReplayResult()
    try:
        for number, tick in enumerate(run.ticks[:end]):
            inputs = port.drained(carried + tick.drained)
            remaining = iter(tick.gathered)
            port.expect_answers_to(tick.sync)
            port.gathered(remaining, core.nodes, inputs)
            carried = list(remaining)
            if tick.status is not None:
                core.max_iterations = tick.status.iterations
                regrasps.finished = not tick.status.faults & Fault.REGRASP
                if regrasps.finished:
                    regrasps.finish()
            outputs = core.update(inputs, math.inf)
            result.ticks += 1
            if number < from_tick:
                continue
            if tick.status is not None and (outputs.faults | LOOP_FAULTS) != (tick.status.faults | LOOP_FAULTS):
                result.fault_flag_mismatches += 1
            _compare(number, tick.setpoints, outputs.setpoints, half_step, result, keep_rows)
    finally:
        core.close()
    return result


def _compare(number: int, logged: dict[int, np.ndarray], replayed: dict[int, np.ndarray], half_step: float,
             result: ReplayResult, keep_rows: bool) -> None:
    for node in sorted(set(logged) | set(replayed)):
        mine, theirs = replayed.get(node), logged.get(node)
        result.setpoints_compared += 1
        if keep_rows:
            result.rows.append((number, node, theirs, mine))
        if mine is not None and theirs is not None:
            difference = float(np.max(np.abs(np.asarray(mine) - theirs)))
            result.max_difference_n = max(result.max_difference_n, difference)
            if difference <= half_step:
                continue
        result.mismatches += 1
        if result.first_mismatch is None:
            result.first_mismatch = Mismatch(number, node, _listed(theirs), _listed(mine))


def replay_table(result: ReplayResult) -> str:
    """The readable report: the compared window's setpoints (when kept), then the summary."""
    lines = []
    if result.rows:
        lines.append(f"{'tick':>7} {'node':>4}  {'logged N (normal, t1, t2)':>28}  {'replayed N':>28}  "
                     f"{'diff N':>8}")
        for tick, node, logged, replayed in result.rows:
            difference = ("" if logged is None or replayed is None
                          else f"{float(np.max(np.abs(np.asarray(replayed) - logged))):8.4f}")
            lines.append(f"{tick:>7} {node:>4}  {_forces(logged):>28}  {_forces(replayed):>28}  {difference:>8}")
    lines.append(f"ticks replayed {result.ticks}, setpoints compared {result.setpoints_compared}, "
                 f"mismatches {result.mismatches}, largest difference {result.max_difference_n:.4f} N, "
                 f"ticks with other fault flags {result.fault_flag_mismatches}")
    first = result.first_mismatch
    if first is not None:
        lines.append(f"first mismatch: tick {first.tick}, node {first.node}: logged {first.logged}, "
                     f"replayed {first.replayed}")
    return "\n".join(lines)


def _forces(force: np.ndarray | None) -> str:
    return "none" if force is None else " ".join(f"{float(value):8.3f}" for value in force)
