# The tick's update: inputs of one tick and the controller's state in, setpoints and status out.
"""ControllerCore.update: the hand computer's work in one tick, no I/O, no sleeping.

Per tick: note frame errors, node states and emergencies; mark stale
fingers and a stale wrench; start a regrasp when a finger's geometry
version changes (prepared in a worker thread while the old setpoints hold);
move the iterate to a new wrench (a fault if the grasp cannot balance it);
run at most K iterations of (17), stopping early at the compute deadline;
round and check the setpoints, keeping the last valid ones if they fail.

Safe behaviour: while a fault lasts (stale data, infeasible wrench, a
finger in fault or not operational) the last valid setpoint holds; after
``hold_ticks`` ticks the safe state follows, "grip" (internal squeeze added)
or "release" (NMT stop, no more setpoints). When the data returns, normal
operation resumes.
"""

from __future__ import annotations

import concurrent.futures
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hand_protocol import ContactGeometry, NodeState

from .config import ControllerConfig
from .grasp_model import HeldGrasp
from .optim import GraspError
from .port import TickInputs
from .safety import Fault, quantize, setpoint_problems, wire_resolution_n

_DEGRADED = Fault.STALE_NODE | Fault.STALE_WRENCH | Fault.INFEASIBLE_WRENCH | Fault.NODE_FAULT
_BLOCKING = Fault.INFEASIBLE_WRENCH | Fault.NODE_FAULT | Fault.REGRASP


@dataclass
class TickOutputs:
    """setpoints: node -> (3,) N to send, empty to send none; iterations of
    (17) used; faults: Fault flags; cost: Phi of the iterate; start_nodes:
    nodes to send NMT start; stop_all: send NMT stop (release)."""

    setpoints: dict[int, np.ndarray] = field(default_factory=dict)
    iterations: int = 0
    faults: Fault = Fault(0)
    cost: float = 0.0
    start_nodes: list[int] = field(default_factory=list)
    stop_all: bool = False


class ControllerCore:
    """The controller's state between ticks.

    grasp: the held grasp at start-up; geometries: node -> geometry it was
    built from; max_iterations: K; clock: s, for the compute deadline;
    executor: where a regrasp is prepared (default: one worker thread; a
    replay hands in one that finishes it when the log says it finished).
    """

    def __init__(self, config: ControllerConfig, grasp: HeldGrasp, geometries: dict[int, ContactGeometry],
                 max_iterations: int, clock: Callable[[], float],
                 executor: concurrent.futures.Executor | None = None):
        self.config = config
        self.grasp = grasp
        self.geometries = dict(geometries)
        self.max_iterations = max_iterations
        self.clock = clock
        self.resolution = wire_resolution_n()
        self.tick = 0
        self.last_seen = {node: 0 for node in grasp.nodes}
        self.wrench_seen = 0
        self.node_states = {node: NodeState.OPERATIONAL for node in grasp.nodes}
        self.fault_ticks: Counter = Counter()
        self.events: Counter = Counter()
        self.hold = 0
        self.released = False
        self.last_valid = self._checked(grasp.setpoints())
        if self.last_valid is None:
            raise GraspError("start-up setpoints fail their check (force limits too low?)")
        self._executor = executor or concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                                            thread_name_prefix="regrasp")
        self._regrasp: concurrent.futures.Future | None = None
        self.regrasp_started = 0
        self.regrasp_ticks: list[int] = []
        self.iterations_histogram: Counter = Counter()
        self.slip_reports = 0

    def close(self) -> None:
        """Stop the regrasp worker."""
        self._executor.shutdown(wait=False, cancel_futures=True)

    def update(self, inputs: TickInputs, compute_deadline: float) -> TickOutputs:
        """One tick; never raises on input."""
        self.tick += 1
        out = TickOutputs()
        if inputs.errors:
            out.faults |= Fault.FRAME_ERROR
        self._note_nodes(inputs, out)
        self._note_geometry(inputs, out)
        wrench = inputs.wrench if inputs.wrench is not None else inputs.late_wrench
        wire = inputs.wrench_wire if inputs.wrench is not None else inputs.late_wrench_wire
        if wrench is not None:
            self.wrench_seen = self.tick
            if not np.all(np.isfinite(wrench)):
                out.faults |= Fault.INFEASIBLE_WRENCH
            elif not (out.faults & Fault.REGRASP) and not np.array_equal(wrench, self.grasp.wrench):
                try:
                    self.grasp.retarget(wrench, wire)
                except GraspError:
                    out.faults |= Fault.INFEASIBLE_WRENCH
        if self.tick - self.wrench_seen > self.config.stale_ticks:
            out.faults |= Fault.STALE_WRENCH
        if not out.faults & _BLOCKING:
            out.iterations = self._iterate(compute_deadline)
            candidate = self._checked(self.grasp.setpoints())
            if candidate is None:
                out.faults |= Fault.INFEASIBLE_WRENCH
            else:
                self.last_valid = candidate
        setpoints = self.last_valid
        if out.faults & _DEGRADED:
            self.hold += 1
        else:
            self.hold = 0
            self.released = False
        if self.hold > self.config.hold_ticks:
            out.faults |= Fault.SAFE_STATE
            if self.config.safe_state == "release":
                out.stop_all = not self.released
                self.released = True
                setpoints = None
            else:
                squeezed = self._checked(self.grasp.squeezed(self.config.safe_squeeze_n))
                setpoints = self.last_valid if squeezed is None else squeezed
        if setpoints is not None:
            out.setpoints = {node: setpoints[index] for index, node in enumerate(self.grasp.nodes)}
        out.cost = self.grasp.cost_value()
        self.iterations_histogram[out.iterations] += 1
        for flag in Fault:
            if out.faults & flag:
                self.fault_ticks[flag.name] += 1
        return out

    def _iterate(self, deadline: float) -> int:
        done = 0
        while done < self.max_iterations and self.clock() < deadline:
            self.grasp.iterate()
            done += 1
        return done

    def _checked(self, setpoints: np.ndarray) -> np.ndarray | None:
        rounded = quantize(setpoints, self.resolution)
        config = self.config
        if setpoint_problems(rounded, self.grasp.mu, config.cone_margin_n, config.max_normal_n,
                             config.max_tangential_n):
            self.events["setpoints_rejected"] += 1
            return None
        return rounded

    def _note_nodes(self, inputs: TickInputs, out: TickOutputs) -> None:
        for node, state in inputs.heartbeats.items():
            if node in self.node_states:
                previous = self.node_states[node]
                self.node_states[node] = state
                if state in (NodeState.PRE_OPERATIONAL, NodeState.BOOT) and not self.released:
                    out.start_nodes.append(node)
                    if previous == NodeState.OPERATIONAL:
                        self.events["node_restarts"] += 1
        for emergency in inputs.emergencies:
            self.events["emergencies"] += 1
            if emergency.node in self.node_states:
                self.node_states[emergency.node] = NodeState.FAULT
        for node, state in (inputs.late_states | inputs.states).items():
            if node in self.last_seen:
                self.last_seen[node] = self.tick
                self.slip_reports += state.slip
                if state.fault:
                    self.node_states[node] = NodeState.FAULT
        if any(self.tick - seen > self.config.stale_ticks for seen in self.last_seen.values()):
            out.faults |= Fault.STALE_NODE
        if any(state != NodeState.OPERATIONAL for state in self.node_states.values()):
            out.faults |= Fault.NODE_FAULT

    def _note_geometry(self, inputs: TickInputs, out: TickOutputs) -> None:
        changed = False
        for geometry in inputs.geometries:
            if geometry.node in self.geometries and geometry.version != self.geometries[geometry.node].version:
                self.geometries[geometry.node] = geometry
                changed = True
        if changed:
            if self._regrasp is not None:
                self._regrasp.cancel()
            wrench, wire = self.grasp.wrench.copy(), self.grasp.wrench_wire
            geometries = dict(self.geometries)
            config = self.config
            self._regrasp = self._executor.submit(
                lambda: HeldGrasp(geometries, wrench, margin=self.grasp.margin, wp=config.wp, wi=config.wi,
                                  projector=config.projector, arith=config.arith,
                                  q_format=config.q_format, wrench_wire=wire,
                                  max_force_n=max(config.max_normal_n, config.max_tangential_n)))
            self.regrasp_started = self.tick
            self.events["regrasps"] += 1
        if self._regrasp is None:
            return
        if not self._regrasp.done():
            out.faults |= Fault.REGRASP
            return
        try:
            self.grasp = self._regrasp.result()
        except Exception:  # bad geometry from the wire, an infeasible grasp: keep the old one
            out.faults |= Fault.INFEASIBLE_WRENCH
            self.events["regrasps_failed"] += 1
        self.regrasp_ticks.append(self.tick - self.regrasp_started)
        self._regrasp = None
