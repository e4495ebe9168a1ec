# The CAN FD messages (E2E profile 5) of the compiled codec against cantools, the CRC-16 table, the counters.
"""Oracles, independent of :mod:`hand_protocol.frame_plans` and
:mod:`hand_protocol.crc16`: cantools' ``Message.encode(strict=True)`` and
``Message.decode``, ``cantools.autosar.end_to_end.compute_profile5_crc``
with the data id read here from the DBC attribute, crccheck's CRC-16, and the
reference codec (:mod:`hand_protocol.reference`).
"""

from __future__ import annotations

import crccheck
import pytest
from cantools.autosar.end_to_end import check_profile5_crc as cantools_check_profile5
from cantools.autosar.end_to_end import compute_profile5_crc as cantools_profile5
from hypothesis import given, settings
from hypothesis import strategies as st

from hand_protocol import (CounterError, CrcError, Decoder, LengthError, RangeError, UnknownFrameError, database,
                           decode, encode, reference)
from hand_protocol import messages as m
from hand_protocol.crc16 import check_profile5_crc, compute_profile5_crc, crc16

from .test_compiled_codec import assert_same_message, cantools_frame, outcome

FUZZ = settings(max_examples=500, deadline=None, derandomize=True)
DBC = database()
FD_MESSAGES = [message for message in DBC.messages if message.is_fd and not message.name.endswith("_SECURED")]
FD_IDS = sorted(message.frame_id for message in FD_MESSAGES)
SETPOINT_ALL, WRENCH = DBC.get_message_by_name("SETPOINT_ALL"), DBC.get_message_by_name("WRENCH")


def data_id(message) -> int:
    return int(message.dbc.attributes["E2EProfile5DataId"].value)


# --- the CRC-16 ---------------------------------------------------------------------------------------

def test_crc16_check_values():
    assert crc16(b"123456789") == 0x29B1 == crccheck.crc.Crc16CcittFalse().calc(b"123456789")
    crc = compute_profile5_crc(bytes(8), 0x1234)  # the note's example: bytes 1C CA 00 on the wire
    assert crc.to_bytes(2, "little") + bytes(1) == bytes([0x1C, 0xCA, 0x00])
    assert crc == cantools_profile5(bytes(8), 0x1234)


@FUZZ
@given(payload=st.binary(min_size=4, max_size=64), data_id=st.integers(0, 0xFFFF))
def test_table_crc_equals_cantools_profile5_crc(payload, data_id):
    expected = cantools_profile5(payload, data_id)
    assert compute_profile5_crc(payload, data_id) == expected
    sealed = expected.to_bytes(2, "little") + payload[2:]
    assert check_profile5_crc(sealed, data_id) and cantools_check_profile5(sealed, data_id)
    assert not check_profile5_crc(bytes([sealed[0] ^ 1]) + sealed[1:], data_id)


# --- the FD messages, typed, at random -------------------------------------------------------------

SETPOINT = st.integers(0, 65535).map(lambda raw: raw * 0.001)
TANGENTIAL = st.integers(-32768, 32767).map(lambda raw: raw * 0.001)


@st.composite
def fd_messages(draw, off_grid: bool = False):
    """An AllSetpoints (any mask, any counter) or a Wrench (any SYNC counter)
    with every field on its wire grid, often at a range end; ``off_grid``:
    forces anywhere from two steps below the range to two above."""
    def force(grid, low, high):
        return draw(st.floats(low - 0.002, high + 0.002) if off_grid else grid)

    if draw(st.booleans()):
        forces = {node: (force(SETPOINT, 0.0, 65.535), force(TANGENTIAL, -32.768, 32.767),
                         force(TANGENTIAL, -32.768, 32.767))
                  for node in draw(st.sets(st.integers(1, 8)))}
        return m.AllSetpoints.of(draw(st.integers(0, 255)), forces)
    values = [force(TANGENTIAL, -32.768, 32.767) for _ in range(3)]
    values += [draw(st.floats(-3.2770, 3.2769) if off_grid else st.integers(-32768, 32767).map(lambda r: r * 1e-4))
               for _ in range(3)]
    return m.Wrench(draw(st.one_of(st.sampled_from([1, 240]), st.integers(1, 240))), *values)


@FUZZ
@given(message=fd_messages())
def test_fd_encode_makes_cantools_bytes_and_profile5_crc(message):
    frame = encode(message)
    assert frame == cantools_frame(message) == reference.encode(message)
    frame_id, data = frame
    assert len(data) == DBC.get_message_by_frame_id(frame_id).length > 8
    assert data[2] == message.counter
    assert int.from_bytes(data[:2], "little") == cantools_profile5(data, data_id(DBC.get_message_by_frame_id(frame_id)))


@FUZZ
@given(message=fd_messages(off_grid=True))
def test_fd_encode_off_the_grid_agrees_with_the_reference(message):
    expected = outcome(reference.encode, message)
    assert outcome(encode, message) == expected
    if not isinstance(expected[0], type):
        assert encode(message) == cantools_frame(message)


@FUZZ
@given(message=fd_messages())
def test_fd_decode_equals_cantools_decode(message):
    frame_id, data = cantools_frame(message)
    decoded = decode(frame_id, data)
    assert_same_message(decoded, reference.decode(frame_id, data))
    assert_same_message(decode(frame_id, bytearray(data)), reference.decode(frame_id, data))
    values = DBC.get_message_by_frame_id(frame_id).decode(data, decode_choices=False)
    for field, signal in type(message).SIGNALS.items():
        assert getattr(decoded, field) == values[signal]
    assert decoded.counter == values["Counter"]


def test_setpoint_all_carries_the_masked_fingers_only():
    message = m.AllSetpoints.of(7, {1: (4.0, 0.5, -0.5), 3: (2.0, 0.0, 0.25)})
    assert message.mask == 0b101 and decode(*encode(message)).forces() == {1: (4.0, 0.5, -0.5), 3: (2.0, 0.0, 0.25)}
    with pytest.raises(ValueError, match="node must be 1..8"):
        m.AllSetpoints.of(0, {9: (1.0, 0.0, 0.0)})


# --- corrupted, short, long, unknown ----------------------------------------------------------------

@FUZZ
@given(message=fd_messages(), position=st.integers(0, 63), value=st.integers(0, 255))
def test_corrupted_short_and_long_fd_frames_fail_as_the_reference_does(message, position, value):
    frame_id, data = cantools_frame(message)
    if position < len(data) and data[position] != value:
        changed = data[:position] + bytes([value]) + data[position + 1:]
        assert outcome(decode, frame_id, changed) == outcome(reference.decode, frame_id, changed) \
            == (CrcError, frame_id)  # CRC-16 catches every burst of up to 16 bits
    for length in (0, 1, 2, 3, 8, 12, 15, len(data) - 1, len(data) + 1, 64):
        if length != len(data):
            cut = (data + bytes(64))[:length]
            assert outcome(decode, frame_id, cut) == outcome(reference.decode, frame_id, cut) == (LengthError, frame_id)
    for flags in ({"extended": True}, {"remote": True}):
        assert outcome(decode, frame_id, data, **flags) == outcome(reference.decode, frame_id, data, **flags) \
            == (UnknownFrameError, frame_id)


@FUZZ
@given(frame_id=st.sampled_from(FD_IDS), payload=st.binary(min_size=64, max_size=64), seal=st.booleans())
def test_random_fd_frames_fail_or_decode_as_the_reference_does(frame_id, payload, seal):
    dbc = DBC.get_message_by_frame_id(frame_id)
    data = payload[:dbc.length]
    if seal:  # reach the range checks: a counter of 0 or above 240 in WRENCH is a RangeError
        data = cantools_profile5(data, data_id(dbc)).to_bytes(2, "little") + data[2:]
    compiled, oracle = outcome(decode, frame_id, data), outcome(reference.decode, frame_id, data)
    if isinstance(oracle, tuple):
        assert compiled == oracle
        assert oracle[0] in (CrcError, RangeError)
    else:
        assert_same_message(compiled, oracle)


def test_unknown_ids_near_the_fd_ones_are_unknown():
    for frame_id in (0x18C, 0x1FF, 0x209):
        assert outcome(decode, frame_id, bytes(64)) == outcome(reference.decode, frame_id, bytes(64)) \
            == (UnknownFrameError, frame_id)


# --- counters: profile 5's 8-bit rolling one, and the wrench's SYNC counter 1..240 ---------------------

def _judged(decoder: Decoder, message):
    try:
        return decoder.decode(*encode(message))
    except CounterError as error:
        return error


@pytest.mark.parametrize("last,counter,verdict", [
    (255, 0, None), (0, 1, None), (254, 5, None), (254, 6, "skip"), (10, 10, "repeat"), (10, 9, "behind"), (10, 138, "behind"),
    (10, 137 - 1, "skip")])
def test_setpoint_all_counter_wraps_at_256(last, counter, verdict):
    """Profile 5's fixed window: the default Decoder's MaxDeltaCounter 7 (1 + 5 + 1)."""
    decoder = Decoder()
    first = m.AllSetpoints.of(last, {1: (1.0, 0.0, 0.0)})
    assert decoder.decode(*encode(first)) == first
    result = _judged(decoder, m.AllSetpoints.of(counter, {1: (1.0, 0.0, 0.0)}))
    if verdict is None:
        assert isinstance(result, m.AllSetpoints)
    else:
        assert isinstance(result, CounterError) and result.kind == verdict, result
        assert result.expected == (last + 1) % 256


@pytest.mark.parametrize("last,counter,verdict", [
    (240, 1, None), (239, 240, None), (240, 7, None), (240, 8, "skip"), (1, 240, "behind"), (5, 5, "repeat")])
def test_wrench_counter_is_the_sync_counter_and_wraps_from_240_to_1(last, counter, verdict):
    decoder = Decoder()
    assert decoder.decode(*encode(m.Wrench(last, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))).counter == last
    result = _judged(decoder, m.Wrench(counter, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    if verdict is None:
        assert isinstance(result, m.Wrench)
    else:
        assert isinstance(result, CounterError) and result.kind == verdict, result
        assert result.expected == last % 240 + 1
        assert result.missed == (0 if verdict == "repeat" else (counter - result.expected) % 240)


def test_wrench_counter_outside_1_to_240_is_a_range_error():
    with pytest.raises(Exception):
        encode(m.Wrench(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    data = bytearray(encode(m.Wrench(5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))[1])
    data[2] = 241
    data[0:2] = cantools_profile5(bytes(data), data_id(WRENCH)).to_bytes(2, "little")
    assert outcome(decode, WRENCH.frame_id, bytes(data)) == outcome(reference.decode, WRENCH.frame_id, bytes(data)) \
        == (RangeError, WRENCH.frame_id)


def test_sync_answer_counters():
    assert m.Sync(240).answer_count(17) == 240 and m.Sync().answer_count(240) == 1 and m.Sync().answer_count(3) == 4


@FUZZ
@given(payload=st.binary(min_size=0, max_size=64), data_id=st.integers(0, 0xFFFF))
def test_the_standard_library_s_crc_equals_the_table_one(payload, data_id):
    """compute_profile5_crc (binascii.crc_hqx) against crc16 (a table, one byte per step) on any length."""
    padded = bytes(2) + payload
    assert compute_profile5_crc(padded, data_id) == crc16(payload + data_id.to_bytes(2, "little"))
