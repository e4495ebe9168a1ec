# Geometry pages: E2E CRC and counter per page, the layout, the physical checks, and pending versions.
import copy
import math

import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics

from hand_protocol import (ContactGeometry, CounterError, CrcError, Decoder, GeometryAssembler, GeometryError,
                           database, decode, encode, geometry_pages)
from hand_protocol import messages as m
from hand_protocol.database import e2e_data_ids
from hand_protocol.geometry import check_geometry, unit_tolerance

GOOD = ContactGeometry(3, 6, (0.05, -0.02, 0.01), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0), 0.4, True)


def _profile2_reference(dbc):
    """The DBC message as cantools' ARXML loader would describe it: profile 2, its DataIDList."""
    e2e = AutosarEnd2EndProperties()
    e2e.category, e2e.data_ids, e2e.payload_length = "Profile2", list(e2e_data_ids(dbc)), dbc.length
    specifics = AutosarMessageSpecifics()
    specifics._e2e = e2e
    reference = copy.copy(dbc)
    reference.autosar = specifics
    return reference


class Clock:
    """A hand-set clock in s."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize("counter", range(16))
@pytest.mark.parametrize("page", range(4))
def test_each_page_carries_crc_counter_and_version_as_cantools_computes_them(page, counter):
    message = geometry_pages(GOOD, counter)[page]
    frame_id, data = encode(message)
    dbc = database().get_message_by_frame_id(frame_id)
    assert dbc.name == f"FINGER_3_GEOMETRY_{type(message).KIND}" and len(data) == 8
    assert data[0] == compute_profile2_crc(data, _profile2_reference(dbc))  # DataIDList[counter], by cantools
    assert data[0] == compute_profile2_crc(data, e2e_data_ids(dbc)[counter])
    assert data[1] & 0x0F == counter and data[1] >> 4 == GOOD.version
    decoded = decode(frame_id, data)
    assert type(decoded) is type(message) and (decoded.node, decoded.version, decoded.counter) == (3, 6, counter)


def test_page_layout_bytes_2_to_7_hold_the_values_at_the_old_scales():
    _, data = encode(m.PositionPage(1, 2, 0.01, -0.00002, 0.32767, counter=5))
    assert [int.from_bytes(data[i:i + 2], "little", signed=True) for i in (2, 4, 6)] == [1000, -2, 32767]
    _, data = encode(m.NormalPage(1, 2, 0.0, -1.0, 0.5, counter=5))
    assert [int.from_bytes(data[i:i + 2], "little", signed=True) for i in (2, 4, 6)] == [0, -16384, 8192]
    _, data = encode(m.FrictionPage(1, 2, 0.4, True, counter=5))
    assert int.from_bytes(data[2:4], "little") == 4000 and data[4] == 1 and data[5:] == bytes(3)


@pytest.mark.parametrize("page", range(4))
def test_every_single_bit_flip_of_a_page_is_a_crc_error(page):
    frame_id, data = encode(geometry_pages(GOOD, 9)[page])
    for bit in range(64):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CrcError):
            decode(frame_id, bytes(corrupted))


def test_a_page_behind_or_repeated_is_refused_per_page_id_and_a_lost_send_is_not():
    decoder = Decoder()
    for page in geometry_pages(GOOD, 3)[:3]:
        decoder.decode(*encode(page))
    # pages go out on request: a send lost in between (3 then 5) is no fault, the next request makes it up
    assert decoder.decode(*encode(geometry_pages(GOOD, 5)[1])).counter == 5
    normal_frame = encode(geometry_pages(GOOD, 4)[1])
    with pytest.raises(CounterError) as behind:
        decoder.decode(*normal_frame)  # 5 then 4 on the normal page's id: an old page, delayed
    assert behind.value.kind == "behind" and behind.value.frame_id == normal_frame[0]
    assert decoder.decode(*encode(geometry_pages(GOOD, 4)[0])).counter == 4  # the position id has its own
    with pytest.raises(CounterError, match="repeat"):
        decoder.decode(*encode(geometry_pages(GOOD, 4)[0]))


@pytest.mark.parametrize("bad, reason", [
    (ContactGeometry(2, 1, (0, 0, 0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), 0.0), "mu must be > 0, got 0.0"),
    (ContactGeometry(2, 1, (0, 0, 0), (0.0, 0.0, 1.0), (0.8, 0.0, 0.6), 0.4), "orthogonal"),
    (ContactGeometry(2, 1, (0, 0, 0), (0.0, 0.0, 1.01), (1.0, 0.0, 0.0), 0.4), "normal must be a unit vector"),
    (ContactGeometry(2, 1, (0, 0, 0), (0.0, 0.0, 1.0), (0.5, 0.0, 0.0), 0.4), "tangent1 must be a unit vector"),
])
def test_an_unphysical_geometry_is_a_geometry_error_and_never_a_contact_geometry(bad, reason):
    assembler, decoder = GeometryAssembler(), Decoder()
    frames = [encode(page) for page in geometry_pages(bad, 0)]
    assert [assembler.add(decode(*frame)) for frame in frames[:3]] == [None] * 3
    with pytest.raises(GeometryError, match=reason) as error:
        assembler.add(decode(*frames[3]), frames[3][0])
    assert (error.value.node, error.value.version, error.value.frame_id) == (2, 1, frames[3][0])
    assert [decoder.decode(*frame).PAGE for frame in frames[:3]] == [0, 1, 2]
    with pytest.raises(GeometryError, match=reason):  # the Decoder refuses the completing page itself
        decoder.decode(*frames[3])


def test_a_receiver_assembling_what_the_decoder_returns_never_sees_the_bad_geometry():
    decoder, assembler = Decoder(), GeometryAssembler()
    bad = ContactGeometry(4, 2, (0, 0, 0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), 0.0)
    results = []
    for page in geometry_pages(bad, 0):
        try:
            results.append(assembler.add(decoder.decode(*encode(page))))
        except GeometryError:
            results.append("refused")
    assert results == [None, None, None, "refused"]
    assert assembler.pending()[4][0] == 2  # still incomplete: the controller may ask again


def test_quantised_unit_frames_pass_within_the_tolerance():
    rng = np.random.default_rng(19)
    assert unit_tolerance() == pytest.approx(4 / 16384, rel=1e-5)
    for index in range(200):
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        geometry = ContactGeometry(1, index % 8, (0.0, 0.0, 0.0), tuple(rotation[:, 0]), tuple(rotation[:, 1]),
                                   0.3)
        assembler = GeometryAssembler()
        rebuilt = [assembler.add(decode(*encode(page))) for page in geometry_pages(geometry, index % 16)][-1]
        assert rebuilt is not None and all(math.isclose(a, b, abs_tol=1e-4)
                                           for a, b in zip(rebuilt.normal, geometry.normal))
    check_geometry(GOOD)


def test_pending_reports_a_version_whose_page_3_was_lost_and_a_resend_completes_it():
    clock = Clock()
    decoder, assembler = Decoder(), GeometryAssembler(clock)
    assert assembler.pending() == {}
    first = geometry_pages(GOOD, 0)
    clock.now = 1.25
    for page in first[:3]:  # the friction page (page 3) is lost
        assert assembler.add(decoder.decode(*encode(page))) is None
        clock.now += 0.001
    assert assembler.pending() == {3: (GOOD.version, 1.25)}
    clock.now = 1.5  # the controller times out and sends a GeometryRequest; the finger resends all four
    resent = [assembler.add(decoder.decode(*encode(page))) for page in geometry_pages(GOOD, 1)]
    assert resent[:3] == [None] * 3 and resent[3] is not None
    assert resent[3].mu == pytest.approx(0.4) and resent[3].left_handed and assembler.pending() == {}


def test_pending_restarts_with_a_newer_version_and_forget_drops_it():
    clock = Clock()
    assembler = GeometryAssembler(clock)
    assembler.add(geometry_pages(GOOD)[0])
    clock.now = 2.0
    newer = ContactGeometry(3, 7, GOOD.position, GOOD.normal, GOOD.tangent1, 0.5)
    assembler.add(geometry_pages(newer)[1])
    assert assembler.pending() == {3: (7, 2.0)}
    assembler.forget(3)
    assert assembler.pending() == {}
