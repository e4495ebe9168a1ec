# Typed errors of the CAN protocol layer: every bad frame becomes one of these.
"""Errors of :mod:`hand_protocol`.

Decoding never raises anything but a :class:`DecodeError` subclass, whatever
the bytes; encoding raises :class:`EncodeError`. Each carries the frame id
and a reason, so a receive loop can count failures by kind and go on.
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Base class of all protocol errors.

    frame_id: the 11-bit CAN id concerned (None when there is none).
    reason: a short human-readable reason.
    """

    def __init__(self, frame_id: int | None, reason: str):
        self.frame_id = frame_id
        self.reason = reason
        super().__init__(reason if frame_id is None else f"frame 0x{frame_id:03X}: {reason}")


class EncodeError(ProtocolError):
    """A value cannot be put on the wire: out of the DBC range, not finite,
    or a node or field that does not exist."""


class DecodeError(ProtocolError):
    """Base class of everything that can be wrong with a received frame."""


class UnknownFrameError(DecodeError):
    """The id is not in the DBC (or is an extended or remote frame)."""


class LengthError(DecodeError):
    """The data length differs from the DLC the DBC gives the message."""


class CrcError(DecodeError):
    """The E2E profile 2 CRC-8 does not match the payload and data id."""


class CounterError(DecodeError):
    """The E2E counter was refused (profile 2's check; profile 5's for the
    CAN FD frames, whose counters run modulo ``cycle``: 256, or 240 for the
    FD wrench's SYNC counter).

    kind: "repeat" (same counter again), "skip" (beyond the max delta),
    "behind" (an older frame) or "sync" (in sequence, but still
    re-synchronising after a refused one); missed: frames between the
    expected counter and the received one (0 for a repeat); message: the
    decoded message, whose CRC was good (its data is not to be used).
    """

    def __init__(self, frame_id: int, kind: str, expected: int, received: int, message=None, cycle: int = 16):
        self.kind = kind
        self.message = message
        self.expected = expected
        self.received = received
        self.missed = 0 if kind == "repeat" else (received - expected) % cycle
        super().__init__(frame_id, f"counter {kind}: expected {expected}, got {received}")


class RangeError(DecodeError):
    """A decoded signal lies outside the range the DBC gives it."""


class MultiplexerError(DecodeError):
    """A multiplexed frame carries a multiplexer value the DBC does not define."""


class GeometryError(DecodeError):
    """A completed contact geometry is not physical: mu <= 0, or normal and
    tangent1 not unit and orthogonal within the wire's resolution. The
    page that completed it is refused; no ContactGeometry is made of it.

    node, version: the finger and geometry version concerned.
    """

    def __init__(self, frame_id: int | None, node: int, version: int, reason: str):
        self.node = node
        self.version = version
        super().__init__(frame_id, f"finger {node} geometry version {version}: {reason}")
