# The compiled codec against cantools: the same bytes, the same decoded messages, the same error classes.
"""Oracles, all independent of :mod:`hand_protocol.frame_plans` and
:mod:`hand_protocol.crc8`: cantools' ``Message.encode(strict=True)`` and
``Message.decode``, ``cantools.autosar.end_to_end.compute_profile2_crc`` with
the data id read here from the DBC attribute, and the reference codec
(:mod:`hand_protocol.reference`, the same contract through cantools).
"""

from __future__ import annotations

import dataclasses
import enum

import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc, compute_profile5_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from hand_protocol import DecodeError, EncodeError, database, decode, encode, reference
from hand_protocol import messages as m
from hand_protocol.crc8 import check_profile2_crc, crc8
from hand_protocol.crc8 import compute_profile2_crc as table_profile2_crc
from hand_protocol.frame_plans import frame_plan

from .conftest import one_of_each

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True)
DBC = database()
TEMPLATES = one_of_each()
BY_ID = {message.frame_id: message for message in DBC.messages}


def data_ids(message: cantools.database.can.Message) -> list[int] | None:
    attribute = message.dbc.attributes.get("E2EDataIdList")
    return None if attribute is None else [int(item) for item in attribute.value.split(",")]


def profile5_data_id(message: cantools.database.can.Message) -> int | None:
    attribute = message.dbc.attributes.get("E2EProfile5DataId")
    return None if attribute is None else int(attribute.value)


def raw_bits(signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def dbc_of(message) -> cantools.database.can.Message:
    return DBC.get_message_by_name(message.message_name())


def cantools_frame(message) -> tuple[int, bytes]:
    """The frame cantools' strict encode and E2E function make of a typed
    message: its fields by ``SIGNALS``, counter and version in their signals."""
    dbc = dbc_of(message)
    signals = {signal: getattr(message, field) for field, signal in type(message).SIGNALS.items()}
    signals = {name: int(value) if isinstance(value, (bool, enum.IntEnum)) else value
               for name, value in signals.items()}
    for field, signal in (("counter", "Counter"), ("version", "GeometryVersion")):
        if hasattr(message, field):
            signals[signal] = getattr(message, field)
    ids, data_id = data_ids(dbc), profile5_data_id(dbc)
    if ids is not None or data_id is not None:
        signals["Crc"] = 0
    data = bytearray(dbc.encode(signals, strict=True))
    if ids is not None:
        data[0] = compute_profile2_crc(bytes(data), ids[data[1] & 0x0F])
    if data_id is not None:  # profile 5: CRC-16 little-endian in bytes 0-1
        data[0:2] = compute_profile5_crc(bytes(data), data_id).to_bytes(2, "little")
    return dbc.frame_id, bytes(data)


def outcome(function, *arguments, **flags):
    """The result, or the class and frame id of the protocol error raised."""
    try:
        return function(*arguments, **flags)
    except (EncodeError, DecodeError) as error:
        return type(error), error.frame_id


def assert_same_message(compiled, oracle) -> None:
    assert type(compiled) is type(oracle) and compiled == oracle, f"{compiled!r} != {oracle!r}"
    for field in dataclasses.fields(oracle):  # `wire` is not compared by ==; types are: 1 == 1.0 == True
        a, b = getattr(compiled, field.name), getattr(oracle, field.name)
        assert type(a) is type(b) and a == b, f"{field.name}: {a!r} != {b!r}"


# --- typed messages at random and at the limits ---------------------------------------------------

@st.composite
def typed_messages(draw, off_grid: bool = False):
    """A message of any DBC message (each once in the templates): every field
    at a random wire integer of its signal's range, often at its ends; with
    ``off_grid``, float fields anywhere from two steps below the range to two
    above it, between grid points too."""
    template = draw(st.sampled_from(TEMPLATES))
    dbc = dbc_of(template)
    types = {field.name: field.type for field in dataclasses.fields(template)}
    values = {}
    for field, signal_name in [*type(template).SIGNALS.items(), ("counter", "Counter"), ("version", "GeometryVersion")]:
        if field not in types:
            continue
        signal = dbc.get_signal_by_name(signal_name)
        kind = getattr(m, types[field], None)
        if isinstance(kind, type) and issubclass(kind, enum.IntEnum):
            values[field] = kind(draw(st.sampled_from(sorted(signal.choices))))
            continue
        if types[field] == "bool":
            values[field] = draw(st.booleans())
            continue
        low, high = raw_bits(signal)
        low = max(low, round((signal.minimum - signal.offset) / signal.scale))
        high = min(high, round((signal.maximum - signal.offset) / signal.scale))
        raw = draw(st.one_of(st.sampled_from([low, high, low + 1, high - 1]), st.integers(low, high)))
        if types[field] != "float":
            values[field] = raw
        elif off_grid:
            step = abs(signal.scale)
            values[field] = draw(st.one_of(
                st.floats(signal.minimum - 2 * step, signal.maximum + 2 * step),
                st.sampled_from([signal.minimum, signal.maximum, signal.minimum - step, signal.maximum + step])))
        else:
            values[field] = raw * signal.scale + signal.offset
    return dataclasses.replace(template, **values)


@FUZZ
@given(message=typed_messages())
def test_encode_makes_cantools_bytes_and_crc(message):
    expected = outcome(reference.encode, message)
    assert outcome(encode, message) == expected
    if not isinstance(expected[0], type):
        assert encode(message) == cantools_frame(message)


@FUZZ
@given(message=typed_messages(off_grid=True))
def test_encode_off_the_grid_and_beyond_the_range_agrees_with_the_reference(message):
    """Rounding to the grid as cantools rounds, and an EncodeError exactly
    where the reference raises one."""
    expected = outcome(reference.encode, message)
    assert outcome(encode, message) == expected
    if not isinstance(expected[0], type):
        assert encode(message) == cantools_frame(message)


@pytest.mark.parametrize("message", TEMPLATES, ids=lambda message: message.message_name())
def test_every_message_decodes_as_the_reference_does(message):
    frame_id, data = cantools_frame(message)
    assert_same_message(decode(frame_id, data), reference.decode(frame_id, data))
    assert_same_message(decode(frame_id, bytearray(data)), reference.decode(frame_id, data))  # python-can's type


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), None, "1.0"])
def test_values_that_are_not_numbers_are_encode_errors_as_in_the_reference(bad):
    message = m.ForceSetpoint(3, 1, bad, 0.0, 0.0)
    assert outcome(encode, message) == outcome(reference.encode, message) == (EncodeError, 515)


# --- frames: valid, corrupted, short, long, unknown -------------------------------------------------

@st.composite
def frames(draw):
    """(frame id, data, flags): a DBC id or any 11-bit id, a payload of the
    DBC length or another one (0 to 9 and 64 bytes), random or a valid
    frame with some bytes changed, its CRC sealed half the time so that the
    range and value checks are reached; extended or remote sometimes."""
    frame_id = draw(st.one_of(st.sampled_from(sorted(BY_ID)), st.integers(0, 0x7FF)))
    dbc = BY_ID.get(frame_id)
    length = dbc.length if dbc is not None and draw(st.integers(0, 4)) else draw(st.sampled_from([*range(10), 64]))
    data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    ids = data_ids(dbc) if dbc is not None else None
    data_id = profile5_data_id(dbc) if dbc is not None else None
    if ids is not None and len(data) >= 2 and draw(st.booleans()):
        data[0] = compute_profile2_crc(bytes(data), ids[data[1] & 0x0F])
    if data_id is not None and len(data) >= 3 and draw(st.booleans()):
        data[0:2] = compute_profile5_crc(bytes(data), data_id).to_bytes(2, "little")
    flags = draw(st.sampled_from([{}, {}, {}, {"extended": True}, {"remote": True}]))
    return frame_id, bytes(data), flags


def assert_same_outcome(frame_id: int, data: bytes, flags: dict) -> None:
    compiled, oracle = outcome(decode, frame_id, data, **flags), outcome(reference.decode, frame_id, data, **flags)
    if isinstance(oracle, tuple):
        assert compiled == oracle, f"0x{frame_id:03X} {data.hex()} {flags}"
    else:
        assert_same_message(compiled, oracle)


@FUZZ
@given(case=frames())
def test_every_frame_decodes_or_fails_as_the_reference_does(case):
    assert_same_outcome(*case)


@FUZZ
@given(message=typed_messages(), position=st.integers(0, 63), value=st.integers(0, 255))
def test_corrupted_valid_frames_fail_as_the_reference_does(message, position, value):
    frame_id, data = cantools_frame(message)
    if position < len(data):
        data = data[:position] + bytes([value]) + data[position + 1:]
    assert_same_outcome(frame_id, data, {})
    assert_same_outcome(frame_id, data[:-1], {})
    assert_same_outcome(frame_id, data + b"\x00", {})


def test_a_decoded_message_is_the_dataclass_its_constructor_makes():
    decoded = decode(*encode(m.ContactState(2, 3, 1.5, 0.25, -0.5, slip=True)))
    assert decoded == m.ContactState(2, 3, 1.5, 0.25, -0.5, slip=True)
    assert repr(decoded) == repr(m.ContactState(2, 3, 1.5, 0.25, -0.5, slip=True))
    with pytest.raises(dataclasses.FrozenInstanceError):
        decoded.normal = 0.0


# --- the CRC-8 table and the frame plans on their own -----------------------------------------------

def test_crc8_check_values():
    assert crc8(b"123456789") == 0xDF
    assert table_profile2_crc(bytes([0, 1, 0, 0, 0, 0, 0, 0]), 0x02) == 0x1B  # PRS_E2EProtocol example


@FUZZ
@given(payload=st.binary(min_size=2, max_size=64), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools_profile2_crc(payload, data_id):
    expected = compute_profile2_crc(payload, data_id)
    assert table_profile2_crc(payload, data_id) == expected
    assert check_profile2_crc(bytes([expected]) + payload[1:], data_id)
    assert not check_profile2_crc(bytes([expected ^ 1]) + payload[1:], data_id)


#: Layouts the shipped DBC does not use: big-endian (Motorola) signals, fields
#: across bytes, 64-bit, offsets, a negative scale, an integer scale, gaps.
ODD_LAYOUTS = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 100 MIXED: 8 A
 SG_ LittleAcross : 3|13@1- (0.5,-10) [-2058|2037.5] "" A
 SG_ BigWord : 23|16@0+ (1,0) [0|65535] "" A
 SG_ BigOdd : 37|11@0- (-0.25,3) [-300|300] "" A
 SG_ Flag : 63|1@1+ (1,0) [0|1] "" A
BO_ 101 WIDE: 8 A
 SG_ Whole : 0|64@1+ (1,0) [0|1.8446744073709552e19] "" A
BO_ 102 GAPS: 6 A
 SG_ Low : 8|16@1- (2,100) [-65436|65634] "" A
 SG_ High : 40|8@1+ (1,0) [0|255] "" A
BO_ 103 BIGWIDE: 8 A
 SG_ Motorola64 : 7|64@0- (1,0) [-9.2e18|9.2e18] "" A
"""


@st.composite
def odd_frames(draw):
    message = draw(st.sampled_from(cantools.database.load_string(ODD_LAYOUTS, database_format="dbc").messages))
    raws = {signal.name: draw(st.integers(*raw_bits(signal))) for signal in message.signals}
    return message, raws


@FUZZ
@given(case=odd_frames())
def test_plans_pack_and_unpack_any_layout_as_cantools_does(case):
    message, raws = case
    plan = frame_plan(message)
    data = plan.pack(*(raws[signal.name] for signal in message.signals))
    assert data == message.encode(raws, scaling=False, strict=False)
    assert plan.unpack(data) == tuple(raws[signal.name] for signal in message.signals)
    decoded = message.decode(data, scaling=True, decode_choices=False)
    for signal_plan, raw in zip(plan.signals, plan.unpack(data)):
        value = eval(signal_plan.value_source("raw"), {"raw": raw})  # the expression the codec inlines
        assert value == decoded[signal_plan.name] and type(value) is type(decoded[signal_plan.name])
