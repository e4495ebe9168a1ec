# The tick's update: inputs of one tick and the controller's state in, setpoints and status out.
"""ControllerCore.update: the hand computer's work in one tick, no I/O, no sleeping.

Per tick: note frame errors, node states (heartbeats, emergencies, and state
frames: a finger that answers SYNC is operational), and measured forces;
mark a stale wrench; start a regrasp when a finger's geometry version
changes (the finger is lost while a worker thread prepares the new plan,
and found through it); follow the lost fingers (below); move the iterate to a new wrench (a fault if the
grasp cannot balance it); run at most K iterations of (17), stopping early
at the compute deadline; round and check the setpoints, keeping the last
valid ones if they fail.

Lost fingers: a finger in fault (an EMCY or the fault bit of its state),
not operational, stale for ``stale_ticks``, or one that cannot do what it
is told (its state reports ``saturated``, or ``slip``, in
``actuator_fault_ticks`` ticks in a row; it comes back when the bit
clears) is lost. Up to ``max_lost``
of them are taken out of the optimization within the tick that sees it:
their force becomes a known contribution to the wrench (the last measured
force, noise averaged out by :class:`KnownForce`; zero once the finger
reports no contact or reboots; for a finger that fell silent, the setpoint
it last had time to take, held), the iterate
moves onto the sub-grasp of the others (:mod:`controller.sub_grasps`), and
the lost fingers get no more setpoints. A finger that is operational and
fresh again comes back through the full grasp the same way.

Safe behaviour: while a fault lasts (stale data, infeasible wrench, a lost
finger beyond ``max_lost`` or whose load the others cannot take) the last
valid setpoints hold; after ``hold_ticks`` ticks the safe state follows,
"grip" (the internal squeeze of the controlled fingers added, ``W_S e_S =
0``; none while a finger beyond ``max_lost`` is lost, as its share would be
missing) or "release" (NMT stop, no more setpoints). When the data returns, normal operation
resumes.
"""

from __future__ import annotations

import concurrent.futures
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hand_protocol import (EMCY_ERROR_RESET, WRENCH_NODE, ContactGeometry, ContactState, NodeState, WrenchForce,
                           WrenchTorque, wire_scales)
from hand_protocol.secoc import AUTH_EMCY_CODE, AUTH_ERRORS

from .config import ControllerConfig
from .degraded import DegradedLog
from .grasp_model import GraspPlan, HeldGrasp, contact_of, enter_grasp, start_grasp
from .optim.grasp import build_grasp_matrix
from .optim import GraspError
from .port import TickInputs
from .m68k.machine import hand_computer
from .m68k.summary import TargetCycles
from .safety import Fault, quantize, setpoint_problems, wire_resolution_n
from .sub_grasps import KnownForce, SubGrasps, prepare_sub_grasps
from .tick_budget import GraspBudget, measure_grasps
from .tick_stats import EventRing

_DEGRADED = (Fault.STALE_NODE | Fault.STALE_WRENCH | Fault.INFEASIBLE_WRENCH | Fault.NODE_FAULT | Fault.REGRASP
             | Fault.ACTUATOR_LIMIT)
_BLOCKING = Fault.INFEASIBLE_WRENCH | Fault.NODE_FAULT | Fault.REGRASP
#: A lost finger's own flags: no fault of the hand while the others hold its load.
_ABSORBED = Fault.NODE_FAULT | Fault.STALE_NODE | Fault.REGRASP | Fault.ACTUATOR_LIMIT
#: The state frame's bits that say a finger cannot follow its setpoints, by the reason a loss names.
_ACTUATOR_BITS = {"saturated": "saturated", "slipping": "slip"}
#: The wrench's wire scales (N, N m per integer), for the wire integers of a shifted wrench.
_WRENCH_SCALES = np.array([float(scale) for scale in wire_scales(WrenchForce) + wire_scales(WrenchTorque)])


def shifted_wrench(wrench: np.ndarray, wire: tuple[int, ...] | None,
                   extra: np.ndarray) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """``wrench`` (6,) N, N m plus ``extra``, and its wire integers (``wire``,
    None for none, plus the rounded shift)."""
    if not np.any(extra):
        return wrench, wire
    shifted_wire = None if wire is None else tuple(
        int(value) for value in np.asarray(wire) + np.round(extra / _WRENCH_SCALES))
    return wrench + extra, shifted_wire


@dataclass
class TickOutputs:
    """setpoints: node -> (3,) N to send, empty to send none; iterations of
    (17) used; faults: Fault flags; cost: Phi of the iterate; start_nodes:
    nodes to send NMT start; stop_nodes: nodes to send NMT stop (release,
    repeated until their heartbeat says STOPPED); lost: the
    fingers out of control; residual: |W c + f_ext| (N, N m) of the sent
    setpoints plus the lost fingers' known forces, None when none were sent;
    geometry_wanted: fingers whose state frames report a geometry version
    the controller does not hold (to be asked for their geometry)."""

    setpoints: dict[int, np.ndarray] = field(default_factory=dict)
    iterations: int = 0
    faults: Fault = Fault(0)
    cost: float = 0.0
    start_nodes: list[int] = field(default_factory=list)
    stop_nodes: list[int] = field(default_factory=list)
    lost: frozenset = frozenset()
    residual: float | None = None
    geometry_wanted: list[int] = field(default_factory=list)


class ControllerCore:
    """The controller's state between ticks.

    grasp: the held grasp at start-up; geometries: node -> geometry it was
    built from; max_iterations: K, or None for each grasp's own K from its
    counted cycles on the emulated 68040 (:mod:`controller.tick_budget`:
    the held grasp and its sub-grasps from the start-up forces; a regrasped
    grasp and its sub-grasps from its start point under the wrench of the
    regrasp, or when it cannot balance that wrench, the K of the grasp it
    replaces: the same fingers); clock: s, for the compute deadline;
    executor: where a regrasp is prepared (default: one worker thread; a
    replay hands in one that finishes it when the log says it finished);
    start_point: where the held grasp started ("measured", "initial_forces"
    or "phase_one"); silent_share: (6,) N, N m, the wrench that fingers
    silent at start-up apply (the grasp balances the external one plus it)
    until one of them joins (None: none). The sub-grasps without up to ``config.max_lost``
    fingers are prepared here.
    """

    def __init__(self, config: ControllerConfig, grasp: HeldGrasp, geometries: dict[int, ContactGeometry],
                 max_iterations: int | None, clock: Callable[[], float],
                 executor: concurrent.futures.Executor | None = None, *, start_point: str = "phase_one",
                 silent_share: np.ndarray | None = None):
        self.config = config
        self.start_point = start_point
        self.grasp = grasp
        self.nodes = list(grasp.nodes)
        self.geometries = dict(geometries)
        self._iterations = max_iterations
        self.clock = clock
        self.resolution = wire_resolution_n()
        self.tick = 0
        self.last_seen = {node: 0 for node in self.nodes}
        self.wrench_seen = 0
        self.node_states = {node: NodeState.OPERATIONAL for node in self.nodes}
        self.measured = {node: np.zeros(3) for node in self.nodes}
        self.known: dict[int, KnownForce] = {}  # the lost fingers' forces
        self.taken: dict[int, np.ndarray] = {}  # node -> setpoint (N) sent in a tick that had its state
        self.fault_ticks: Counter = Counter()
        self.events: Counter = Counter()
        self.hold = 0
        self.released = False
        #: (6,) N, N m: what fingers unheard at start-up apply (the wrench the measured forces missed), until one joins
        self.silent_share = np.zeros(6) if silent_share is None else np.array(silent_share, float)
        self.wrench, self.wrench_wire = shifted_wrench(grasp.wrench, grasp.wrench_wire, -self.silent_share)
        self.sub_grasps: SubGrasps = prepare_sub_grasps(grasp.plan, config.max_lost, grasp.wrench)
        #: lost nodes -> the budget of that grasp's tick on the 68040 (empty for a configured K)
        self.budgets: dict[frozenset, GraspBudget] = self._measured(self.sub_grasps.plans,
                                                                    dict(zip(grasp.nodes, grasp.forces)), {})
        self.regrasping: set[int] = set()  # fingers whose new geometry is not (yet) a usable grasp
        self.mismatched: set[int] = set()  # fingers reporting a geometry version other than the one held
        self.found: set[int] = set()  # regrasped fingers not yet back in the iterate
        self.joining: set[int] = set()  # fingers that appeared after start-up, until the grasp with them is ready
        self._unheard: dict[int, np.ndarray] = {}  # node -> (3,) N measured by a finger not yet taken in
        self.columns = {node: grasp.plan.columns(node) for node in self.nodes}  # of the reported geometry
        self.lost: frozenset = frozenset()
        self.entered = True  # the grasp holds the load of the controlled fingers
        self.degraded = DegradedLog()
        self.last_valid = self._checked(grasp.setpoints(), grasp.plan)
        if self.last_valid is None:
            raise GraspError("start-up setpoints fail their check (force limits too low?)")
        self._executor = executor or concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                                            thread_name_prefix="regrasp")
        self._regrasp: concurrent.futures.Future | None = None
        self._replaced_budgets: dict[frozenset, GraspBudget] = {}  # the budgets before the regrasp in progress
        self._sub_grasps_job: concurrent.futures.Future | None = None
        self.regrasp_started = 0
        self.regrasp_ticks = EventRing()  # ticks each regrasp took, the last ones
        self.iterations_histogram: Counter = Counter()
        #: the emulated cycles of every tick run on the emulated 68040 (arith m68k), in fixed memory
        self.target_cycles = TargetCycles(config.cpu_hz, config.cpu_budget * config.period_s)
        if config.cycle_model == "um":  # the second clock prices every call of the emulated 68040 (slow)
            computer = hand_computer()
            computer.clock = computer.um_clock()
        self.slip_reports = 0
        #: node -> reason ("saturated", "slipping") -> the ticks in a row its state frames reported it
        self.actuator_runs = {node: Counter() for node in self.nodes}
        self.unable: dict[int, str] = {}  # fingers that cannot follow their setpoints -> why
        self._commanded: set[int] = set()  # the fingers sent a setpoint in the last tick
        self._retargeted = False  # whether this tick ran a retarget (its K is then K_r)

    @property
    def max_iterations(self) -> int:
        """K of the controlled fingers' grasp: the configured one, else its budget's."""
        return self._iterations if self._iterations is not None else self.budgets[self.lost].iterations

    @max_iterations.setter
    def max_iterations(self, iterations: int) -> None:
        """K for every grasp and tick from now on (a replay sets each tick's logged one)."""
        self._iterations = iterations

    def _tick_iterations(self, retargeted: bool) -> int:
        """The iterations of this tick: the configured K, else its grasp's
        budget's K, or K_r (may be 0) for a tick that ran a retarget."""
        if self._iterations is not None or not retargeted:
            return self.max_iterations
        return self.budgets[self.lost].retarget_iterations

    def _measured(self, plans: dict[frozenset, GraspPlan], forces: dict[int, np.ndarray] | None,
                  replaced: dict[frozenset, GraspBudget]) -> dict[frozenset, GraspBudget]:
        """The budgets of ``plans`` (lost nodes -> plan) from ``forces`` (node ->
        (3,) N); None: those in ``replaced`` of the same lost nodes (the same
        fingers), else its full grasp's (the most fingers: the smallest K);
        none for a configured K."""
        if self._iterations is not None:
            return {}
        if forces is None:
            return {lost: replaced.get(lost, replaced[frozenset()]) for lost in plans}
        return measure_grasps(plans, forces, self.config.cpu_budget_cycles)

    def _regrasped(self, geometries: dict[int, ContactGeometry], options: dict, wrench: np.ndarray,
                   still_lost: frozenset, replaced: dict[frozenset, GraspBudget]):
        """The regrasp worker's job: the new full plan, its plan without the
        fingers ``still_lost`` for other reasons (empty: none; they stay lost
        through the regrasp), whether that one balances ``wrench``, and,
        until the second job has measured them, the budgets of the grasps
        they replace: the regrasped finger waits for the plans alone, not
        for the emulated CPU's measurements."""
        plan = GraspPlan(geometries, **options)
        plans = {frozenset(): plan} | ({still_lost: plan.without(still_lost)} if still_lost else {})
        can_balance = {lost: kept.can_balance(wrench) for lost, kept in plans.items() if lost}
        return plans, can_balance, self._measured(dict.fromkeys(plans), None, replaced)

    def _regrasped_sub_grasps(self, plan: GraspPlan, wrench: np.ndarray, replaced: dict[frozenset, GraspBudget]):
        """The worker's second job: the regrasped grasp's sub-grasps and the
        budgets of all its plans, measured from its start point (those of the
        grasps it replaces when it cannot balance ``wrench``)."""
        sub_grasps, forces = prepare_sub_grasps(plan, self.config.max_lost, wrench), None
        if self._iterations is None:
            try:
                forces = dict(zip(plan.nodes, start_grasp(plan, wrench).forces))
            except GraspError:
                pass  # the K of the grasps it replaces (_measured)
        return sub_grasps, self._measured(sub_grasps.plans, forces, replaced)

    @property
    def plan(self) -> GraspPlan:
        """The plan of the controlled fingers."""
        return self.sub_grasps.plans[self.lost]

    def close(self) -> None:
        """Stop the regrasp worker; the emulated 68040's second clock off."""
        self._executor.shutdown(wait=False, cancel_futures=True)
        if self.config.cycle_model == "um":
            hand_computer().clock = None

    def update(self, inputs: TickInputs, compute_deadline: float) -> TickOutputs:
        """One tick; never raises on input."""
        self.tick += 1
        out = TickOutputs()
        if inputs.errors:
            out.faults |= Fault.FRAME_ERROR
            if any(name in inputs.errors for name in AUTH_ERRORS):
                out.faults |= Fault.AUTH
        self._note_nodes(inputs, out)
        self._note_geometry(inputs, out)
        self._note_versions(inputs, out)
        wrench = inputs.wrench if inputs.wrench is not None else inputs.late_wrench
        wire = inputs.wrench_wire if inputs.wrench is not None else inputs.late_wrench_wire
        if wrench is not None:
            self.wrench_seen = self.tick
            if not np.all(np.isfinite(wrench)):
                out.faults |= Fault.INFEASIBLE_WRENCH
            else:
                self.wrench, self.wrench_wire = np.array(wrench, float), wire
        if self.tick - self.wrench_seen > self.config.stale_ticks:
            out.faults |= Fault.STALE_WRENCH
        self._retargeted = False
        excused = _ABSORBED if self._follow_lost_fingers(out) else Fault(0)
        if not out.faults & _BLOCKING & ~excused and self.entered:
            self._retarget(out)
            if not out.faults & _BLOCKING & ~excused:
                self._iterate_and_check(out, compute_deadline, self._tick_iterations(self._retargeted))
        if not self.entered:
            out.faults |= Fault.INFEASIBLE_WRENCH
        # never a setpoint computed for another geometry than the one a finger reports
        setpoints = {node: self.last_valid[node] for node in self.plan.nodes
                     if node in self.last_valid and node not in self.regrasping | self.found | self.mismatched}
        out.setpoints = self._safe_behaviour(out, setpoints, bool(excused))
        self._commanded = set(out.setpoints)
        self.taken |= {node: force for node, force in out.setpoints.items() if self.last_seen[node] == self.tick}
        out.lost = self.lost
        out.residual = self._residual(out.setpoints) if out.setpoints else None
        self.degraded.note_tick(self.tick, self.lost, self.entered and not out.faults & Fault.INFEASIBLE_WRENCH,
                                out.residual)
        out.cost = self.grasp.cost_value()
        self._count_target_cycles(out)
        self.iterations_histogram[out.iterations] += 1
        if out.faults:
            for flag in Fault:
                if out.faults & flag:
                    self.fault_ticks[flag.name] += 1
        return out

    def _iterate_and_check(self, out: TickOutputs, deadline: float, iterations: int) -> None:
        """Up to ``iterations`` of (17) before ``deadline`` (clock s); the
        rounded setpoints become the last valid ones if they pass their check."""
        on_target = getattr(self.grasp.state, "iterate_tick", None)
        if on_target is not None:  # all K on the emulated hand computer, whose clock is its cycles
            out.iterations = on_target(iterations)
            if self.grasp.state.last_cycles is None:  # the CPU faulted: the reference ran the tick
                self.events["m68k_cpu_faults"] += 1
        while out.iterations < iterations and self.clock() < deadline:
            self.grasp.iterate()
            out.iterations += 1
        setpoints = self.grasp.setpoints()
        candidate = self._checked(setpoints, self.plan, self.grasp.state.verdicts)
        if candidate is None:
            out.faults |= Fault.INFEASIBLE_WRENCH
        else:
            self.last_valid = candidate

    def _safe_behaviour(self, out: TickOutputs, setpoints: dict[int, np.ndarray], absorbed: bool) -> dict:
        """The setpoints to send after the hold count: ``setpoints`` while
        no fault outlasted ``hold_ticks``, else the safe state's (``absorbed``:
        every lost finger's load is on the others)."""
        if out.faults & _DEGRADED & ~(_ABSORBED if absorbed else Fault(0)):
            self.hold += 1
        else:
            self.hold = 0
            if self.released:  # recovery: start the fingers it stopped
                self.released = False
                out.start_nodes += [node for node in self.nodes if self.node_states[node] == NodeState.STOPPED]
        if self.hold <= self.config.hold_ticks:
            return setpoints
        out.faults |= Fault.SAFE_STATE
        if self.config.safe_state == "release":
            self.released = True
            out.stop_nodes = [node for node in self.nodes if self.node_states[node] != NodeState.STOPPED]
            return {}
        if absorbed or not self._lost_now():  # never a squeeze that a lost finger would have to apply
            return self._squeezed() or setpoints
        return setpoints

    def _checked(self, setpoints: np.ndarray, plan: GraspPlan,
                 verdicts: np.ndarray | None = None) -> dict[int, np.ndarray] | None:
        """Setpoints (N, 3) of ``plan``'s fingers rounded and checked, by node; None when they fail.
        verdicts: the emulated CPU's integer check codes of them (None: none
        ran); setpoints that either check refuses fail, and a disagreement is counted."""
        rounded = quantize(setpoints, self.resolution)
        config = self.config
        passed = not setpoint_problems(rounded, plan.mu, config.cone_margin_n, config.max_normal_n,
                                       config.max_tangential_n, kernel=plan.kernel)
        if verdicts is not None:
            cpu_passed = not np.any(verdicts)
            self.target_cycles.add_check(cpu_passed, passed)
            passed = passed and cpu_passed
        if not passed:
            self.events["setpoints_rejected"] += 1
            return None
        return {node: rounded[index] for index, node in enumerate(plan.nodes)}

    def _count_target_cycles(self, out: TickOutputs) -> None:
        """The tick's calls of the emulated 68040 (arith m68k) into its cycle count."""
        take_calls = getattr(self.grasp.state, "take_calls", None)
        if take_calls is not None:
            self.target_cycles.add_calls(take_calls(), out.iterations)

    def _squeezed(self) -> dict[int, np.ndarray] | None:
        """The safe grip: the controlled fingers' internal force (``W_S e_S = 0``)
        of ``safe_squeeze_n`` N added, checked; None without one or when it fails."""
        plan, squeeze = self.plan, self.config.safe_squeeze_n
        if plan.internal_force is None:
            return None
        if self.entered:
            squeezed = self.grasp.squeezed(squeeze)
            return self._checked(squeezed, plan, self.grasp.state.verdicts)
        if any(node not in self.last_valid for node in plan.nodes):
            return None
        held = np.array([self.last_valid[node] for node in plan.nodes])
        return self._checked(held + squeeze * plan.internal_force, plan)

    # lost fingers ----------------------------------------------------------

    def _lost_now(self) -> frozenset:
        """Fingers in fault, not operational, stale, unable to follow their
        setpoints, reporting a geometry the controller does not hold, or with
        one that is not a usable grasp yet."""
        stale, changing = self.config.stale_ticks, self.regrasping | self.mismatched | set(self.unable)
        return frozenset(node for node in self.nodes if node not in self.joining and (
            self.node_states[node] != NodeState.OPERATIONAL or self.tick - self.last_seen[node] > stale
            or node in changing))

    def _follow_lost_fingers(self, out: TickOutputs) -> bool:
        """Flag lost fingers and move the load; True when every lost finger's
        load is on the others (no fault for them). While released, a finger
        that confirmed its stop is not a fault."""
        lost = self._lost_now()
        faulty = {node for node in lost if not (self.released and self.node_states[node] == NodeState.STOPPED)}
        if any(self.node_states[node] != NodeState.OPERATIONAL for node in faulty):
            out.faults |= Fault.NODE_FAULT
        if any(self.tick - self.last_seen[node] > self.config.stale_ticks for node in faulty):
            out.faults |= Fault.STALE_NODE
        if self.regrasping or self.mismatched:
            out.faults |= Fault.REGRASP
        if faulty & set(self.unable):
            out.faults |= Fault.ACTUATOR_LIMIT
        if self.released and not faulty:
            return True
        if lost != self.lost and lost in self.sub_grasps.plans:
            self._switch(lost)
        elif not self.entered:
            self._switch(self.lost)  # the lost fingers' forces changed: try again
        return lost == self.lost and self.entered

    def _switch(self, lost: frozenset) -> None:
        """Put the controlled fingers' iterate on the plan without ``lost``:
        the current setpoints, a returning finger's measured force, then the
        least shift and squeeze. A return that fails is tried again next
        tick; a loss that fails leaves the others on their last valid setpoints."""
        plan = self.sub_grasps.plans[lost]
        current = dict(self.last_valid)
        if self.entered:
            current |= {node: force for node, force in zip(self.grasp.nodes, self.grasp.setpoints())}
        returning = self.lost | self.found
        start = np.array([self.measured[node] if node in returning else current.get(node, self.measured[node])
                          for node in plan.nodes])
        wrench, wire = self._shifted_wrench(lost)
        returned, newly_lost = self.lost - lost, lost - self.lost
        self._retargeted = True  # enter_grasp's least shift and squeeze are the tick's retarget
        try:
            grasp = enter_grasp(plan, start, wrench, wire)
            setpoints = grasp.setpoints()
            checked = self._checked(setpoints, plan, grasp.state.verdicts)  # valid for every finger of the plan at once
            if checked is None:
                raise GraspError("the setpoints on the new plan fail their check")
            self.grasp, self.last_valid, entered = grasp, checked, True
        except GraspError:
            entered = False
            if not newly_lost and self.entered:
                return  # a finger came back but the full grasp cannot take it yet: keep the sub-grasp
        if lost != self.lost or entered:
            self.degraded.note_switch(self.tick, newly_lost, returned | (self.found - lost), entered,
                                      self._reasons(newly_lost))
        self.lost, self.entered = lost, entered
        if entered:
            self.found -= set(plan.nodes)
        self.known = {node: self.known.get(node) or KnownForce(self._force_when_lost(node)) for node in lost}

    def _force_when_lost(self, node: int) -> np.ndarray:
        """A newly lost finger's force: the setpoint sent in the tick of its
        last state (it was alive to take it) when it fell silent, else its
        last measured force."""
        silent = self.tick - self.last_seen[node] > self.config.stale_ticks
        return self.taken[node] if silent and node in self.taken else self.measured[node]

    def _reasons(self, nodes: frozenset) -> dict[int, str]:
        return {node: ("regrasp" if node in self.regrasping | self.mismatched
                       else "stale" if self.tick - self.last_seen[node] > self.config.stale_ticks
                       else self.unable[node] if node in self.unable and self.node_states[node] == NodeState.OPERATIONAL
                       else self.node_states[node].name.lower()) for node in nodes}

    def _shifted_wrench(self, lost: frozenset) -> tuple[np.ndarray, tuple[int, ...] | None]:
        """The wrench (6,) N, N m that the fingers without ``lost`` balance:
        the external one plus the known forces of the lost and joining
        fingers and the unheard fingers' share; and its wire integers."""
        extra = sum((self.columns[node] @ self._known_force(node) for node in lost | self.joining),
                    self.silent_share)
        return shifted_wrench(self.wrench, self.wrench_wire, extra)

    def _retarget(self, out: TickOutputs) -> None:
        wrench, wire = self._shifted_wrench(self.lost)
        if np.array_equal(wrench, self.grasp.wrench):
            return
        self._retargeted = True
        try:
            self.grasp.retarget(wrench, wire)
        except GraspError:
            out.faults |= Fault.INFEASIBLE_WRENCH

    def _residual(self, setpoints: dict[int, np.ndarray]) -> float:
        """|W c + f_ext| of ``setpoints`` with the other fingers' known
        forces, W from the geometry each finger reports and the wrench of the tick."""
        total = self.wrench + self.silent_share
        for node in self.nodes:
            total += self.columns[node] @ (setpoints[node] if node in setpoints else self._known_force(node))
        return math.sqrt(total @ total)

    def reported_mu(self, node: int) -> float:
        """The friction coefficient that finger ``node`` reports."""
        return float(self.geometries[node].mu)

    def _known_force(self, node: int) -> np.ndarray:
        """A finger's force (3,) N as the controller knows it without commanding it."""
        return self.known[node].force if node in self.known else self.measured[node]

    # inputs ----------------------------------------------------------------

    def _note_nodes(self, inputs: TickInputs, out: TickOutputs) -> None:
        source = inputs.heartbeats.get(WRENCH_NODE)
        if source in (NodeState.PRE_OPERATIONAL, NodeState.BOOT):  # the wrench source rebooted: start it again
            out.start_nodes.append(WRENCH_NODE)
            self.events["wrench_source_restarts"] += 1
        for node, state in inputs.heartbeats.items():
            if node in self.node_states:
                previous = self.node_states[node]
                self.node_states[node] = state
                if state in (NodeState.PRE_OPERATIONAL, NodeState.BOOT):
                    self._measure(node, np.zeros(3))  # a (re)booted finger released its force
                    if not self.released:
                        out.start_nodes.append(node)
                    if previous == NodeState.OPERATIONAL:
                        self.events["node_restarts"] += 1
        for emergency in inputs.emergencies:
            if emergency.code == AUTH_EMCY_CODE:  # the node refused forged or replayed frames: it is healthy
                self.events["auth_emergencies"] += 1
                out.faults |= Fault.AUTH
                continue
            if emergency.code == EMCY_ERROR_RESET:  # CiA 301 "error reset or no error": its error is gone
                self.events["emergency_resets"] += 1
                if self.node_states.get(emergency.node) == NodeState.FAULT:
                    self.node_states[emergency.node] = NodeState.OPERATIONAL
                continue
            self.events["emergencies"] += 1
            if emergency.node in self.node_states:
                self.node_states[emergency.node] = NodeState.FAULT
        for node, state in (inputs.late_states | inputs.states).items():
            if node in self.last_seen:
                self.last_seen[node] = self.tick
                self.slip_reports += state.slip
                self._note_actuator(node, state)
                self._measure(node, np.array([state.normal, state.tangent1, state.tangent2])
                              if state.in_contact else np.zeros(3))
                if state.fault:
                    self.node_states[node] = NodeState.FAULT
                elif node in inputs.states and node not in inputs.heartbeats and self.node_states[node] in (
                        NodeState.BOOT, NodeState.PRE_OPERATIONAL, NodeState.STOPPED):
                    # a finger answers SYNC only when operational (or in fault): a rebooted or stopped
                    # one that answers is operational before its next periodic heartbeat says so
                    self.node_states[node] = NodeState.OPERATIONAL

    def _note_actuator(self, node: int, state: ContactState) -> None:
        """A finger whose state frames report ``saturated`` (its actuator at
        its limit) or ``slip`` in ``actuator_fault_ticks`` ticks in a row
        while it is told what to do (sent a setpoint the tick before) cannot
        do it: it is lost, its measured force held, until a frame without
        the bit. The bits of a finger lost for another reason (a regrasp,
        say, that made it slip) count for nothing: it is told nothing."""
        runs, told = self.actuator_runs[node], node in self._commanded or node in self.unable
        for reason, bit in _ACTUATOR_BITS.items():
            runs[reason] = runs[reason] + 1 if told and getattr(state, bit) else 0
        reason = next((reason for reason in _ACTUATOR_BITS if runs[reason] >= self.config.actuator_fault_ticks), None)
        if reason is None:
            self.unable.pop(node, None)
        elif node not in self.unable:
            self.unable[node] = reason
            self.events[f"fingers_{reason}"] += 1

    def _measure(self, node: int, force: np.ndarray) -> None:
        self.measured[node] = force
        if node in self.known:
            self.known[node].add(force)

    def _note_geometry(self, inputs: TickInputs, out: TickOutputs) -> None:
        """A new geometry version makes its finger lost (its setpoints would be
        computed for the old contact) until the new grasp's plan is ready; it
        then comes back through the new full grasp. A geometry that makes no
        grasp keeps the finger lost until a valid version arrives."""
        changed = {geometry.node for geometry in inputs.geometries
                   if geometry.node in self.geometries and geometry.version != self.geometries[geometry.node].version}
        for node, state in (inputs.late_states | inputs.states).items():
            if node not in self.geometries:
                self._unheard[node] = np.array([state.normal, state.tangent1, state.tangent2]) \
                    if state.in_contact else np.zeros(3)
        # a finger unheard at start-up, once its geometry and its measured force are in
        joined = {geometry.node: geometry for geometry in inputs.geometries
                  if geometry.node not in self.geometries and geometry.node in self._unheard}
        for node, geometry in joined.items():
            self._take_in(node, geometry)
        for geometry in inputs.geometries:
            if geometry.node in changed:
                self.geometries[geometry.node] = geometry
                self._note_columns(geometry.node)
        if changed or joined:
            for job in (self._regrasp, self._sub_grasps_job):
                if job is not None:
                    job.cancel()
            self._replaced_budgets = dict(self.budgets)
            self.regrasping |= changed
            for node in changed:  # computed for the old contact: never sent again
                self.last_valid.pop(node, None)
            self._submit_regrasp()
            self.regrasp_started = self.tick
            self.events["regrasps"] += bool(changed)
        self._take_sub_grasps()
        if self._regrasp is None or not self._regrasp.done():
            return
        try:
            plans, can_balance, budgets = self._regrasp.result()
        except Exception:  # bad geometry from the wire, no grasp: the fingers stay lost until a valid one
            self.events["regrasps_failed"] += 1
        else:
            # the plans without every regrasped finger hold; the others are prepared again in the worker
            kept = {} if self.joining else {lost: kept for lost, kept in self.sub_grasps.plans.items()
                                            if self.regrasping <= lost}
            still_lost = self._lost_elsewhere()
            if still_lost not in plans | kept:  # another finger was lost meanwhile: plan again without it
                self._submit_regrasp()
                return
            self.sub_grasps = SubGrasps(plans | kept, 0.0,
                                        can_balance | {lost: self.sub_grasps.can_balance[lost] for lost in kept})
            self.budgets = budgets | {lost: self.budgets[lost] for lost in kept if lost in self.budgets}
            self.found |= self.regrasping | self.joining
            self.regrasping, self.joining = set(), set()
            self.entered = False  # the iterate is on the old plan: the new one is entered this tick
            if self.lost not in self.sub_grasps.plans:
                self.lost = still_lost  # never the full grasp while a finger is lost
            self._sub_grasps_job = self._executor.submit(self._regrasped_sub_grasps, plans[frozenset()],
                                                         self.wrench.copy(), self._replaced_budgets)
        self.regrasp_ticks.append(self.tick - self.regrasp_started)
        self._regrasp = None

    def _lost_elsewhere(self) -> frozenset:
        """The lost fingers whose geometry is not being regrasped: they stay
        lost through a regrasp, its new grasp planned without them."""
        return self.lost - self.regrasping - self.found

    def _take_in(self, node: int, geometry: ContactGeometry) -> None:
        """A finger that appeared after start-up (silent then, a dropout
        say): it holds its measured force, a known one, outside the plan
        until the grasp with it is ready, then returns through it as a
        regrasped finger does."""
        self.geometries[node] = geometry
        self.nodes = sorted([*self.nodes, node])
        self.last_seen[node] = self.tick
        self.node_states[node] = NodeState.OPERATIONAL  # it answered SYNC; its heartbeat corrects that
        self.measured[node] = self._unheard.pop(node)
        self.silent_share = np.zeros(6)  # its own measured force from now on
        self.actuator_runs[node] = Counter()
        self._note_columns(node)
        self.joining.add(node)
        self.events["fingers_joined"] += 1

    def _submit_regrasp(self) -> None:
        """Hand the reported geometries to the worker, for the new full plan
        and its plan without the fingers lost elsewhere."""
        options = self.plan.options | {"q_format": self.config.q_format}
        self._regrasp = self._executor.submit(self._regrasped, dict(self.geometries), options, self.wrench.copy(),
                                              self._lost_elsewhere(), self._replaced_budgets)

    def _note_versions(self, inputs: TickInputs, out: TickOutputs) -> None:
        """Every state frame names the geometry version its finger holds; a
        finger that reports one the controller does not hold (a regrasp whose
        pages are lost or still coming) is lost from that tick, is never sent
        a setpoint of the old geometry again, and is asked for its geometry."""
        for node, state in (inputs.late_states | inputs.states).items():
            if node not in self.geometries:  # a finger unheard at start-up: its geometry takes it in
                out.geometry_wanted.append(node)
                continue
            if state.geometry_version == self.geometries[node].version:
                self.mismatched.discard(node)
                continue
            if node not in self.mismatched:
                self.mismatched.add(node)
                self.events["geometry_mismatches"] += 1
                self.last_valid.pop(node, None)
            out.geometry_wanted.append(node)

    def _note_columns(self, node: int) -> None:
        """W's columns (6, 3) of the geometry finger ``node`` reports; the old
        ones if it makes no contact frame (a failed regrasp says why)."""
        with np.errstate(all="ignore"):
            columns = build_grasp_matrix([contact_of(self.geometries[node])])
        if np.all(np.isfinite(columns)):
            self.columns[node] = columns

    def _take_sub_grasps(self) -> None:
        """The regrasped grasp's sub-grasps, once the worker has them."""
        job = self._sub_grasps_job
        if job is None or not job.done():
            return
        self._sub_grasps_job = None
        if not job.cancelled() and job.exception() is None and job.result()[0].full is self.sub_grasps.full:
            self.sub_grasps, self.budgets = job.result()
