# A finger's watchdog: a consumer of the controller's heartbeat (CiA 301 object 0x1016) and a setpoint timeout.
"""What a finger does when the controller goes quiet.

Two monitors per finger, both only while the finger is operational (any
lifecycle change disarms them, and so does a dropout):

* the heartbeat consumer watches the controller's heartbeat (node 16). As
  CiA 301 says of object 0x1016, monitoring starts with the first heartbeat
  received; it expires ``heartbeat_timeout_s`` after the last one, with the
  EMCY code 0x8130, "life guard error or heartbeat error". ``"auto"`` (the
  default) is HEARTBEAT_PERIODS of the controller's heartbeat period, the
  DBC's 100 ms or its tick if that is longer (it sends its heartbeat at the
  start of a tick): 0.3 s at 250 Hz, 0.6 s at 5 Hz.
* the setpoint monitor watches the finger's own setpoints (its RPDO). It arms
  with a setpoint taken once the finger has seen the controller tick (two of
  its CONTROLLER_STATUS frames, one per tick): a script or a tool that only
  pokes setpoints is not a controller, and a finger waiting at start-up never
  trips. Each setpoint taken restarts it, and so does a status frame that
  marks this finger lost (the controller withholds its setpoints on purpose,
  and says so every tick). It expires ``setpoint_timeout_s`` after that, with
  the EMCY code 0x8250, "RPDO timeout". ``"auto"`` (the default) is
  SETPOINT_PERIODS of the controller's tick, and at least SETPOINT_PERIODS
  of the DBC's SYNC cycle: 20 ms at the default 250 Hz, 1 s at 5 Hz.

The controller's tick is the longest of the last TICK_WINDOW intervals
between its status frames that the finger heard (one missed cycle makes the
timeouts longer for a while, not a trip).

An expiry is a trip: one EMCY, the finger's heartbeat error code set to it,
both monitors disarmed (the silence that follows is no tick interval). The
finger stays operational (a trip is not FAULT, which would make it ignore
setpoints until a reset): it answers SYNC without the fault bit, holds its
last applied force for ``hold_s``, then does ``then``: "hold" keeps it,
"ramp_down" sets its target to zero so the force decays through the
actuator's lag, "open" drops it to zero at once.

The next setpoint it takes ends the trip (resume): that setpoint is applied
as any other, through the lag, and arms the setpoint monitor again at once
(the heartbeat consumer arms with the next heartbeat). A controller that
takes the EMCY for a finger fault gets the finger back when its next
periodic heartbeat says operational; no "error reset" EMCY (code 0x0000) is
sent on resume, as any EMCY reads as a fault.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from hand_protocol import database

#: CiA 301 emergency error code: life guard error or heartbeat error.
HEARTBEAT_ERROR = 0x8130
#: CiA 301 emergency error code: RPDO timeout (here: the finger's setpoint).
SETPOINT_TIMEOUT_ERROR = 0x8250
#: Error register (object 0x1001) sent with either: generic error and communication error (bits 0 and 4).
ERROR_REGISTER = 0x11
#: What a tripped finger does once ``hold_s`` has passed.
THEN_BEHAVIOURS = ("hold", "ramp_down", "open")
#: The automatic heartbeat timeout covers this many of the controller's heartbeat periods.
HEARTBEAT_PERIODS = 3
#: The automatic setpoint timeout covers this many controller ticks.
SETPOINT_PERIODS = 5
#: The automatic setpoint timeout looks at the longest of this many recent tick intervals.
TICK_WINDOW = 8
#: The controller's heartbeat period and its SYNC cycle (s), from the DBC (GenMsgCycleTime, ms).
HEARTBEAT_PERIOD_S = database().get_message_by_name("CONTROLLER_HEARTBEAT").cycle_time / 1000
SYNC_PERIOD_S = database().get_message_by_name("SYNC").cycle_time / 1000


@dataclass(frozen=True)
class WatchdogConfig:
    """heartbeat_timeout_s: s without a controller heartbeat before a trip,
    setpoint_timeout_s: s without a setpoint, each a number or "auto"
    (module docstring); hold_s: s a tripped finger holds its force before
    ``then`` ("hold", "ramp_down" or "open")."""

    heartbeat_timeout_s: float | str = "auto"
    setpoint_timeout_s: float | str = "auto"
    hold_s: float = 0.5
    then: str = "hold"


@dataclass(frozen=True)
class Trip:
    """A monitor that expired: its EMCY code and its timeout (s)."""

    code: int
    timeout_s: float


class FingerWatchdog:
    """One finger's monitors; ``config`` None switches them off (they never
    arm). Times are s of the simulator's clock."""

    def __init__(self, config: WatchdogConfig | None):
        self.config = config
        self.trips = 0
        self.disarm()

    def disarm(self) -> None:
        """Forget the controller: no monitor armed, no tick known, no trip in progress."""
        self.heartbeat_at: float | None = None  # the last controller heartbeat; None: not armed
        self.setpoint_at: float | None = None  # the last setpoint (or lost mark); None: not armed
        self.status_at: float | None = None  # the last status frame, None after a trip
        self.ticks: deque = deque(maxlen=TICK_WINDOW)  # intervals between status frames, s
        self.tripped: Trip | None = None

    def heard_heartbeat(self, now: float) -> None:
        """The controller's heartbeat at ``now``: arms or restarts the consumer."""
        if self.config is not None:
            self.heartbeat_at = now

    def heard_status(self, now: float, lost: bool) -> None:
        """The controller's status frame at ``now``; ``lost``: it marks this
        finger lost, so no setpoint is due (an armed setpoint monitor restarts)."""
        if self.config is None:
            return
        if self.status_at is not None:
            self.ticks.append(now - self.status_at)
        self.status_at = now
        if lost and self.setpoint_at is not None:
            self.setpoint_at = now

    def took_setpoint(self, now: float) -> None:
        """A setpoint taken at ``now``: it ends a trip, and once the
        controller's tick is known arms or restarts the setpoint monitor."""
        self.tripped = None
        if self.config is not None and self.ticks:
            self.setpoint_at = now

    def heartbeat_timeout_s(self) -> float:
        """The heartbeat timeout (s): the configured one, or "auto"'s."""
        if self.config.heartbeat_timeout_s != "auto":
            return self.config.heartbeat_timeout_s
        return HEARTBEAT_PERIODS * max(HEARTBEAT_PERIOD_S, max(self.ticks, default=0.0))

    def setpoint_timeout_s(self) -> float:
        """The setpoint timeout (s): the configured one, or "auto"'s."""
        if self.config.setpoint_timeout_s != "auto":
            return self.config.setpoint_timeout_s
        return SETPOINT_PERIODS * max(SYNC_PERIOD_S, max(self.ticks, default=0.0))

    def deadline(self) -> float | None:
        """When the first armed monitor expires (s); None: none armed or tripped."""
        if self.tripped is not None:
            return None
        due = []
        if self.heartbeat_at is not None:
            due.append(self.heartbeat_at + self.heartbeat_timeout_s())
        if self.setpoint_at is not None:
            due.append(self.setpoint_at + self.setpoint_timeout_s())
        return min(due, default=None)

    def expire(self, now: float) -> Trip | None:
        """The trip that starts at ``now``, if a monitor has expired (the
        heartbeat's first); it disarms both monitors, keeping the tick known."""
        if self.tripped is not None:
            return None
        trip = None
        if self.heartbeat_at is not None and now >= self.heartbeat_at + (timeout := self.heartbeat_timeout_s()):
            trip = Trip(HEARTBEAT_ERROR, timeout)
        elif self.setpoint_at is not None and now >= self.setpoint_at + (timeout := self.setpoint_timeout_s()):
            trip = Trip(SETPOINT_TIMEOUT_ERROR, timeout)
        if trip is not None:
            self.heartbeat_at = self.setpoint_at = self.status_at = None
            self.tripped = trip
            self.trips += 1
        return trip
