# The reference codec: typed messages to frames and back through cantools' own encode, decode and E2E functions.
"""The codec as cantools does it, the oracle of the compiled codec.

Same contract as :func:`hand_protocol.encode` and :func:`hand_protocol.decode`
(the same checks in the same order, the same typed errors), computed with
``Message.encode(strict=True)``, ``Message.decode`` and
``cantools.autosar.end_to_end``'s profile 2 CRC (profile 5's for the CAN FD
messages), looked up per call: slower, and independent of
:mod:`hand_protocol.frame_plans`, :mod:`hand_protocol.crc8` and
:mod:`hand_protocol.crc16`. Tests and ``bench codec`` compare the two.
"""

from __future__ import annotations

import enum
import math
from functools import lru_cache
from typing import Any

import cantools
from cantools.autosar.end_to_end import (apply_profile2_crc, apply_profile5_crc, check_profile2_crc,
                                         check_profile5_crc)

from . import messages as m
from .database import database, e2e_data_ids, e2e_profile5_data_id
from .errors import CrcError, DecodeError, EncodeError, LengthError, MultiplexerError, RangeError, UnknownFrameError
from .message_map import CONVERTERS, EXTRA_SIGNALS, dbc_message, field_types, frame_kinds, in_range

Frame = tuple[int, bytes]


def encode(message: Any) -> Frame:
    """The CAN frame (id, data) of a typed message, through cantools.

    Raises EncodeError for a value outside its DBC range, a non-finite value,
    or a node without such a message; never wraps a value silently.
    """
    dbc = dbc_message(message)
    if isinstance(message, m.Sync) and message.count is None:
        return dbc.frame_id, b""  # CiA 301's SYNC without a counter
    signals = signal_values(message, dbc)
    data_ids = _data_ids(dbc.frame_id)
    try:
        data = dbc.encode(signals, scaling=True, strict=True)
    except (cantools.database.errors.EncodeError, ValueError, TypeError, KeyError) as error:
        raise EncodeError(dbc.frame_id, str(error)) from None
    inner = _inner_ranges(dbc.frame_id)
    for name, value in signals.items():  # the value rounded to the wire grid, which decode checks
        low, high, signal = inner[name]
        if low <= value <= high:
            continue  # more than a step inside the range: its grid point is inside too
        sent = signal.conversion.raw_to_scaled(signal.conversion.numeric_scaled_to_raw(value), decode_choices=False)
        if not in_range(signal, sent):
            raise EncodeError(dbc.frame_id, f"{name}: {value} is {sent} on the wire, outside "
                                            f"[{signal.minimum}, {signal.maximum}]")
    if data_ids is not None:
        data = apply_profile2_crc(data, data_ids[data[1] & 0x0F])
    elif _profile5_data_id(dbc.frame_id) is not None:
        data = apply_profile5_crc(data, _profile5_data_id(dbc.frame_id))
    return dbc.frame_id, bytes(data)


def signal_values(message: Any, dbc: cantools.database.can.Message) -> dict[str, float | int]:
    """Signal name -> value of a typed message, what cantools' ``encode``
    takes (the CRC 0, to be set once the rest is encoded); EncodeError for a
    field value that is not finite."""
    signals: dict[str, float | int] = {}
    for field, signal in type(message).SIGNALS.items():
        value = getattr(message, field)
        if isinstance(value, float) and not math.isfinite(value):
            raise EncodeError(dbc.frame_id, f"{signal}: value must be finite, got {value}")
        signals[signal] = int(value) if isinstance(value, (bool, enum.IntEnum)) else value
    for field, signal in EXTRA_SIGNALS.items():
        if hasattr(message, field) and signal in _inner_ranges(dbc.frame_id):
            signals[signal] = getattr(message, field)
    if _data_ids(dbc.frame_id) is not None or _profile5_data_id(dbc.frame_id) is not None:
        signals["Crc"] = 0
    return signals


@lru_cache(maxsize=None)
def _data_ids(frame_id: int) -> tuple[int, ...] | None:
    """The DataIDList of a frame id (None: not E2E protected)."""
    return e2e_data_ids(database().get_message_by_frame_id(frame_id))


@lru_cache(maxsize=None)
def _profile5_data_id(frame_id: int) -> int | None:
    """The profile 5 data id of a frame id (None: not protected by profile 5)."""
    return e2e_profile5_data_id(database().get_message_by_frame_id(frame_id))


@lru_cache(maxsize=None)
def _inner_ranges(frame_id: int) -> dict[str, tuple[float, float, cantools.database.can.Signal]]:
    """Signal name -> (low, high, signal): the range less one scale step at
    each end, where rounding to the wire grid cannot leave the range."""
    return {signal.name: (signal.minimum + abs(signal.scale), signal.maximum - abs(signal.scale), signal)
            for signal in database().get_message_by_frame_id(frame_id).signals}


def decode(frame_id: int, data: bytes, *, extended: bool = False, remote: bool = False) -> Any:
    """The typed message of a received frame; raises DecodeError subclasses only."""
    try:
        return _decode(frame_id, bytes(data), extended, remote)
    except DecodeError:
        raise
    except Exception as error:  # a cantools corner we did not foresee: still typed
        raise DecodeError(frame_id, f"undecodable: {error}") from None


def _decode(frame_id: int, data: bytes, extended: bool, remote: bool) -> Any:
    if extended or remote:
        raise UnknownFrameError(frame_id, "extended or remote frames are not part of the protocol")
    plan = frame_kinds().get(frame_id)
    if plan is None:
        raise UnknownFrameError(frame_id, "id not in the protocol")
    kind, node = plan
    dbc = database().get_message_by_frame_id(frame_id)
    if kind is m.Sync and not data:
        return m.Sync()  # CiA 301: a SYNC may come without its counter (DLC 0)
    if len(data) != dbc.length:
        raise LengthError(frame_id, f"{dbc.name}: {len(data)} data bytes, expected {dbc.length}")
    data_ids = _data_ids(frame_id)
    if data_ids is not None and not check_profile2_crc(data, data_ids[data[1] & 0x0F]):
        raise CrcError(frame_id, f"{dbc.name}: CRC 0x{data[0]:02X} does not match the payload")
    data_id = _profile5_data_id(frame_id)
    if data_id is not None and not check_profile5_crc(data, data_id):
        raise CrcError(frame_id, f"{dbc.name}: CRC 0x{data[1]:02X}{data[0]:02X} does not match the payload")
    try:
        values = dbc.decode(data, decode_choices=False, scaling=True)
    except cantools.database.errors.DecodeError as error:
        raise MultiplexerError(frame_id, f"{dbc.name}: {error}") from None
    for signal in dbc.signals:
        if signal.name in values and not in_range(signal, values[signal.name]):
            raise RangeError(frame_id, f"{dbc.name}.{signal.name}: {values[signal.name]} outside "
                                       f"[{signal.minimum}, {signal.maximum}]")
    arguments: dict[str, Any] = {}
    types = field_types(kind)
    for field, signal in kind.SIGNALS.items():
        try:
            arguments[field] = CONVERTERS[types[field]](values[signal])
        except ValueError:
            raise RangeError(frame_id, f"{dbc.name}.{signal}: {values[signal]} is not a known value") from None
    if "node" in types and "node" not in arguments:
        arguments["node"] = node
    for field, signal in EXTRA_SIGNALS.items():
        if field in types and signal in values:
            arguments[field] = int(values[signal])
    if "wire" in types:  # the integers as sent, for fixed-point receivers
        raw = dbc.decode(data, decode_choices=False, scaling=False)
        arguments["wire"] = tuple(int(raw[signal]) for signal in kind.SIGNALS.values())
    return kind(**arguments)
