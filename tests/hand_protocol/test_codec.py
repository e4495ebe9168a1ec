# Round trips of every message at the limits of every signal, and clean failures just beyond them.
import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest

from hand_protocol import (EncodeError, GeometryAssembler, WrenchForce, WrenchTorque, database, dbc_path, decode, encode,
                            geometry_pages, wire_scales)
from hand_protocol import messages as m
from hand_protocol.geometry import ContactGeometry

from .conftest import one_of_each

NUMERIC = {"int", "float"}


def _dbc_signal(message, signal_name):
    dbc = database().get_message_by_name(message.message_name())
    return next(signal for signal in dbc.signals if signal.name == signal_name)


def _limit_cases():
    for message in one_of_each():
        types = {field.name: field.type for field in dataclasses.fields(message)}
        for field, signal_name in type(message).SIGNALS.items():
            if types[field] in NUMERIC:
                yield pytest.param(message, field, signal_name, id=f"{message.message_name()}.{signal_name}")


def test_every_dbc_message_is_covered():
    """Every message but the secured ones, which carry another message's frame (tests/hand_protocol/test_secoc.py)."""
    names = {message.message_name() for message in one_of_each()}
    assert names == {message.name for message in database().messages if not message.name.endswith("_SECURED")}


@pytest.mark.parametrize("message", one_of_each(), ids=lambda message: message.message_name())
def test_round_trip(message):
    frame_id, data = encode(message)
    assert frame_id == database().get_message_by_name(message.message_name()).frame_id
    _assert_close(decode(frame_id, data), message)


def _assert_close(decoded, original):
    """Equal fields, floats to within the finest DBC scale used (1e-4)."""
    assert type(decoded) is type(original)
    for field in dataclasses.fields(original):
        if not field.compare:  # derived on decode (the wire integers)
            continue
        a, b = getattr(decoded, field.name), getattr(original, field.name)
        if isinstance(b, float):
            assert math.isclose(a, b, abs_tol=1e-4), field.name
        else:
            assert a == b, field.name


@pytest.mark.parametrize("message,field,signal_name", list(_limit_cases()))
def test_limits_round_trip_and_one_step_beyond_fails(message, field, signal_name):
    signal = _dbc_signal(message, signal_name)
    for limit in (signal.minimum, signal.maximum):
        value = int(round(limit)) if isinstance(getattr(message, field), int) else limit
        at_limit = dataclasses.replace(message, **{field: value})
        decoded = decode(*encode(at_limit))
        assert math.isclose(getattr(decoded, field), value, abs_tol=signal.scale / 2)
    for beyond in (signal.minimum - signal.scale, signal.maximum + signal.scale):
        value = int(round(beyond)) if isinstance(getattr(message, field), int) else beyond
        with pytest.raises(EncodeError) as error:
            encode(dataclasses.replace(message, **{field: value}))
        assert error.value.frame_id == database().get_message_by_name(message.message_name()).frame_id


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_encode_errors(bad):
    with pytest.raises(EncodeError, match="finite"):
        encode(m.ForceSetpoint(1, 0, bad, 0.0, 0.0))


@pytest.mark.parametrize("counter", [-1, 16])
def test_counter_outside_4_bits_is_an_encode_error(counter):
    with pytest.raises(EncodeError):
        encode(m.ContactState(1, counter, 1.0, 0.0, 0.0))


@pytest.mark.parametrize("message", [m.ContactState(9, 0, 1.0, 0, 0), m.ForceSetpoint(0, 0, 1.0, 0, 0),
                                     m.Heartbeat(12, m.NodeState.BOOT), m.PositionPage(10, 0)])
def test_nodes_without_such_a_message_are_encode_errors(message):
    with pytest.raises(EncodeError, match="no DBC message"):
        encode(message)


def test_negative_normal_setpoint_is_refused():
    with pytest.raises(EncodeError):
        encode(m.ForceSetpoint(1, 0, -0.001, 0.0, 0.0))


def test_geometry_travels_in_four_pages_and_reassembles(paper):
    assembler = GeometryAssembler()
    for index, contact in enumerate(paper.contacts, start=1):
        handed = contact.normal @ np.cross(contact.tangent1, contact.tangent2) < 0
        geometry = ContactGeometry(index, 5, tuple(contact.position), tuple(contact.normal),
                                   tuple(contact.tangent1), contact.mu, bool(handed))
        results = [assembler.add(decode(*encode(page))) for page in geometry_pages(geometry)]
        assert results[:3] == [None] * 3
        rebuilt = results[3]
        assert rebuilt.node == index and rebuilt.version == 5 and rebuilt.left_handed == handed
        assert all(math.isclose(a, b, abs_tol=1e-5) for a, b in zip(rebuilt.position, contact.position))
        assert all(math.isclose(a, b, abs_tol=1e-4) for a, b in zip(rebuilt.tangent2, contact.tangent2))
    assert [c.mu for c in paper.contacts] == [0.4] * 4


def test_a_new_geometry_version_discards_older_pages():
    assembler = GeometryAssembler()
    old = geometry_pages(ContactGeometry(2, 1, (0, 0, 0), (0, 0, 1), (1, 0, 0), 0.5))
    new = geometry_pages(ContactGeometry(2, 2, (0.01, 0, 0), (0, 0, 1), (0, 1, 0), 0.6))
    assert assembler.add(old[0]) is None and assembler.add(old[1]) is None
    assert [assembler.add(page) for page in new[:3]] == [None] * 3
    assert assembler.add(old[3]) is None  # version 1 page: drops the version 2 pages
    results = [assembler.add(page) for page in new]
    assert results[-1].version == 2 and results[-1].mu == pytest.approx(0.6)


@pytest.mark.parametrize("kind", [WrenchForce, WrenchTorque])
def test_wire_integers_are_the_frames_own(kind):
    import cantools

    message = kind(5, 1.234, -0.5, 0.3)
    frame_id, data = encode(message)
    decoded = decode(frame_id, data)
    dbc = cantools.database.load_file(dbc_path()).get_message_by_frame_id(frame_id)
    raw = dbc.decode(data, scaling=False)
    assert decoded.wire == tuple(raw[signal] for signal in kind.SIGNALS.values())
    scales = wire_scales(kind)
    for value, integer, scale in zip((1.234, -0.5, 0.3), decoded.wire, scales):
        assert integer * scale == Fraction(round(value / float(scale))) * scale


# found by mutation testing (docs/testing.md) ---------------------------------------------

@pytest.mark.parametrize("flag", ["extended", "remote"])
def test_the_decoder_refuses_extended_and_remote_frames_and_keeps_no_counter(flag):
    from hand_protocol import Decoder, UnknownFrameError

    decoder = Decoder()
    frame_id, data = encode(m.ContactState(1, 5, 1.0, 0.0, 0.0))
    with pytest.raises(UnknownFrameError):
        decoder.decode(frame_id, data, **{flag: True})
    assert decoder.decode(frame_id, data).counter == 5          # the refused frame left no history


def test_resetting_one_id_forgets_only_that_id_and_an_unseen_id_is_fine():
    from hand_protocol import CounterError, Decoder

    decoder = Decoder()
    first, second = (encode(m.ContactState(node, 5, 1.0, 0.0, 0.0)) for node in (1, 2))
    decoder.decode(*first)
    decoder.decode(*second)
    decoder.reset(first[0])
    decoder.reset(0x7FF)                                        # never seen: nothing to forget
    assert decoder.decode(*first).counter == 5                  # afresh
    with pytest.raises(CounterError, match="repeat"):
        decoder.decode(*second)                                 # still judged against its history
    decoder.reset()
    assert decoder.decode(*first).counter == 5 and decoder.decode(*second).counter == 5


def test_an_encode_error_names_the_frame_id():
    frame_id = database().get_message_by_name("FINGER_1_SETPOINT").frame_id
    with pytest.raises(EncodeError) as error:
        encode(m.ForceSetpoint(1, 0, math.nan, 0.0, 0.0))
    assert error.value.frame_id == frame_id


def test_the_range_check_includes_its_tolerance_at_both_ends():
    from hand_protocol.codec import _in_range

    signal = _dbc_signal(m.ForceSetpoint(1, 0, 1.0, 0.0, 0.0), "SetpointNormal")
    tolerance = abs(signal.scale) * 1e-6
    assert _in_range(signal, signal.minimum - tolerance) and _in_range(signal, signal.maximum + tolerance)
    assert not _in_range(signal, signal.minimum - 2 * tolerance)
    assert not _in_range(signal, signal.maximum + 2 * tolerance)
