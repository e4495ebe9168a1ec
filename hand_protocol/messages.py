# Typed messages of the hand protocol, one dataclass per DBC message kind.
"""The protocol's messages as plain data.

Each class names the DBC message it maps to (``message_name``) and the DBC
signal behind each field (``SIGNALS``); :mod:`hand_protocol.codec` turns them
into frames and back. Forces are in N, positions in m, torques in N m.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, make_dataclass
from typing import ClassVar

from .database import CONTROLLER_NODE, WRENCH_NODE


class NmtCommand(enum.IntEnum):
    """CANopen NMT command specifiers."""

    START = 1
    STOP = 2
    ENTER_PREOPERATIONAL = 128
    RESET_NODE = 129
    RESET_COMMUNICATION = 130


class NodeState(enum.IntEnum):
    """Lifecycle state in a heartbeat (CANopen values, plus FAULT)."""

    BOOT = 0
    STOPPED = 4
    OPERATIONAL = 5
    FAULT = 64
    PRE_OPERATIONAL = 127


def _node_name(node: int, kind: str) -> str:
    if node == WRENCH_NODE:
        return f"WRENCH_{kind}"
    if node == CONTROLLER_NODE:
        return f"CONTROLLER_{kind}"
    return f"FINGER_{node}_{kind}"


@dataclass(frozen=True)
class Nmt:
    """Network management from the controller; node 0 addresses all nodes."""

    command: NmtCommand
    node: int
    SIGNALS: ClassVar[dict[str, str]] = {"command": "NmtCommand", "node": "NmtNode"}

    def message_name(self) -> str:
        return "NMT"


#: Geometry versions cycle 0..GEOMETRY_VERSIONS-1 (3 bits in pages and state frames).
GEOMETRY_VERSIONS = 8
#: CiA 301 object 0x1019: the SYNC counter runs 1..SYNC_OVERFLOW, then starts at 1 again.
SYNC_OVERFLOW = 240


@dataclass(frozen=True)
class Sync:
    """Start of a control tick (CiA 301 SYNC). count: 1..240 (DLC 1), or
    None for the counter-less SYNC (DLC 0); the tick itself travels in
    :class:`ControllerStatus`."""

    count: int | None = None
    SIGNALS: ClassVar[dict[str, str]] = {"count": "SyncCounter"}

    @staticmethod
    def of_tick(tick: int) -> "Sync":
        """The SYNC of tick ``tick`` (0, 1, ...): its counter cycles 1..240."""
        return Sync(tick % SYNC_OVERFLOW + 1)

    def answer_counter(self, previous: int) -> int:
        """The E2E counter (0..15) of a frame answering this SYNC: the SYNC
        counter mod 16, or ``previous`` + 1 for a SYNC without a counter."""
        return (previous + 1) % 16 if self.count is None else self.count % 16

    def answer_count(self, previous: int) -> int:
        """The counter (1..240) of a CAN FD :class:`Wrench` answering this
        SYNC: the SYNC counter itself, or ``previous`` + 1 (240 wraps to 1)
        for a SYNC without a counter."""
        return previous % SYNC_OVERFLOW + 1 if self.count is None else self.count

    def message_name(self) -> str:
        return "SYNC"


@dataclass(frozen=True)
class ContactState:
    """A finger's measured contact force (N, contact frame, 2 mN steps) and
    status bits. counter: the E2E counter, which is the counter of the SYNC
    that this frame answers mod 16 (240 is a multiple of 16, so it still
    steps by one per SYNC across the SYNC counter's wrap), or the next
    rolling value when the SYNC came without one; geometry_version: the
    version (0..7) of the geometry the finger holds now."""

    node: int
    counter: int
    normal: float
    tangent1: float
    tangent2: float
    in_contact: bool = True
    slip: bool = False
    saturated: bool = False
    fault: bool = False
    geometry_version: int = 0
    SIGNALS: ClassVar[dict[str, str]] = {
        "normal": "MeasuredNormal", "tangent1": "MeasuredTangent1", "tangent2": "MeasuredTangent2",
        "in_contact": "InContact", "slip": "Slip", "saturated": "Saturated", "fault": "Fault",
        "geometry_version": "GeometryVersion"}

    def message_name(self) -> str:
        return _node_name(self.node, "STATE")


@dataclass(frozen=True)
class ForceSetpoint:
    """The force (N, contact frame) the controller commands to a finger."""

    node: int
    counter: int
    normal: float
    tangent1: float
    tangent2: float
    SIGNALS: ClassVar[dict[str, str]] = {
        "normal": "SetpointNormal", "tangent1": "SetpointTangent1", "tangent2": "SetpointTangent2"}

    def message_name(self) -> str:
        return _node_name(self.node, "SETPOINT")


@dataclass(frozen=True)
class WrenchForce:
    """Force part of f_ext in N, object frame; pairs with the WrenchTorque
    of the same counter. wire: the frame's integers (fx, fy, fz) as they
    were on the wire, set by decode (see :func:`hand_protocol.wire_scales`)."""

    counter: int
    fx: float
    fy: float
    fz: float
    wire: tuple[int, ...] | None = field(default=None, compare=False)
    SIGNALS: ClassVar[dict[str, str]] = {"fx": "WrenchFx", "fy": "WrenchFy", "fz": "WrenchFz"}

    def message_name(self) -> str:
        return "WRENCH_FORCE"


@dataclass(frozen=True)
class WrenchTorque:
    """Torque part of f_ext in N m about the object's centre of mass.
    wire: the frame's integers (tx, ty, tz), set by decode."""

    counter: int
    tx: float
    ty: float
    tz: float
    wire: tuple[int, ...] | None = field(default=None, compare=False)
    SIGNALS: ClassVar[dict[str, str]] = {"tx": "WrenchTx", "ty": "WrenchTy", "tz": "WrenchTz"}

    def message_name(self) -> str:
        return "WRENCH_TORQUE"


@dataclass(frozen=True)
class GeometryPage:
    """One page of a finger's contact geometry, a message of its own
    (``FINGER_<node>_GEOMETRY_<KIND>``); all four pages of one geometry
    share ``version`` (0..GEOMETRY_VERSIONS-1), which the finger's state
    frames carry too. counter: 4-bit rolling counter of the E2E
    protection, per page (keyword only)."""

    node: int
    version: int
    counter: int = field(default=0, kw_only=True)
    PAGE: ClassVar[int] = -1
    KIND: ClassVar[str] = ""
    SIGNALS: ClassVar[dict[str, str]] = {}

    def message_name(self) -> str:
        return _node_name(self.node, f"GEOMETRY_{self.KIND}")


@dataclass(frozen=True)
class VectorPage(GeometryPage):
    """A page carrying one 3-vector (x, y, z)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class PositionPage(VectorPage):
    """Page 0: contact position in m, object frame."""

    KIND: ClassVar[str] = "POSITION"
    PAGE: ClassVar[int] = 0
    SIGNALS: ClassVar[dict[str, str]] = {"x": "PositionX", "y": "PositionY", "z": "PositionZ"}


class NormalPage(VectorPage):
    """Page 1: unit contact normal (into the object)."""

    KIND: ClassVar[str] = "NORMAL"
    PAGE: ClassVar[int] = 1
    SIGNALS: ClassVar[dict[str, str]] = {"x": "NormalX", "y": "NormalY", "z": "NormalZ"}


class TangentPage(VectorPage):
    """Page 2: unit first tangent."""

    KIND: ClassVar[str] = "TANGENT"
    PAGE: ClassVar[int] = 2
    SIGNALS: ClassVar[dict[str, str]] = {"x": "Tangent1X", "y": "Tangent1Y", "z": "Tangent1Z"}


@dataclass(frozen=True)
class FrictionPage(GeometryPage):
    """Page 3: friction coefficient and frame handedness (tangent2 =
    normal x tangent1, negated when left-handed)."""

    mu: float = 0.0
    left_handed: bool = False
    KIND: ClassVar[str] = "FRICTION"
    PAGE: ClassVar[int] = 3
    SIGNALS: ClassVar[dict[str, str]] = {"mu": "Mu", "left_handed": "LeftHanded"}


GEOMETRY_PAGES: dict[int, type[GeometryPage]] = {
    page.PAGE: page for page in (PositionPage, NormalPage, TangentPage, FrictionPage)}


@dataclass(frozen=True)
class GeometryRequest:
    """Asks finger ``node`` (0: every finger) to send its geometry pages."""

    node: int
    SIGNALS: ClassVar[dict[str, str]] = {"node": "GeometryRequestNode"}

    def message_name(self) -> str:
        return "GEOMETRY_REQUEST"


@dataclass(frozen=True)
class Heartbeat:
    """A node's lifecycle state and last error code (fingers 1-8, wrench
    source 9, controller 16)."""

    node: int
    state: NodeState
    error_code: int = 0
    SIGNALS: ClassVar[dict[str, str]] = {"state": "NodeState", "error_code": "ErrorCode"}

    def message_name(self) -> str:
        return _node_name(self.node, "HEARTBEAT")


#: CiA 301's emergency error code 0x0000, "error reset or no error": the
#: node's error is gone (it sends this when it leaves its error state).
EMCY_ERROR_RESET = 0x0000


@dataclass(frozen=True)
class Emergency:
    """A CANopen emergency of a finger (1-8) or the wrench source (9)."""

    node: int
    code: int
    register: int = 0
    detail: int = 0
    SIGNALS: ClassVar[dict[str, str]] = {"code": "EmergencyCode", "register": "ErrorRegister",
                                         "detail": "ErrorDetail"}

    def message_name(self) -> str:
        return _node_name(self.node, "EMERGENCY")


@dataclass(frozen=True)
class ControllerStatus:
    """Once per tick: tick counter, iterations of (17) used, overruns so far
    (saturating at 63), fault flags (bit field), the cost of the sent
    setpoints, and the fingers taken out of control (bit n-1 for finger n:
    lost, their load moved to the others)."""

    tick: int
    iterations: int
    overruns: int
    faults: int
    cost: float
    lost_fingers: int = 0
    SIGNALS: ClassVar[dict[str, str]] = {"tick": "StatusTick", "iterations": "StatusIterations",
                                         "overruns": "StatusOverruns", "faults": "StatusFaults",
                                         "cost": "StatusCost", "lost_fingers": "StatusLostFingers"}

    def message_name(self) -> str:
        return "CONTROLLER_STATUS"


# --- the CAN FD profile: frames longer than 8 bytes, E2E profile 5 ------------------------------

@dataclass(frozen=True)
class Wrench:
    """The whole f_ext in one CAN FD frame: force (N, object frame) and
    torque (N m about the centre of mass). counter: the counter (1..240) of
    the SYNC this frame answers, which profile 5's 8-bit counter carries
    whole (not mod 16: a frame up to 239 SYNCs late is still told apart).
    wire: the integers (fx, fy, fz in mN, tx, ty, tz in 0.1 mN m) as they
    were on the wire, set by decode."""

    counter: int
    fx: float
    fy: float
    fz: float
    tx: float
    ty: float
    tz: float
    wire: tuple[int, ...] | None = field(default=None, compare=False)
    SIGNALS: ClassVar[dict[str, str]] = {"fx": "WrenchFx", "fy": "WrenchFy", "fz": "WrenchFz",
                                         "tx": "WrenchTx", "ty": "WrenchTy", "tz": "WrenchTz"}

    def message_name(self) -> str:
        return "WRENCH"


#: node 1..8 -> the names of its (normal, tangent1, tangent2) fields in :class:`AllSetpoints`.
_SETPOINT_NAMES = {node: tuple(f"{component}_{node}" for component in ("normal", "tangent1", "tangent2"))
                   for node in range(1, 9)}


def _setpoint_fields() -> list[tuple[str, str, object]]:
    return [(name, "float", field(default=0.0)) for names in _SETPOINT_NAMES.values() for name in names]


def _setpoint_signals() -> dict[str, str]:
    names = {"normal": "SetpointNormal", "tangent1": "SetpointTangent1", "tangent2": "SetpointTangent2"}
    return {"mask": "FingerMask", **{f"{component}_{node}": f"{names[component]}_{node}"
                                       for node in range(1, 9) for component in names}}


class _AllSetpointsMethods:
    """The methods of :class:`AllSetpoints` (a dataclass made field by field below)."""

    @classmethod
    def of(cls, counter: int, setpoints: dict) -> "AllSetpoints":
        """The frame of ``setpoints`` (node 1..8 -> (normal, tangent1,
        tangent2) N); the other fingers' mask bits stay clear."""
        values = {}
        for node, force in setpoints.items():
            if node not in _SETPOINT_NAMES:
                raise ValueError(f"AllSetpoints: node must be 1..8, got {node}")
            values.update(zip(_SETPOINT_NAMES[node], map(float, force)))
        return cls(counter, sum(1 << (node - 1) for node in setpoints), **values)

    def forces(self) -> dict[int, tuple[float, float, float]]:
        """node -> (normal, tangent1, tangent2) N, for the fingers in the mask."""
        return {node: (getattr(self, f"normal_{node}"), getattr(self, f"tangent1_{node}"),
                       getattr(self, f"tangent2_{node}"))
                for node in range(1, 9) if self.mask >> (node - 1) & 1}

    def message_name(self) -> str:
        return "SETPOINT_ALL"


#: The force setpoints of all fingers in one CAN FD frame (``SETPOINT_ALL``):
#: counter (profile 5's rolling 8-bit counter), mask (bit n-1: finger n has
#: a setpoint in this frame), then ``normal_n``, ``tangent1_n``,
#: ``tangent2_n`` in N, contact frame, for n = 1..8 (0 where not in the mask).
AllSetpoints = make_dataclass("AllSetpoints", [("counter", "int"), ("mask", "int"), *_setpoint_fields()],
                              bases=(_AllSetpointsMethods,), frozen=True,
                              namespace={"SIGNALS": _setpoint_signals(), "__module__": __name__,
                                         "__doc__": "The force setpoints of all fingers in one CAN FD frame."})
