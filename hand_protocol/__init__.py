# The hand's CAN protocol: the DBC file and a codec compiled from it, checked against cantools; no bus I/O.
"""CAN protocol between the hand computer (controller) and the finger bus.

``hand.dbc`` is the single source of truth for ids, scaling and units. This
package turns typed messages into ``(frame_id, data)`` and back, checks
integrity (DLC, E2E CRC-8 and, for CAN FD frames, CRC-16, rolling counters, ranges, multiplexers) with
typed errors, and budgets bus load. It never touches a bus; only
:mod:`hand_protocol.bus_config`, the bus the command lines open, which
this package does not import, does.

The codec's names load on first use (PEP 562): generating its encoders and
parsing the DBC take most of a second, which ``python -m firmware_sim
--help``, python-can's loader of the ``ipcbus`` interface or a Ctrl-C
handler should not wait for.
"""

from importlib import import_module

from .bus_load import (BusLoad, BusLoadConfig, BusLoadError, bus_load, check_bus_load, fd_frame_bits, fd_length,
                       frame_bits)
from .database import CONTROLLER_NODE, MAX_FINGERS, WRENCH_NODE, database, dbc_path
from .errors import (CounterError, CrcError, DecodeError, EncodeError, GeometryError, LengthError,
                     MultiplexerError, ProtocolError, RangeError, UnknownFrameError)
from .geometry import ContactGeometry, GeometryAssembler, check_geometry, geometry_pages
from .messages import (EMCY_ERROR_RESET, AllSetpoints, ContactState, ControllerStatus, Emergency, ForceSetpoint, FrictionPage,
                       GeometryPage, GeometryRequest, Heartbeat, Nmt, NmtCommand, NodeState, NormalPage,
                       PositionPage, SYNC_OVERFLOW, GEOMETRY_VERSIONS, Sync, TangentPage, Wrench, WrenchForce, WrenchTorque)

__all__ = [
    "AllSetpoints", "Wrench", "fd_frame_bits", "fd_length", "BusLoad", "BusLoadConfig", "BusLoadError", "CONTROLLER_NODE", "ContactGeometry", "ContactState",
    "ControllerStatus", "CounterError", "CrcError", "DecodeError", "Decoder", "EMCY_ERROR_RESET", "Emergency", "EncodeError",
    "ForceSetpoint", "FrictionPage", "GeometryAssembler", "GeometryError", "GeometryPage", "GeometryRequest", "Heartbeat",
    "LengthError", "MAX_FINGERS", "MultiplexerError", "Nmt", "NmtCommand", "NodeState", "NormalPage",
    "PositionPage", "GEOMETRY_VERSIONS", "ProtocolError", "RangeError", "SYNC_OVERFLOW", "Sync", "TangentPage", "UnknownFrameError", "WRENCH_NODE",
    "WrenchForce", "WrenchTorque", "bus_load", "check_bus_load", "check_geometry", "database", "dbc_path", "decode", "encode",
    "frame_bits", "geometry_pages", "wire_scales",
]

#: The codec's public names, imported from :mod:`hand_protocol.codec` on first use.
_CODEC_NAMES = ("Decoder", "decode", "encode", "wire_scales")


def __getattr__(name: str):
    """A codec name (``encode``, ``decode``, ``Decoder``, ``wire_scales``), imported on first use."""
    if name not in _CODEC_NAMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(".codec", __name__), name)
    globals()[name] = value
    return value
