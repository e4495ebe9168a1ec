# Integrity checks: CRC-8 against independent vectors, DLC, ids, multiplexers, ranges, counter settings.
import copy

import crccheck
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics

from hand_protocol import (CrcError, Decoder, LengthError, RangeError,
                           UnknownFrameError, database, decode, encode)
from hand_protocol import messages as m
from hand_protocol.database import e2e_data_ids


def crc8_autosar_bitwise(data: bytes) -> int:
    """CRC-8 AUTOSAR (polynomial 0x2F, init 0xFF, final xor 0xFF), bit by bit."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_reference_crc_matches_the_published_check_value():
    assert crc8_autosar_bitwise(b"123456789") == 0xDF
    assert crccheck.crc.Crc8Autosar().calc(b"123456789") == 0xDF


@pytest.mark.parametrize("message", [m.ContactState(3, 5, 1.234, -0.5, 0.25), m.ForceSetpoint(8, 15, 60.0, -32.0, 32.0),
                                     m.WrenchForce(0, 1.0, 1.0, -1.0), m.WrenchTorque(9, 0.0, 0.5, 0.5)])
def test_crc_byte_equals_independent_vectors(message):
    frame_id, data = encode(message)
    data_id = e2e_data_ids(database().get_message_by_frame_id(frame_id))[message.counter]
    protected = data[1:] + bytes([data_id])
    assert data[0] == crc8_autosar_bitwise(protected) == crccheck.crc.Crc8Autosar().calc(protected)
    assert data[1] & 0x0F == message.counter


def test_every_single_bit_flip_is_a_crc_error():
    frame_id, data = encode(m.ContactState(2, 3, 2.5, 0.1, 0.1))
    for bit in range(64):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CrcError) as error:
            decode(frame_id, bytes(corrupted))
        assert error.value.frame_id == frame_id


def test_frame_moved_to_another_id_fails_its_crc():
    """The data id binds the CRC to the message: finger 1's state is not finger 2's."""
    _, data = encode(m.ContactState(1, 3, 2.5, 0.1, 0.1))
    with pytest.raises(CrcError):
        decode(database().get_message_by_name("FINGER_2_STATE").frame_id, data)


@pytest.mark.parametrize("length", [0, 1, 7, 9])
def test_wrong_length_is_a_length_error(length):
    frame_id, data = encode(m.ForceSetpoint(1, 0, 1.0, 0.0, 0.0))
    with pytest.raises(LengthError, match="expected 8"):
        decode(frame_id, (data + bytes(8))[:length])


@pytest.mark.parametrize("frame_id", [0x001, 0x17F, 0x20F, 0x7FF])
def test_unknown_ids(frame_id):
    with pytest.raises(UnknownFrameError):
        decode(frame_id, bytes(8))


def test_extended_and_remote_frames_are_not_ours():
    frame_id, data = encode(m.Sync(1))
    with pytest.raises(UnknownFrameError):
        decode(frame_id, data, extended=True)
    with pytest.raises(UnknownFrameError):
        decode(frame_id, data, remote=True)


def test_a_geometry_page_moved_to_another_page_id_fails_its_crc():
    """The page kind is the frame id, and each page id has its own data ids."""
    _, data = encode(m.NormalPage(1, 0, 0.0, 0.0, 1.0))
    with pytest.raises(CrcError):
        decode(database().get_message_by_name("FINGER_1_GEOMETRY_TANGENT").frame_id, data)


def test_out_of_range_and_unknown_enumerated_values():
    with pytest.raises(RangeError, match="NmtNode"):
        decode(0x000, bytes([1, 200]))
    with pytest.raises(RangeError, match="NmtCommand"):
        decode(0x000, bytes([3, 1]))
    with pytest.raises(RangeError, match="NodeState"):
        decode(0x701, bytes([3, 0, 0]))


@pytest.mark.parametrize("arguments", [{"max_delta_counter": 0}, {"max_delta_counter": 8}, {"sync_frames": -1},
                                       {"max_no_new_data": 15}])
def test_decoder_settings_are_checked(arguments):
    with pytest.raises(ValueError):
        Decoder(**arguments)


@pytest.mark.parametrize("counter", range(16))
def test_crc_uses_the_data_id_the_counter_picks_as_cantools_computes_it(counter):
    frame_id, data = encode(m.WrenchForce(counter, 1.0, -2.0, 3.0))
    dbc = database().get_message_by_frame_id(frame_id)
    e2e = AutosarEnd2EndProperties()  # what cantools' ARXML loader fills for a profile 2 message
    e2e.category, e2e.data_ids, e2e.payload_length = "Profile2", list(e2e_data_ids(dbc)), dbc.length
    specifics = AutosarMessageSpecifics()
    specifics._e2e = e2e
    reference = copy.copy(dbc)
    reference.autosar = specifics
    assert data[0] == compute_profile2_crc(data, reference)   # cantools picks DataIDList[counter] itself
    other = e2e_data_ids(dbc)[(counter + 1) % 16]
    assert data[0] != compute_profile2_crc(data, other)


def test_counters_are_tracked_per_id():
    decoder = Decoder()
    decoder.decode(*encode(m.ContactState(1, 5, 1.0, 0.0, 0.0)))
    decoder.decode(*encode(m.ContactState(2, 9, 1.0, 0.0, 0.0)))
    assert decoder.decode(*encode(m.ContactState(1, 6, 1.0, 0.0, 0.0))).counter == 6
