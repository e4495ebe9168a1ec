# The fuzz checks of test_fuzz.py fail when the integrity check they guard is taken out of the codec.
"""Each test passes a case through a ``check_*`` of test_fuzz.py with the
codec intact (it must pass), then with one check monkeypatched away (it must
fail with AssertionError), on explicit cases and on hypothesis-drawn ones.
"""

from __future__ import annotations

import pytest
from hypothesis import Phase, given, settings

from hand_protocol import codec, encode
from hand_protocol import messages as m

from . import test_fuzz as fuzz

STATE = encode(m.ContactState(2, 3, 2.5, 0.1, -0.2, slip=True))
SETPOINT = m.ForceSetpoint(5, 15, 4.0, 0.5, -0.5)


def hypothesis_finds_a_failure(strategy, check, examples=400) -> None:
    """Run ``check(*case)`` on drawn cases (no shrinking: the first failure
    is enough) and require an AssertionError."""
    @settings(max_examples=examples, deadline=None, derandomize=True, database=None, phases=[Phase.generate],
              report_multiple_bugs=False)
    @given(case=strategy)
    def run(case):
        check(*case)

    with pytest.raises(AssertionError):
        run()


def remove_crc_check(monkeypatch) -> None:
    """The codec with its E2E CRC check removed (every CRC accepted)."""
    monkeypatch.setattr(codec, "check_profile2_crc", lambda data, data_id: True)


def remove_length_check(monkeypatch) -> None:
    """The codec with its DLC check removed: ``len`` in codec reports the
    length of every classic frame, so ``len(data) != dbc.length`` never holds
    for an 8-byte message."""
    monkeypatch.setattr(codec, "len", lambda sized: 8, raising=False)


def remove_id_check(monkeypatch) -> None:
    """The codec taking every id for one of its own (a SYNC)."""
    class EveryId(dict):
        def get(self, frame_id, default=None):
            return super().get(frame_id, (m.Sync, None))

    plan = EveryId(codec._frame_plan())
    monkeypatch.setattr(codec, "_frame_plan", lambda: plan)


def test_single_byte_changes(monkeypatch):
    fuzz.check_single_byte_change(*STATE, 4, 0x00)
    fuzz.check_every_single_byte_change(*STATE)
    remove_crc_check(monkeypatch)
    with pytest.raises(AssertionError, match="byte 4"):
        fuzz.check_single_byte_change(*STATE, 4, 0x00)  # a different force, read as valid
    with pytest.raises(AssertionError, match="byte 1"):
        fuzz.check_single_byte_change(*STATE, 1, STATE[1][1] ^ 0x0F)  # only the counter nibble
    with pytest.raises(AssertionError):
        fuzz.check_every_single_byte_change(*STATE)
    hypothesis_finds_a_failure(fuzz.single_byte_changes(), fuzz.check_single_byte_change)


def test_bit_flips(monkeypatch):
    fuzz.check_bit_flips(*STATE, [17])
    remove_crc_check(monkeypatch)
    with pytest.raises(AssertionError, match=r"bits \[17\]"):
        fuzz.check_bit_flips(*STATE, [17])
    hypothesis_finds_a_failure(fuzz.bit_flips(), fuzz.check_bit_flips)


def test_random_frames(monkeypatch):
    frame_id, data = STATE
    bad_crc = (frame_id, bytes([data[0] ^ 0xFF]) + data[1:], {})
    fuzz.check_random_frame(*bad_crc)
    remove_crc_check(monkeypatch)
    with pytest.raises(AssertionError, match="expected CrcError"):
        fuzz.check_random_frame(*bad_crc)
    hypothesis_finds_a_failure(fuzz.random_frames(), fuzz.check_random_frame)


def test_length_changes(monkeypatch):
    frame_id, data = STATE
    fuzz.check_length_change(frame_id, data, 7)
    fuzz.check_random_frame(frame_id, data[:7], {})
    remove_length_check(monkeypatch)
    with pytest.raises(AssertionError, match="expected LengthError"):
        fuzz.check_length_change(frame_id, data, 7)
    with pytest.raises(AssertionError, match="expected LengthError"):
        fuzz.check_random_frame(frame_id, data[:7], {})
    hypothesis_finds_a_failure(fuzz.random_frames(), fuzz.check_random_frame)


def test_unknown_ids(monkeypatch):
    fuzz.check_foreign_frame(0x001, bytes(2), {})
    remove_id_check(monkeypatch)
    with pytest.raises(AssertionError, match="expected UnknownFrameError"):
        fuzz.check_foreign_frame(0x001, bytes(2), {})
    with pytest.raises(AssertionError, match="expected UnknownFrameError"):
        fuzz.test_every_id_outside_the_dbc_is_unknown()
    hypothesis_finds_a_failure(fuzz.random_frames(), fuzz.check_random_frame)


def test_counters(monkeypatch):
    for step in (0, 1, 2, 3, 15):
        fuzz.check_counter_step(SETPOINT, step)
    monkeypatch.setattr(codec.Decoder, "decode", lambda self, frame_id, data, **flags: codec.decode(frame_id, data))
    fuzz.check_counter_step(SETPOINT, 1)
    for step in (0, 3, 15):
        with pytest.raises(AssertionError, match="expected CounterError"):
            fuzz.check_counter_step(SETPOINT, step)


def test_round_trip_with_a_scale_off_by_one_step(monkeypatch):
    case = (SETPOINT, {"normal": 4000, "tangent1": 500, "tangent2": -500})
    fuzz.check_round_trip(*case)
    monkeypatch.setitem(codec._CONVERTERS, "float", lambda value: float(value) * 1.001)
    with pytest.raises(AssertionError, match="SETPOINT.normal"):
        fuzz.check_round_trip(*case)
    hypothesis_finds_a_failure(fuzz.grid_messages(), fuzz.check_round_trip)


def test_round_trip_with_a_field_lost(monkeypatch):
    message = m.ContactState(1, 4, 1.0, 0.0, 0.0, saturated=True)
    raws = {"normal": 500, "tangent1": 0, "tangent2": 0, "in_contact": 1, "slip": 0, "saturated": 1, "fault": 0}
    fuzz.check_round_trip(message, raws)
    monkeypatch.setitem(codec._CONVERTERS, "bool", lambda value: False)
    with pytest.raises(AssertionError, match="in_contact"):
        fuzz.check_round_trip(message, raws)


def test_range_check_without_the_float_tolerance(monkeypatch):
    """The bug the fuzz tests found: decode refused Mu = 6.5535, which is
    65535 * 0.0001 = 6.5535000000000005 in floats."""
    friction = m.FrictionPage(1, 0, 6.5535)
    fuzz.check_value_in_range(friction, "mu", 6.5535)
    monkeypatch.setattr(codec, "_in_range", lambda signal, value: signal.minimum <= value <= signal.maximum)
    with pytest.raises(codec.EncodeError, match="Mu: 6.5535 is 6.5535000000000005"):  # encode now agrees with decode
        fuzz.check_value_in_range(friction, "mu", 6.5535)
    with pytest.raises(AssertionError, match="expected a message"):
        for case in fuzz.edge_frames():
            fuzz.check_random_frame(*case)


def test_every_check_of_test_fuzz_is_broken_here_once():
    """A new ``check_*`` in test_fuzz.py needs its test in this file."""
    assert {name for name in dir(fuzz) if name.startswith("check_")} == {
        "check_single_byte_change", "check_every_single_byte_change", "check_bit_flips", "check_random_frame",
        "check_length_change", "check_counter_step", "check_round_trip", "check_value_in_range",
        "check_foreign_frame"}
