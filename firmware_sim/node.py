# A simulated finger node: CANopen-style lifecycle, actuator with lag, limit and noise, slip detection.
"""One finger of the simulated hand.

Lifecycle: BOOT at power-up (a boot-up heartbeat), then PRE_OPERATIONAL;
NMT start makes it OPERATIONAL, the only state in which it takes setpoints;
stop, enter-pre-operational and reset work as in CANopen; an emergency puts
it in FAULT until a reset: it ignores setpoints but still measures and
answers SYNC (the fault bit set). In FAULT and in STOPPED it follows the
actuator's ``fault_behaviour``: its force held, or with "limp" decaying to
zero through the lag. Operational, its :class:`~firmware_sim.watchdog.FingerWatchdog`
watches the controller; every lifecycle change disarms it. The actuator
moves the applied force towards the setpoint through a first-order lag
(time constant tau, s) after clamping each component to the force limit
(N; the normal to [0, limit]); the measured force is the applied one plus
seeded Gaussian noise (N).
"""

from __future__ import annotations

import math

import numpy as np

from hand_protocol import (GEOMETRY_VERSIONS, ContactGeometry, ContactState, Heartbeat, NodeState, Sync,
                           geometry_pages)
from hand_protocol.messages import GeometryPage

from .scenario import Actuator, Contact
from .watchdog import FingerWatchdog, WatchdogConfig

#: Applied normal force (N) above which the finger reports contact.
CONTACT_THRESHOLD_N = 0.05
#: A rolling counter's value at boot: the first frame after it carries 0.
COUNTER_AT_BOOT = 15


def cone_margin(force: np.ndarray, mu: float) -> float:
    """mu c1 - |(c2, c3)| in N: positive strictly inside the friction cone."""
    return float(mu * force[0] - math.hypot(force[1], force[2]))


class FingerNode:
    """node: CANopen node id 1..8; contact: its geometry; rng: noise source;
    watchdog: its watchdog's configuration (None: off)."""

    def __init__(self, node: int, contact: Contact, actuator: Actuator, rng: np.random.Generator,
                 watchdog: WatchdogConfig | None = None):
        self.node = node
        self.contact = contact
        self.actuator = actuator
        self.rng = rng
        self.watchdog = FingerWatchdog(watchdog)
        self._state = NodeState.BOOT
        self.geometry_version = 0
        self.target = np.zeros(3)
        self.applied = np.zeros(3)
        self.updated_at = 0.0
        self.saturated = False
        self.in_slip = False
        self.slip_events = 0
        self.counter = COUNTER_AT_BOOT
        self.geometry_counter = COUNTER_AT_BOOT
        self.error_code = 0
        self.setpoints_accepted = 0
        self.setpoints_ignored = 0

    def boot(self, now: float) -> list:
        """Power-up or reset: forces released, counters restarted, boot-up
        heartbeat, then pre-operational with the geometry pages."""
        self.target = np.zeros(3)
        self.applied = np.zeros(3)
        self.updated_at = now
        self.in_slip = self.saturated = False
        self.error_code = 0
        self.counter = COUNTER_AT_BOOT  # a booted node restarts its E2E counters
        self.geometry_counter = COUNTER_AT_BOOT
        self.state = NodeState.BOOT
        boot_up = self.heartbeat()
        self.state = NodeState.PRE_OPERATIONAL
        return [boot_up, *self.geometry()]

    @property
    def state(self) -> NodeState:
        return self._state

    @state.setter
    def state(self, state: NodeState) -> None:
        """A lifecycle change disarms the watchdog."""
        if state != self._state:
            self.watchdog.disarm()
        self._state = state

    def geometry(self) -> list[GeometryPage]:
        """The four geometry pages of the current contact, to be sent now:
        each page has a frame id of its own and the four are always sent
        together, so one counter, advanced per call, serves all four."""
        contact = self.contact
        self.geometry_counter = (self.geometry_counter + 1) % 16
        return geometry_pages(ContactGeometry(self.node, self.geometry_version, contact.position,
                                              contact.normal, contact.tangent1, contact.mu,
                                              contact.left_handed), self.geometry_counter)

    def change_contact(self, contact: Contact) -> list[GeometryPage]:
        """A regrasp: new geometry under the next version number."""
        self.contact = contact
        self.geometry_version = (self.geometry_version + 1) % GEOMETRY_VERSIONS
        return self.geometry()

    def heartbeat(self) -> Heartbeat:
        return Heartbeat(self.node, self.state, self.error_code)

    def fault(self, code: int, now: float) -> None:
        """An emergency at ``now`` (s): the node stops taking setpoints and
        takes its safe behaviour."""
        self._safe_behaviour(now)
        self.state = NodeState.FAULT
        self.error_code = code

    def _safe_behaviour(self, now: float) -> None:
        """The actuator's ``fault_behaviour`` from ``now`` (s): "hold" keeps
        the force, "limp" lets it decay to zero (target zero, through the lag)."""
        if self.actuator.fault_behaviour == "limp":
            self.release(now)
        else:
            self.advance(now)

    def release(self, now: float, at_once: bool = False) -> None:
        """Let go from ``now`` (s): the target becomes zero and the applied
        force decays through the lag, or with ``at_once`` is zero now."""
        self.advance(now)
        self.target = np.zeros(3)
        self.saturated = False
        if at_once:
            self.applied = np.zeros(3)

    @property
    def answers_sync(self) -> bool:
        """Whether it sends its contact state on SYNC: when operational, and
        in FAULT, where it still measures."""
        return self.state in (NodeState.OPERATIONAL, NodeState.FAULT)

    def set_state(self, state: NodeState, now: float) -> None:
        """An NMT transition (start, stop, pre-operational) at ``now`` (s);
        FAULT stays until a reset. Stopped, the node takes its safe behaviour."""
        if self.state == NodeState.FAULT:
            return
        if state == NodeState.STOPPED and self.state != NodeState.STOPPED:
            self._safe_behaviour(now)
        self.state = state

    def command(self, normal: float, tangent1: float, tangent2: float, now: float) -> bool:
        """A setpoint in N; taken only when operational. Returns whether it was."""
        if self.state != NodeState.OPERATIONAL:
            self.setpoints_ignored += 1
            return False
        self.advance(now)
        limit = self.actuator.force_limit_n
        requested = np.array([normal, tangent1, tangent2])
        clamped = np.clip(requested, [0.0, -limit, -limit], [limit, limit, limit])
        self.saturated = bool(np.any(clamped != requested))
        self.target = clamped
        self.setpoints_accepted += 1
        self.watchdog.took_setpoint(now)
        return True

    def contact_state(self, now: float, sync: Sync) -> ContactState:
        """The state frame answering ``sync``: its counter, the geometry
        version held, measured force and status bits."""
        self.advance(now)
        slipping = cone_margin(self.applied, self.contact.mu) < 0 and bool(np.any(self.applied[1:] != 0))
        if slipping and not self.in_slip:
            self.slip_events += 1
        self.in_slip = slipping
        measured = self.applied + self.rng.normal(0.0, self.actuator.noise_n, 3)
        self.counter = sync.answer_counter(self.counter)
        return ContactState(self.node, self.counter, *(float(v) for v in measured),
                            in_contact=bool(self.applied[0] > CONTACT_THRESHOLD_N), slip=slipping,
                            saturated=self.saturated, fault=self.state == NodeState.FAULT,
                            geometry_version=self.geometry_version)

    def advance(self, now: float) -> None:
        """Move the applied force along the first-order lag up to ``now`` (s)."""
        decay = math.exp(-max(0.0, now - self.updated_at) / self.actuator.time_constant_s)
        self.applied = self.target + (self.applied - self.target) * decay
        self.updated_at = now
