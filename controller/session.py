# Start-up and one controller run: discover the fingers, check the bus load, build the grasp, tick, report.
"""A controller session over a bus handed in from outside.

Start-up joins the bus as it is, fresh or running (a controller that
replaces one that died): a geometry request, then the fingers' geometry
pages and every node's heartbeat; NMT start only to the nodes that are not
operational; one SYNC for the current contact states and wrench. Joining
a running hand it waits, up to ``config.join_wait_s``, for a finger heard
of without geometry or one the measured forces say is missing (they miss
the wrench), then starts with whoever answered, the missing share of the
wrench held (:func:`_join`, :func:`prepare_core`). The held
grasp (projector, internal force) starts from the forces the fingers
measure when the least shift that balances the wrench leaves them inside
every cone by the margin and within the limits (bumpless), else from the
configured initial forces, else from phase I and the offline optimum. The
bus load of the configuration is stated and a tick rate the bitrate cannot
carry is refused, on classic CAN or in the CAN FD profile (``config.fd``).
With ``config.auth`` the frames that carry forces travel secured under the
links' keys (:mod:`hand_protocol.secoc`), handed to :func:`start` apart
from the config so that no report or log ever holds them.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Callable

import can
import numpy as np

from hand_protocol import (CONTROLLER_NODE, WRENCH_NODE, BusLoadConfig, ContactGeometry, GeometryRequest, Heartbeat,
                           Nmt, NmtCommand, NodeState, bus_load, check_bus_load)
from hand_protocol.secoc import Keys, SecOC, node_name

from .buslog import BusLog
from .config import ControllerConfig
from .core import ControllerCore, shifted_wrench
from .fixedpoint.check import SetpointLimits
from .grasp_model import GraspPlan, start_grasp
from .loop import TickLoop, TickRecord
from .optim import GraspError
from .port import BusPort, TickInputs
from .realtime import RealtimeOptions, apply_realtime, release_realtime
from .report import build_report
from .optim.projection import AffineSet
from .safety import setpoint_problems, wire_resolution_n
from .stop_signals import StopOnSignals

#: After the last new geometry page, wait this long for more fingers (s).
GEOMETRY_SETTLE_S = 0.15
#: Ask again for geometry this often while fingers are missing (s).
GEOMETRY_RETRY_S = 0.25
#: A running hand's measured forces that miss the wrench by more than this (N) leave a finger unheard.
BUMPLESS_N = 0.05
#: After the last tick, wait this long for its answers before the final count (s).
FINAL_DRAIN_S = 0.05


class StartupError(GraspError):
    """The finger bus did not answer as needed to start."""


@dataclass
class Session:
    """What a run leaves: the loop, its core and port, and the start-up facts."""

    loop: TickLoop
    port: BusPort
    core: ControllerCore
    config: ControllerConfig
    bus_load: float
    load_warning: str | None
    realtime: dict = field(default_factory=dict)
    stop: dict | None = None  # how a run stopped by a signal ended (see run)
    takeover: dict = field(default_factory=dict)  # how start-up found the bus (see start)


def start(bus: can.BusABC, config: ControllerConfig, *, clock: Callable[[], float] = time.perf_counter,
          sleep: Callable[[float], None] = time.sleep, log: BusLog | None = None,
          keys: Keys | None = None) -> Session:
    """Discover the fingers and prepare the loop; raises StartupError or BusLoadError.
    ``log``: record every frame of the session (start-up included); ``keys``:
    with ``config.auth``, the key of every finger found and of the wrench source."""
    if config.auth and keys is None:
        raise StartupError("auth: the frames travel secured, and no keys were given")
    port = BusPort(bus, clock, log, config.max_delta_counter, config.max_drain_frames, fd=config.fd,
                   secoc=SecOC(keys) if config.auth else None)
    port.send(Heartbeat(CONTROLLER_NODE, NodeState.BOOT))  # CiA 301 boot-up: the fingers judge its counters afresh
    geometries: dict[int, ContactGeometry] = {}
    heartbeats: dict[int, NodeState] = {}
    _discover(port, config, geometries, heartbeats, clock() + config.geometry_timeout_s, clock, sleep)
    if not geometries or (config.fingers is not None and len(geometries) < config.fingers):
        raise StartupError(f"{len(geometries)} fingers sent their geometry within {config.geometry_timeout_s} s"
                           + (f", expected {config.fingers}" if config.fingers else ""))
    operational = sorted(node for node, state in heartbeats.items() if state == NodeState.OPERATIONAL)
    load, warning = _checked_load(config, geometries, keys)
    found = len(geometries)
    inputs, join = _join(port, config, geometries, heartbeats, clock, sleep)
    if len(geometries) > found:  # fingers that answered while it waited
        load, warning = _checked_load(config, geometries, keys)
    unheard = join["timed_out"] and join["measured_miss_n"] is not None and join["measured_miss_n"] > BUMPLESS_N
    core = prepare_core(config, geometries, inputs, clock, unheard=unheard)
    join["silent_share"] = [float(value) for value in core.silent_share]
    loop = TickLoop(port, core, config, clock=clock, sleep=sleep)
    takeover = {"operational_at_start": operational, "nmt_start_to": join.pop("nmt_start_to"),
                "start_point": core.start_point, "join": join,
                "measured_n": {node: [state.normal, state.tangent1, state.tangent2]
                               for node, state in sorted(inputs.states.items())}}
    return Session(loop, port, core, config, load.load, warning, takeover=takeover)


def _checked_load(config: ControllerConfig, geometries: dict[int, ContactGeometry], keys: Keys | None):
    """The bus load of these fingers and its warning (raises BusLoadError
    for a tick rate the bitrate cannot carry, StartupError for a finger without a key)."""
    if config.auth and (missing := keys.missing([*sorted(geometries), WRENCH_NODE])):
        raise StartupError(f"auth: no key for {', '.join(map(node_name, missing))}")
    load = bus_load(BusLoadConfig(len(geometries), config.tick_hz, config.bitrate, fd=config.fd,
                                  data_bitrate=config.data_bitrate, auth=config.auth))
    return load, check_bus_load(load, config.warn_load)


def _discover(port: BusPort, config: ControllerConfig, geometries: dict[int, ContactGeometry],
              heartbeats: dict[int, NodeState], deadline: float, clock: Callable[[], float],
              sleep: Callable[[float], None]) -> None:
    """Ask for geometry until every finger that sent it has settled (or
    ``config.fingers`` are in) and each of them and the wrench source has
    sent a heartbeat, or ``deadline`` (clock s); fills ``geometries`` and ``heartbeats``."""
    last_new = asked = None
    while clock() < deadline:
        heard = all(node in heartbeats for node in [*geometries, WRENCH_NODE])
        if config.fingers is None and last_new is not None and clock() - last_new >= GEOMETRY_SETTLE_S and heard:
            break
        if config.fingers is not None and len(geometries) >= config.fingers and heard:
            break
        if asked is None or clock() - asked >= GEOMETRY_RETRY_S:
            port.send(GeometryRequest(0))
            asked = clock()
        sleep(0.01)
        drained = port.drain()
        heartbeats |= drained.heartbeats
        for geometry in drained.geometries:
            if geometry.node not in geometries:  # a finger's pages again (each request) are nobody new
                last_new = clock()
            geometries[geometry.node] = geometry


def _join(port: BusPort, config: ControllerConfig, geometries: dict[int, ContactGeometry],
          heartbeats: dict[int, NodeState], clock: Callable[[], float],
          sleep: Callable[[float], None]) -> tuple[TickInputs, dict]:
    """NMT start to the nodes not operational, then one SYNC for the contact
    states and the wrench; while a finger is silent (heard of, by heartbeat
    or state, without its geometry) or the measured forces of a running hand
    miss the wrench by more than ``BUMPLESS_N`` (a finger that touches the
    object has not answered), ask for geometry and SYNC again, for at most
    ``config.join_wait_s`` s. Returns the last SYNC's inputs and how the
    join went (for the report's ``takeover.join``)."""
    started: list[int] = []
    waited_from, geometry_deadline = clock(), clock() + config.join_wait_s
    while True:
        operational = {node for node, state in heartbeats.items() if state == NodeState.OPERATIONAL}
        starting = [node for node in [*sorted(geometries), WRENCH_NODE] if node not in operational | set(started)]
        for node in starting:  # a node without a heartbeat yet is started too
            port.send(Nmt(NmtCommand.START, node))
        started += starting
        port.send_sync()
        inputs = port.gather(clock() + config.wrench_timeout_s, sorted(geometries), TickInputs())
        if inputs.wrench is None:
            raise StartupError(f"no wrench from the wrench source within {config.wrench_timeout_s} s of SYNC")
        heartbeats |= inputs.heartbeats
        for geometry in inputs.geometries:
            geometries[geometry.node] = geometry
        silent = sorted({*heartbeats, *inputs.states} - {*geometries, WRENCH_NODE, CONTROLLER_NODE})
        miss = _measured_miss_n(geometries, inputs, config) if operational else None
        waiting = bool(silent) or (miss is not None and miss > BUMPLESS_N)
        if not waiting or clock() >= geometry_deadline:
            break
        before = len(geometries)
        _discover(port, config, geometries, heartbeats, geometry_deadline, clock, sleep)
        if len(geometries) == before:  # nobody new until the wait ran out: start with whoever answered
            port.send_sync()
            inputs = port.gather(clock() + config.wrench_timeout_s, sorted(geometries), TickInputs())
            if inputs.wrench is None:
                raise StartupError(f"no wrench from the wrench source within {config.wrench_timeout_s} s of SYNC")
            break
    return inputs, {"nmt_start_to": started, "waited_s": clock() - waited_from, "silent": silent,
                    "measured_miss_n": miss, "timed_out": waiting}


def _measured_miss_n(geometries: dict[int, ContactGeometry], inputs: TickInputs,
                     config: ControllerConfig) -> float | None:
    """How far (N, the largest component of the least shift) the measured
    forces of the fingers in ``geometries`` are from balancing the wrench;
    None when one of them did not answer in contact (no measurement)."""
    plan = GraspPlan(geometries, margin=config.cone_margin_n, kernel="numpy")
    measured = _measured_forces(inputs, plan.nodes)
    if measured is None:
        return None
    problem = dataclasses.replace(plan.problem, external_wrench=np.array(inputs.wrench, float))
    return float(np.max(np.abs(AffineSet(problem).project(measured) - measured)))


def join_note(join: dict) -> str | None:
    """What a start-up whose join wait ran out says (None when nobody was missing)."""
    if not join["timed_out"]:
        return None
    silent = f"finger {', '.join(map(str, join['silent']))} silent" if join["silent"] else \
        f"the measured forces miss the wrench by {join['measured_miss_n']:.3f} N (a finger silent)"
    return f"started after {join['waited_s']:.2f} s with {silent}; a finger that speaks later is taken in"


def prepare_core(config: ControllerConfig, geometries: dict[int, ContactGeometry], inputs: TickInputs,
                 clock: Callable[[], float], executor: concurrent.futures.Executor | None = None, *,
                 unheard: bool = False) -> ControllerCore:
    """The held grasp from the fingers' geometry and the first wrench, its
    sub-grasps (in the core), and the iteration cap K (the configured one,
    or per grasp from its counted cycles on the emulated 68040, in the core).
    ``unheard``: a finger that touches the object is silent (a join wait ran
    out); the wrench its force applies, what the measured forces miss, is
    held as its share (the fingers continue their measured forces) until it joins."""
    margin = config.cone_margin_n + 2 * wire_resolution_n()  # rounding to the wire keeps the margin
    plan = GraspPlan(geometries, margin=margin, wp=config.wp, wi=config.wi, projector=config.projector,
                     arith=config.arith, q_format=config.q_format, kernel=config.kernel,
                     max_force_n=max(config.max_normal_n, config.max_tangential_n),
                     setpoint_limits=SetpointLimits(config.cone_margin_n, config.max_normal_n, config.max_tangential_n))
    start_point, initial = "phase_one", None
    measured = _measured_forces(inputs, plan.nodes)
    share = None if measured is None or not unheard else -(inputs.wrench + plan.grasp_matrix @ measured.ravel())
    wrench, wire = shifted_wrench(np.asarray(inputs.wrench, float), inputs.wrench_wire,
                                  np.zeros(6) if share is None else share)
    for kind, forces in (("measured", measured), ("initial_forces", config.initial_forces)):
        if forces is not None and _balanced_if_valid(plan, wrench, forces, config) is not None:
            start_point, initial = kind, forces
            break
    grasp = start_grasp(plan, wrench, initial_forces=initial, wrench_wire=wire)
    return ControllerCore(config, grasp, geometries, config.max_iterations, clock, executor,
                          start_point=start_point, silent_share=share)


def _measured_forces(inputs: TickInputs, nodes: list[int]) -> np.ndarray | None:
    """(N, 3) N: the contact states' measured forces, when every finger answered in contact."""
    states = [inputs.states.get(node) for node in nodes]
    if any(state is None or not state.in_contact for state in states):
        return None
    return np.array([[state.normal, state.tangent1, state.tangent2] for state in states])


def _balanced_if_valid(plan: GraspPlan, wrench: np.ndarray, forces, config: ControllerConfig) -> np.ndarray | None:
    """``forces`` (3N,) or (N, 3) N moved by the least shift onto W c = -f_ext,
    if they then pass the setpoint check with the plan's margin; else None."""
    problem = dataclasses.replace(plan.problem, external_wrench=np.array(wrench, float))
    balanced = AffineSet(problem).project(np.asarray(forces, float).reshape(-1, 3))
    if setpoint_problems(balanced, plan.mu, plan.margin, config.max_normal_n, config.max_tangential_n):
        return None
    return balanced


def run(session: Session, ticks: int, *, realtime: RealtimeOptions = RealtimeOptions(),
        progress: Callable[[TickRecord], None] | None = None, stop: StopOnSignals | None = None) -> dict:
    """Run the loop for ``ticks`` ticks, or until ``stop`` has a signal
    (then the safe state follows), and return the JSON report."""
    session.realtime = apply_realtime(realtime)
    try:
        session.loop.run(ticks, progress, stop or (lambda: False))
        if stop is not None and stop():
            session.stop = {"signal": stop.received, "after_ticks": session.loop.ticks,
                            "safe_state": session.config.safe_state, "nmt_stop_to": session.loop.stop_safely()}
    finally:
        release_realtime(realtime)
        session.core.close()
    time.sleep(FINAL_DRAIN_S)
    session.port.drain()  # count what answered the last tick, so both sides' counts agree
    if session.port.secoc is not None:
        session.port.secoc.close()  # the freshness accepted, for the next run under these keys
    return build_report(session)
