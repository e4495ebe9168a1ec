# Fuzzed decoding (hypothesis) that can fail: the exact error each bad frame implies, exact round trips on the grid.
"""Each check is a plain ``check_*`` function over one case, run here on
hypothesis-drawn or exhaustive cases and, in ``test_fuzz_can_fail.py``, with
an integrity check of the codec removed, where it must fail.

What E2E profile 2 guarantees for these frames: byte 0 is CRC-8 (AUTOSAR,
polynomial 0x2F, init and final xor 0xFF) over bytes 1..7 and the data id.
The CRC is affine in the data, so a change ``e`` of the frame goes unnoticed
exactly when ``e[0] == L(e[1:])`` for a linear map ``L`` independent of the
frame's content. A change of byte 0 alone leaves ``L`` at 0, so it is caught;
a change of one byte k >= 1 is a burst of at most 8 bits, and a degree-8
generator with a non-zero constant term divides no such burst, so ``L`` is not
0 and byte 0 is unchanged: caught. So any single-byte change, counter nibble
included (byte 1 is covered whole), is a CrcError, with certainty. The code
has Hamming distance 4 over the 64-bit frame as well (every change of 1 to 3
bits is caught; checked exhaustively when this was written: 0 of 43 744
patterns pass, while 5 066 four-bit and about 1/255 of two-byte changes do),
so the tests assert those and nothing beyond.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hand_protocol import (CounterError, CrcError, Decoder, DecodeError, EncodeError, LengthError,
                           MAX_FINGERS, MultiplexerError, RangeError, UnknownFrameError, database, decode, encode)
from hand_protocol import messages as m
from hand_protocol.codec import EVENT_MAX_DELTA
from hand_protocol.database import secoc_authentic_id

from .conftest import one_of_each
from .test_integrity import crc8_autosar_bitwise

FUZZ = settings(max_examples=500, deadline=None, derandomize=True)
WIDE = settings(FUZZ, max_examples=2000)  # the round trips and the random frames: the widest input spaces
DBC = database()
#: The messages the codec decodes: all but the SecOC secured ones, which carry another's frame (test_secoc.py).
MESSAGES = [message for message in DBC.messages if secoc_authentic_id(message) is None]
BY_ID = {message.frame_id: message for message in MESSAGES}


def data_id_list(message) -> list[int] | int | None:
    """The message's 16 profile 2 data ids, or for a CAN FD message its one
    16-bit profile 5 data id, read from the DBC attributes themselves."""
    attributes = message.dbc.attributes if message.dbc else {}
    if "E2EProfile5DataId" in attributes:
        return int(attributes["E2EProfile5DataId"].value)
    attribute = attributes.get("E2EDataIdList")
    return None if attribute is None else [int(item) for item in attribute.value.split(",")]


PROTECTED = [message for message in MESSAGES if data_id_list(message) is not None]
PROFILE2 = [message for message in PROTECTED if isinstance(data_id_list(message), list)]
MAX_FD_LENGTH = 64


# --- the DBC, read independently of the codec ---------------------------------------------------

def crc16_ccitt_bitwise(data: bytes) -> int:
    """CRC-16 CCITT-FALSE (polynomial 0x1021, init 0xFFFF, no final xor), bit by bit."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def sealed(data: bytes, data_ids: list[int] | int) -> bytes:
    """``data`` with byte 0 set to its profile 2 CRC (data id picked by the
    counter nibble), or with a profile 5 data id bytes 0-1 set to the CRC-16
    (little-endian) of bytes 2.. and the data id, low byte first."""
    if isinstance(data_ids, int):
        if len(data) < 3:
            return data
        crc = crc16_ccitt_bitwise(data[2:] + data_ids.to_bytes(2, "little"))
        return crc.to_bytes(2, "little") + data[2:]
    data_id = data_ids[data[1] & 0x0F if len(data) > 1 else 0]
    return bytes([crc8_autosar_bitwise(data[1:] + bytes([data_id]))]) + data[1:]


def slack(signal) -> float:
    """How far outside its DBC range a value may lie from float rounding
    alone: a millionth of a step, cantools' own tolerance when it encodes."""
    return abs(signal.scale) * 1e-6


def in_dbc_range(signal, value: float) -> bool:
    return signal.minimum - slack(signal) <= value <= signal.maximum + slack(signal)


def raw_limits(signal) -> tuple[int, int]:
    """The wire integers r whose value r * scale + offset lies in the DBC
    range, within the signal's bits."""
    if signal.is_signed:
        low, high = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        low, high = 0, (1 << signal.length) - 1
    grid_low = math.ceil((signal.minimum - slack(signal) - signal.offset) / signal.scale)
    grid_high = math.floor((signal.maximum + slack(signal) - signal.offset) / signal.scale)
    return max(low, grid_low), min(high, grid_high)


def raw_value(signal, data: bytes) -> int:
    """The signal's wire integer in ``data`` (little-endian bit numbering)."""
    assert signal.byte_order == "little_endian", signal.name
    raw = (int.from_bytes(data, "little") >> signal.start) & ((1 << signal.length) - 1)
    if signal.is_signed and raw >> (signal.length - 1):
        raw -= 1 << signal.length
    return raw


def page_signals(dbc_message, data: bytes) -> list | None:
    """The signals a frame carries (those of its multiplexer page), or None
    when the page is not one the DBC defines."""
    multiplexer = next((signal for signal in dbc_message.signals if signal.is_multiplexer), None)
    if multiplexer is None:
        return list(dbc_message.signals)
    page = raw_value(multiplexer, data)
    if not any(page in (signal.multiplexer_ids or ()) for signal in dbc_message.signals):
        return None
    return [signal for signal in dbc_message.signals
            if signal.multiplexer_ids is None or page in signal.multiplexer_ids]


def defined_bits(signals) -> int:
    """Mask (as a little-endian integer) of the bits these signals occupy."""
    return sum(((1 << signal.length) - 1) << signal.start for signal in signals)


def expected_error(frame_id: int, data: bytes, flags: dict) -> type[DecodeError] | None:
    """The error class the frame implies, in the codec's documented order
    (id, length, CRC, multiplexer, ranges), or None for a frame that must decode."""
    dbc_message = BY_ID.get(frame_id)
    if flags.get("extended") or flags.get("remote") or dbc_message is None:
        return UnknownFrameError
    if dbc_message.name == "SYNC" and not data:
        return None  # CiA 301's SYNC without a counter
    if len(data) != dbc_message.length:
        return LengthError
    data_ids = data_id_list(dbc_message)
    if data_ids is not None and sealed(data, data_ids) != data:
        return CrcError
    signals = page_signals(dbc_message, data)
    if signals is None:
        return MultiplexerError
    for signal in signals:
        raw = raw_value(signal, data)
        value = raw * signal.scale + signal.offset
        if (signal.choices and raw not in signal.choices) or not in_dbc_range(signal, value):
            return RangeError
    return None


def outcome_of(frame_id: int, data: bytes, **flags):
    """decode's message, or the DecodeError it raised (anything else propagates)."""
    try:
        return decode(frame_id, data, **flags)
    except DecodeError as error:
        return error


def assert_error(outcome, kind: type[DecodeError], frame_id: int, what: str) -> None:
    assert type(outcome) is kind, f"{what}: expected {kind.__name__}, got {outcome!r}"
    assert outcome.frame_id == frame_id and outcome.reason, f"{what}: {outcome!r}"


# --- typed messages with every field on the DBC's wire grid ---------------------------------------

def templates() -> list:
    """A typed message per DBC message (each geometry page is one)."""
    return one_of_each()


TEMPLATES = templates()
PROTECTED_TEMPLATES = [message for message in TEMPLATES if hasattr(message, "counter")]
#: the profile 2 frames (4-bit counter); the CAN FD ones' counters are tested in test_fd_codec.py
PROFILE2_TEMPLATES = [message for message in PROTECTED_TEMPLATES
                      if not DBC.get_message_by_name(message.message_name()).is_fd]


def dbc_signal(message, signal_name: str):
    return DBC.get_message_by_name(message.message_name()).get_signal_by_name(signal_name)


@st.composite
def grid_messages(draw, pool=TEMPLATES):
    """(message, wire integers by field): every field drawn on the wire grid
    within its DBC range; enums and flags from the DBC's value tables."""
    template = draw(st.sampled_from(pool))
    values, raws = {}, {}
    for field in dataclasses.fields(template):
        signal_name = type(template).SIGNALS.get(field.name)
        if signal_name is not None:
            signal = dbc_signal(template, signal_name)
            kind = getattr(m, field.type, None)
            if isinstance(kind, type) and issubclass(kind, enum.IntEnum):
                raws[field.name] = draw(st.sampled_from(sorted(signal.choices)))
                values[field.name] = kind(raws[field.name])
            elif field.type == "bool":
                values[field.name] = draw(st.booleans())
                raws[field.name] = int(values[field.name])
            else:
                raws[field.name] = draw(st.integers(*raw_limits(signal)))
                if field.type == "int":
                    assert (signal.scale, signal.offset) == (1, 0), signal.name
                    values[field.name] = raws[field.name]
                else:
                    values[field.name] = raws[field.name] * signal.scale + signal.offset
        elif field.name == "counter":
            values[field.name] = draw(st.integers(*raw_limits(dbc_signal(template, "Counter"))))
        elif field.name == "version":
            values[field.name] = draw(st.integers(0, m.GEOMETRY_VERSIONS - 1))
    return dataclasses.replace(template, **values), raws


def check_round_trip(message, raws: dict) -> None:
    """decode(encode(message)) is ``message``: integers, enums and flags
    exactly, floats on the same wire integer (so within half a step), the
    wire integers as drawn, and the frame re-encodes to the same bytes."""
    frame_id, data = encode(message)
    decoded = decode(frame_id, data)
    assert type(decoded) is type(message), f"{message}: decoded as {decoded!r}"
    for field in dataclasses.fields(message):
        if field.name == "wire":
            assert decoded.wire == tuple(raws[name] for name in type(message).SIGNALS), f"{message}: {decoded.wire}"
            continue
        sent, received = getattr(message, field.name), getattr(decoded, field.name)
        what = f"{message.message_name()}.{field.name}: sent {sent!r}, received {received!r}"
        if field.type == "float":
            signal = dbc_signal(message, type(message).SIGNALS[field.name])
            assert round((received - signal.offset) / signal.scale) == raws[field.name], what
            assert abs(received - sent) <= abs(signal.scale) / 2, what
        else:
            assert type(received) is type(sent) and received == sent, what
    assert decoded == message
    assert encode(decoded) == (frame_id, data)


@WIDE
@given(case=grid_messages())
def test_every_message_decodes_to_what_was_encoded(case):
    check_round_trip(*case)


def test_the_grid_strategy_reaches_every_dbc_message_and_page():
    names = {(message.message_name(), getattr(message, "PAGE", None)) for message in TEMPLATES}
    assert {name for name, _ in names} == {message.name for message in MESSAGES}
    assert len(names) == len(TEMPLATES) == len(MESSAGES)  # each geometry page a message of its own


@st.composite
def range_values(draw):
    """(message, field, value): one float field set to any value in its DBC
    range, not only grid points (the limits themselves often)."""
    template = draw(st.sampled_from([message for message in TEMPLATES if any(
        field.type == "float" and field.name in type(message).SIGNALS for field in dataclasses.fields(message))]))
    field = draw(st.sampled_from([field.name for field in dataclasses.fields(template)
                                  if field.type == "float" and field.name in type(template).SIGNALS]))
    signal = dbc_signal(template, type(template).SIGNALS[field])
    value = draw(st.floats(signal.minimum, signal.maximum))
    return template, field, value


def check_value_in_range(template, field: str, value: float) -> None:
    """A value in the DBC range travels as its nearest grid point; encode
    refuses it only when that grid point is outside the range (a limit
    that is not itself on the grid), so no frame it sends is refused on receipt."""
    signal = dbc_signal(template, type(template).SIGNALS[field])
    raw = round((value - signal.offset) / signal.scale)
    low, high = raw_limits(signal)
    message = dataclasses.replace(template, **{field: value})
    if not low <= raw <= high:
        with pytest.raises(EncodeError):
            encode(message)
        return
    decoded = decode(*encode(message))
    received = getattr(decoded, field)
    assert round((received - signal.offset) / signal.scale) == raw, f"{signal.name}: {value} -> {received}"
    assert abs(received - value) <= abs(signal.scale) / 2 * (1 + 1e-9), f"{signal.name}: {value} -> {received}"


@WIDE
@given(case=range_values())
def test_every_value_in_the_dbc_range_travels_as_its_grid_point(case):
    check_value_in_range(*case)


def limit_cases():
    """Every float field at both DBC limits (finger 1's messages stand for every finger's)."""
    for template in TEMPLATES:
        if getattr(template, "node", 1) != 1:
            continue
        for field, signal_name in type(template).SIGNALS.items():
            if type(template).__dataclass_fields__[field].type == "float":
                signal = dbc_signal(template, signal_name)
                for limit in (signal.minimum, signal.maximum):
                    yield pytest.param(template, field, limit, id=f"{type(template).__name__}.{field}={limit:g}")


@pytest.mark.parametrize("template,field,limit", list(limit_cases()))
def test_dbc_limits_travel_or_are_refused_at_encode(template, field, limit):
    check_value_in_range(template, field, limit)


# --- corrupted valid frames: exactly CrcError ------------------------------------------------------

def check_single_byte_change(frame_id: int, data: bytes, position: int, value: int) -> None:
    """Byte ``position`` of a valid protected frame set to ``value`` (not its
    old value) is a CrcError: nothing else, and never a message."""
    assert data[position] != value
    corrupted = data[:position] + bytes([value]) + data[position + 1:]
    assert_error(outcome_of(frame_id, corrupted), CrcError, frame_id,
                 f"0x{frame_id:03X} byte {position} 0x{data[position]:02X} -> 0x{value:02X}")


def check_every_single_byte_change(frame_id: int, data: bytes) -> None:
    for position in range(len(data)):
        for value in range(256):
            if value != data[position]:
                check_single_byte_change(frame_id, data, position, value)


@pytest.mark.parametrize("message", [message for message in PROTECTED_TEMPLATES],
                         ids=lambda message: message.message_name())
def test_every_single_byte_change_of_a_protected_frame_is_a_crc_error(message):
    check_every_single_byte_change(*encode(message))


def test_protected_messages_are_the_dbc_messages_with_crc_and_counter():
    assert len(PROTECTED) == 52 and len(PROFILE2) == 50 and {message.name for message in PROTECTED} == {
        message.message_name() for message in PROTECTED_TEMPLATES}
    for message in MESSAGES:
        crc = next((signal for signal in message.signals if signal.name == "Crc"), None)
        counter = next((signal for signal in message.signals if signal.name == "Counter"), None)
        protected = data_id_list(message) is not None
        crc_layout, counter_layout = ((0, 16), (16, 8)) if message.is_fd else ((0, 8), (8, 4))  # profile 5, 2
        assert (crc is not None and (crc.start, crc.length) == crc_layout) == protected, message.name
        assert (counter is not None and (counter.start, counter.length) == counter_layout) == protected, message.name


@st.composite
def single_byte_changes(draw):
    message, _ = draw(grid_messages(PROTECTED_TEMPLATES))
    frame_id, data = encode(message)
    position = draw(st.integers(0, len(data) - 1))
    value = draw(st.integers(0, 255).filter(lambda value: value != data[position]))
    return frame_id, data, position, value


@FUZZ
@given(case=single_byte_changes())
def test_any_single_byte_change_of_any_protected_frame_is_a_crc_error(case):
    check_single_byte_change(*case)


def check_bit_flips(frame_id: int, data: bytes, bits: list[int]) -> None:
    """1 to 3 distinct flipped bits of a valid protected frame: a CrcError."""
    corrupted = bytearray(data)
    for bit in bits:
        corrupted[bit // 8] ^= 1 << (bit % 8)
    assert_error(outcome_of(frame_id, bytes(corrupted)), CrcError, frame_id, f"0x{frame_id:03X} bits {bits} flipped")


def test_the_crc_catches_every_change_of_up_to_three_bits_and_not_of_four():
    """The guarantee above, from the CRC alone: flipping frame bit i moves
    ``byte 0 xor CRC(bytes 1..7, data id)`` by a syndrome s_i (affine CRC:
    the same for every frame); a set of flips goes unnoticed iff its
    syndromes xor to 0."""
    zero = crc8_autosar_bitwise(bytes(8))
    syndromes = [1 << bit if bit < 8 else crc8_autosar_bitwise((1 << bit).to_bytes(8, "little")[1:] + b"\0") ^ zero
                 for bit in range(64)]
    assert all(syndromes), "a single bit flip unnoticed"
    assert len(set(syndromes)) == 64, "two bit flips unnoticed"
    pairs = {syndromes[i] ^ syndromes[j] for i in range(64) for j in range(i + 1, 64)}
    assert not pairs & set(syndromes), "three bit flips unnoticed"
    assert any(syndromes[i] ^ syndromes[j] ^ syndromes[k] ^ syndromes[l] == 0 for i in range(64)
               for j in range(i + 1, 64) for k in range(j + 1, 64) for l in range(k + 1, 64)), "Hamming distance > 4"


@st.composite
def bit_flips(draw):
    message, _ = draw(grid_messages(PROTECTED_TEMPLATES))
    frame_id, data = encode(message)
    bits = draw(st.lists(st.integers(0, 8 * len(data) - 1), min_size=1, max_size=3, unique=True))
    return frame_id, data, bits


@FUZZ
@given(case=bit_flips())
def test_up_to_three_flipped_bits_are_a_crc_error(case):
    check_bit_flips(*case)


# --- frames that are not the protocol's ------------------------------------------------------------

VALID = [encode(message) for message in TEMPLATES]


def check_length_change(frame_id: int, data: bytes, length: int) -> None:
    """A valid frame cut or padded to another length is a LengthError."""
    assert length != len(data)
    changed = (data + bytes(range(1, MAX_FD_LENGTH + 1)))[:length]
    assert_error(outcome_of(frame_id, changed), LengthError, frame_id, f"0x{frame_id:03X} at {length} bytes")


@pytest.mark.parametrize("frame_id,data", VALID, ids=[f"0x{frame_id:03X}-{data.hex()}" for frame_id, data in VALID])
def test_every_other_length_is_a_length_error(frame_id, data):
    sync_without_counter = 0 if BY_ID[frame_id].name == "SYNC" else None  # CiA 301: DLC 0 is a SYNC too
    for length in range(MAX_FD_LENGTH + 1):
        if length not in (len(data), sync_without_counter):
            check_length_change(frame_id, data, length)


def check_foreign_frame(frame_id: int, data: bytes, flags: dict) -> None:
    """An id outside the protocol, or an extended or remote frame: UnknownFrameError."""
    assert_error(outcome_of(frame_id, data, **flags), UnknownFrameError, frame_id, f"0x{frame_id:X} {flags}")


def test_every_id_outside_the_dbc_is_unknown():
    for frame_id in range(0x800):
        if frame_id not in BY_ID:
            for data in (bytes(8), bytes(range(8)), b""):
                check_foreign_frame(frame_id, data, {})


def test_extended_and_remote_frames_are_unknown_even_with_a_known_id():
    for frame_id, data in VALID:
        for flags in ({"extended": True}, {"remote": True}, {"extended": True, "remote": True}):
            check_foreign_frame(frame_id, data, flags)


@st.composite
def random_frames(draw):
    """(id, bytes, flags): any id, length and bytes; a protected frame's CRC
    made valid half the time, so the decoding side is reached too."""
    frame_id = draw(st.one_of(st.sampled_from(sorted(BY_ID)), st.integers(0, 0x7FF), st.integers(0x800, 0x1FFFFFFF)))
    dbc_message = BY_ID.get(frame_id)
    lengths = st.integers(0, MAX_FD_LENGTH)
    length = draw(lengths if dbc_message is None else st.one_of(st.just(dbc_message.length), lengths))
    data = draw(st.binary(min_size=length, max_size=length))
    data_ids = None if dbc_message is None else data_id_list(dbc_message)
    if data_ids is not None and length >= 1 and draw(st.booleans()):
        data = sealed(data, data_ids)
    flags = draw(st.sampled_from([{}] * 6 + [{"extended": True}, {"remote": True}, {"extended": True, "remote": True}]))
    return frame_id, data, flags


def check_random_frame(frame_id: int, data: bytes, flags: dict) -> None:
    """The error class the input implies, or a message whose re-encoding is
    the frame itself on every bit the DBC defines (nothing misread)."""
    expected = expected_error(frame_id, data, flags)
    outcome = outcome_of(frame_id, data, **flags)
    what = f"0x{frame_id:X} {data.hex()} {flags}"
    if expected is not None:
        assert_error(outcome, expected, frame_id, what)
        return
    assert not isinstance(outcome, Exception), f"{what}: expected a message, got {outcome!r}"
    if not data:  # CiA 301's SYNC without a counter: no bit to misread
        assert encode(outcome) == (frame_id, b""), f"{what}: read as {outcome}"
        return
    dbc_message = BY_ID[frame_id]
    mask = defined_bits(page_signals(dbc_message, data)).to_bytes(len(data), "little")
    defined = bytes(byte & bits for byte, bits in zip(data, mask))
    data_ids = data_id_list(dbc_message)
    if data_ids is not None:  # undefined bits were under the CRC: cleared, it changes
        defined = sealed(defined, data_ids)
    assert encode(outcome) == (frame_id, defined), f"{what}: read as {outcome}"


@WIDE
@given(case=random_frames())
def test_random_frames_give_a_faithful_message_or_the_error_they_imply(case):
    check_random_frame(*case)


def edge_frames():
    """Valid frames with one signal set to each wire integer at the edge of
    its DBC range and of its bits, CRC made valid: (id, bytes, flags) cases."""
    cases = []
    for frame_id, data in VALID:
        dbc_message = BY_ID[frame_id]
        data_ids = data_id_list(dbc_message)
        for signal in page_signals(dbc_message, data):
            if signal.name in ("Crc", "Counter") or signal.is_multiplexer:
                continue
            low, high = raw_limits(signal)
            bits_low = -(1 << (signal.length - 1)) if signal.is_signed else 0
            bits_high = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
            for raw in {low - 1, low, low + 1, high - 1, high, high + 1, bits_low, bits_high}:
                if not bits_low <= raw <= bits_high:
                    continue
                mask = ((1 << signal.length) - 1) << signal.start
                word = int.from_bytes(data, "little") & ~mask | ((raw << signal.start) & mask)
                edged = word.to_bytes(len(data), "little")
                cases.append((frame_id, edged if data_ids is None else sealed(edged, data_ids), {}))
    return cases


def test_frames_at_the_edges_of_every_signal_give_a_faithful_message_or_a_range_error():
    for case in edge_frames():
        check_random_frame(*case)


# --- rolling counters -------------------------------------------------------------------------------

def check_counter_step(message, step: int) -> None:
    """A Decoder (MaxDeltaCounterInit 1, which the second call widens to 2,
    one sync frame; a geometry page, an event frame: EVENT_MAX_DELTA) fed the
    message with counter c, then c + step
    (0: repeat, up to the window: in order, then skip to 7, 8..15:
    behind), then the frame after that: the second is a CounterError of the
    right kind carrying its message unless the step is accepted; the third is
    accepted after an accepted or repeated one, and re-synchronises ("sync")
    after a refused step."""
    decoder = Decoder()
    limit = EVENT_MAX_DELTA if isinstance(message, m.GeometryPage) else 2
    first = message
    second = dataclasses.replace(message, counter=(message.counter + step) % 16)
    third = dataclasses.replace(message, counter=(second.counter + 1) % 16)
    assert decoder.decode(*encode(first)) == first
    frame_id, data = encode(second)
    try:
        outcome = decoder.decode(frame_id, data)
    except DecodeError as error:
        outcome = error
    if 1 <= step <= limit:
        assert outcome == second, f"counter {first.counter} then {second.counter}: {outcome!r}"
    else:
        assert_error(outcome, CounterError, frame_id, f"counter {first.counter} then {second.counter}")
        assert outcome.kind == ("repeat" if step == 0 else "skip" if step < 8 else "behind"), outcome
        assert (outcome.expected, outcome.received) == ((first.counter + 1) % 16, second.counter), outcome
        assert outcome.missed == (0 if step == 0 else step - 1), outcome
        assert outcome.message == second, outcome
    if step <= limit:
        assert decoder.decode(*encode(third)) == third
    else:
        with pytest.raises(CounterError, match="sync"):
            decoder.decode(*encode(third))


@FUZZ
@given(message=grid_messages(PROFILE2_TEMPLATES).map(lambda case: case[0]), step=st.integers(0, 15))
def test_repeated_skipped_and_in_order_counters(message, step):
    check_counter_step(message, step)


