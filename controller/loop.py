# The fixed-rate tick loop: absolute deadlines, receive window, compute deadline, overruns and missed cycles.
"""TickLoop.run: all timing lives here (ros2_control's read/update/write).

Tick k is due at ``start + k * period`` (absolute, no drift: ``due +=
period``); the loop sleeps only what remains. A tick whose setpoints leave
after ``due + period`` is an overrun. If a tick ends after the next one was
due, the missed cycles are counted and skipped, never caught up in a burst:
with policy "skip" the schedule keeps its phase (every tick whose whole
period has passed is skipped; the next one runs at once, late but within
its period), with "restart" it restarts at the late moment; both count the
whole periods that passed without their tick as missed cycles.
Clock and sleep are injected, so the timing logic is testable without a
real clock. At the start of a tick the controller's heartbeat goes out when
its period (the DBC's, 100 ms) has passed: the fingers' watchdogs consume it.
In the CAN FD profile (``config.fd``) the tick's setpoints leave in one
SETPOINT_ALL frame with profile 5's rolling 8-bit counter instead of one
frame per finger; with authentication (``config.auth``) they go per finger
again, each secured under that finger's key.
A run of any length keeps fixed memory: the last ``config.series_ticks``
ticks' records and normal setpoints for plots, and whole-run aggregates
(:class:`controller.tick_stats.TickLatencies`, :class:`SetpointStats`).
"""

from __future__ import annotations

import math
import time
from collections import defaultdict, deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hand_protocol import (CONTROLLER_NODE, AllSetpoints, ControllerStatus, ForceSetpoint, GeometryRequest, Heartbeat,
                           Nmt, NmtCommand, NodeState, database)

from .config import ControllerConfig
from .core import ControllerCore, TickOutputs
from .port import BusPort
from .safety import Fault
from .tick_stats import TickLatencies


#: The controller's heartbeat period (s): the DBC's cycle time of CONTROLLER_HEARTBEAT (CiA 301 object 0x1017).
HEARTBEAT_PERIOD_S = database().get_message_by_name("CONTROLLER_HEARTBEAT").cycle_time / 1000


@dataclass(frozen=True, slots=True)
class TickRecord:
    """Times in s on the loop's clock; cost: Phi of the iterate; faults: flag bits."""

    tick: int
    due: float
    started: float
    synced: float
    received: float
    computed: float
    sent: float
    iterations: int
    faults: int
    cost: float
    missed_before: int


@dataclass
class ScheduleCounts:
    """Live counts of a schedule: overruns and missed (skipped) cycles."""

    overruns: int = 0
    missed_cycles: int = 0


def run_schedule(period: float, ticks: int, body: Callable[[int, float, int], float], policy: str,
                 counts: ScheduleCounts, clock: Callable[[], float], sleep: Callable[[float], None],
                 stop: Callable[[], bool] = lambda: False) -> None:
    """Call ``body(index, due, missed_before)`` at absolute due times (s)
    until it has run ``ticks`` times (skipped cycles are not ticks) or
    ``stop()`` says so between two ticks; ``body`` returns when its outputs
    left (s). Updates ``counts`` live."""
    start = clock()
    index = missed = done = 0
    while done < ticks and not stop():
        done += 1
        due = start + index * period
        remaining = due - clock()
        if remaining > 0:
            sleep(remaining)
        if body(index, due, missed) > due + period:
            counts.overruns += 1
        index += 1
        late_by = clock() - (start + index * period)
        missed = 0
        if late_by > 0:
            missed = math.floor(late_by / period)  # whole periods that passed without their tick
            counts.missed_cycles += missed
            if policy == "restart":
                start = clock() - index * period
            else:
                index += missed


class TickLoop:
    """Runs ``core`` over ``port`` at ``config.tick_hz``."""

    def __init__(self, port: BusPort, core: ControllerCore, config: ControllerConfig, *,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep):
        self.port = port
        self.core = core
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self.ticks = 0  # ticks run
        self.records: deque[TickRecord] = deque(maxlen=config.series_ticks)  # the last ones
        self.latencies = TickLatencies()  # of every tick
        self.counts = ScheduleCounts()
        self.stats = SetpointStats(config.series_ticks)
        self._counters: defaultdict[int, int] = defaultdict(int)  # node -> its setpoints' counter (a finger may join)
        self._all_counter = 0  # SETPOINT_ALL's (CAN FD) rolling 8-bit counter
        self._bus_errors = 0
        self._geometry_wanted: list[int] = []
        self._heartbeat_due = -math.inf
        self.first_setpoints: tuple[int, dict[int, np.ndarray]] | None = None  # (tick, node -> (3,) N)

    def run(self, ticks: int, progress: Callable[[TickRecord], None] | None = None,
            stop: Callable[[], bool] = lambda: False) -> deque[TickRecord]:
        """Run ``ticks`` ticks (skipped cycles are not counted as ticks), or
        fewer when ``stop()`` turns True (checked at each tick boundary);
        returns the records of the last ``config.series_ticks`` ticks."""
        def body(index: int, due: float, missed: int) -> float:
            record = self._tick(index, due, missed)
            self.ticks += 1
            self.records.append(record)
            self.latencies.add(record)
            if progress is not None:
                progress(record)
            return record.sent

        run_schedule(self.config.period_s, ticks, body, self.config.overrun_policy, self.counts,
                     self.clock, self.sleep, stop)
        return self.records

    def stop_safely(self) -> list[int]:
        """The safe state of a run stopped before its end: with "release"
        NMT stop to every finger (returned), with "grip" nothing, so each
        finger keeps its last valid setpoint."""
        if self.config.safe_state != "release":
            return []
        for node in self.core.nodes:
            self.port.send(Nmt(NmtCommand.STOP, node))
        return list(self.core.nodes)

    def _tick(self, index: int, due: float, missed: int) -> TickRecord:
        port, config = self.port, self.config
        started = self.clock()
        inputs = port.drain()
        if started >= self._heartbeat_due:  # the heartbeat the fingers' watchdogs consume, at the tick's start
            port.send(Heartbeat(CONTROLLER_NODE, NodeState.OPERATIONAL))
            self._heartbeat_due = max(self._heartbeat_due, started - HEARTBEAT_PERIOD_S) + HEARTBEAT_PERIOD_S
        for node in port.geometry_requests(config.geometry_retry_s, config.geometry_poll_s, self._geometry_wanted):
            port.send(GeometryRequest(node))
        port.send_sync()
        synced = self.clock()
        port.gather(due + config.receive_window * config.period_s, self.core.nodes, inputs)
        received = self.clock()
        outputs = self.core.update(inputs, due + config.compute_fraction * config.period_s)
        self._geometry_wanted = outputs.geometry_wanted
        computed = self.clock()
        self._send(outputs, index)
        sent = self.clock()
        return TickRecord(index, due, started, synced, received, computed, sent, outputs.iterations, int(outputs.faults),
                          outputs.cost, missed)

    def _send(self, outputs: TickOutputs, index: int) -> None:
        port = self.port
        for node in outputs.stop_nodes:
            port.send(Nmt(NmtCommand.STOP, node))
        for node in outputs.start_nodes:
            port.send(Nmt(NmtCommand.START, node))
        one_frame = self.config.fd and not self.config.auth  # secured setpoints go per finger, each under its key
        if one_frame and outputs.setpoints:
            self._all_counter = (self._all_counter + 1) % 256
            port.send(AllSetpoints.of(self._all_counter, outputs.setpoints))
        for node, force in outputs.setpoints.items() if not one_frame else ():
            self._counters[node] = (self._counters[node] + 1) % 16
            port.send(ForceSetpoint(node, self._counters[node], *(float(value) for value in force)))
        if outputs.setpoints:
            if self.first_setpoints is None:
                self.first_setpoints = (index, dict(outputs.setpoints))
            core = self.core
            sent = sorted(outputs.setpoints)  # checked against the geometry each finger reports
            self.stats.add(index, np.array([outputs.setpoints[node] for node in sent]),
                           np.array([core.reported_mu(node) for node in sent]),
                           outputs.residual, np.array([outputs.setpoints[node][0] if node in outputs.setpoints
                                                       else np.nan for node in core.nodes]))
        # BUS_ERROR: sends or receives failed since the last status frame that went out (a link that was
        # down for many ticks shows in the first status after it), counted with the core's fault ticks
        bus_error = port.bus_errors > self._bus_errors
        faults = (outputs.faults | Fault.BUS_ERROR) if bus_error else outputs.faults
        if port.send(ControllerStatus(index % 65536, min(outputs.iterations, 255), min(self.counts.overruns, 63),
                                      int(faults), min(max(outputs.cost, 0.0), 655.35),
                                      sum(1 << (node - 1) for node in outputs.lost))):
            self._bus_errors = port.bus_errors
            if bus_error:
                self.core.fault_ticks["BUS_ERROR"] += 1


class SetpointStats:
    """Running checks of every setpoint sent: count, smallest cone margin (N),
    largest residual |W c + f_ext| (N, N m; with lost fingers' known forces)
    and largest force component (N); ``normals`` keeps (tick, normal forces)
    of the last ``series_ticks`` ticks that sent setpoints, for plots."""

    def __init__(self, series_ticks: int):
        self.count = 0
        self.min_margin = math.inf
        self.max_residual = 0.0
        self.max_force = 0.0
        self.normals: deque[tuple[int, np.ndarray]] = deque(maxlen=series_ticks)

    def add(self, tick: int, setpoints: np.ndarray, mu: np.ndarray, residual: float, normals: np.ndarray) -> None:
        """Setpoints (n, 3) N sent at ``tick`` to fingers of friction ``mu``
        (n,), their residual, and every finger's normal setpoint (N; NaN for
        a finger sent none)."""
        self.count += len(setpoints)
        margins = mu * setpoints[:, 0] - np.hypot(setpoints[:, 1], setpoints[:, 2])
        self.min_margin = min(self.min_margin, float(margins.min()))
        self.max_residual = max(self.max_residual, residual)
        self.max_force = max(self.max_force, float(np.abs(setpoints).max()))
        self.normals.append((tick, normals))
