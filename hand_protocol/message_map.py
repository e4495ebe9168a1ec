# Which typed message class and node each DBC message is, and how its fields map to signals.
"""The typed side of the codecs, shared by the compiled codec
(:mod:`hand_protocol.codec`) and the cantools reference
(:mod:`hand_protocol.reference`).

A message class names its DBC message (``message_name``) and the signal of
each field (``SIGNALS``); besides those, ``counter`` travels in the E2E
signal ``Counter``, ``version`` in ``GeometryVersion``, ``node`` in the frame
id, and ``wire`` is set on decode to the field signals' wire integers.
"""

from __future__ import annotations

import re
from dataclasses import MISSING, fields
from fractions import Fraction
from functools import lru_cache
from typing import Any

import cantools

from . import messages as m
from .database import CONTROLLER_NODE, WRENCH_NODE, database, secoc_authentic_id
from .errors import EncodeError

_FINGER_KINDS = {"STATE": m.ContactState, "SETPOINT": m.ForceSetpoint, "HEARTBEAT": m.Heartbeat,
                 "EMERGENCY": m.Emergency, **{f"GEOMETRY_{page.KIND}": page for page in m.GEOMETRY_PAGES.values()}}
_SINGLE = {"NMT": m.Nmt, "SYNC": m.Sync, "WRENCH_FORCE": m.WrenchForce, "WRENCH_TORQUE": m.WrenchTorque,
           "GEOMETRY_REQUEST": m.GeometryRequest, "CONTROLLER_STATUS": m.ControllerStatus,
           "WRENCH_HEARTBEAT": m.Heartbeat, "WRENCH_EMERGENCY": m.Emergency,
           "CONTROLLER_HEARTBEAT": m.Heartbeat, "WRENCH": m.Wrench, "SETPOINT_ALL": m.AllSetpoints}
#: dataclass field annotation -> conversion of the decoded signal value
CONVERTERS = {"int": lambda value: int(value), "int | None": lambda value: int(value), "float": float, "bool": bool,
              "NmtCommand": lambda value: m.NmtCommand(int(value)),
              "NodeState": lambda value: m.NodeState(int(value))}
#: fields carried by a signal of their own outside ``SIGNALS``: field -> signal
EXTRA_SIGNALS = {"counter": "Counter", "version": "GeometryVersion"}


@lru_cache(maxsize=1)
def frame_kinds() -> dict[int, tuple[type, int | None]]:
    """frame id -> (message class, node id or None), from the DBC's names;
    the SecOC secured messages, which carry an authentic message's frame
    (:mod:`hand_protocol.secoc`), have no class of their own."""
    plan = {}
    for message in database().messages:
        if secoc_authentic_id(message) is not None:
            continue
        finger = re.fullmatch(r"FINGER_(\d)_([A-Z_]+)", message.name)
        if finger:
            plan[message.frame_id] = (_FINGER_KINDS[finger.group(2)], int(finger.group(1)))
        else:
            node = WRENCH_NODE if message.name.startswith("WRENCH") else (
                CONTROLLER_NODE if message.name.startswith("CONTROLLER_HEARTBEAT") else None)
            plan[message.frame_id] = (_SINGLE[message.name], node)
    return plan


def field_types(kind: type) -> dict[str, str]:
    """Field name -> annotation (a key of :data:`CONVERTERS`) of a message class."""
    return {field.name: field.type for field in fields(kind)}


def dbc_message(message: Any) -> cantools.database.can.Message:
    """The DBC message of a typed message; EncodeError if there is none."""
    try:
        return database().get_message_by_name(message.message_name())
    except KeyError:
        raise EncodeError(None, f"{type(message).__name__}: no DBC message "
                                f"{message.message_name()!r} (node out of range?)") from None


def in_range(signal: cantools.database.can.Signal, value: float) -> bool:
    """Within the DBC range, give or take cantools' own encode tolerance of
    1e-6 step (6.5535 is 65535 * 0.0001 = 6.5535000000000005 in floats)."""
    tolerance = abs(signal.scale) * 1e-6
    return signal.minimum - tolerance <= value <= signal.maximum + tolerance


def wire_scales(kind: type) -> tuple[Fraction, ...]:
    """The exact scale (physical unit per wire integer, e.g. 1/1000 N) of
    each field of a message class, in ``SIGNALS`` order (per-finger
    messages: finger 1's, which every finger shares)."""
    placeholders = [1 for field in fields(kind) if field.default is MISSING]
    dbc = database().get_message_by_name(kind(*placeholders).message_name())
    return tuple(Fraction(str(dbc.get_signal_by_name(signal).scale)) for signal in kind.SIGNALS.values())
