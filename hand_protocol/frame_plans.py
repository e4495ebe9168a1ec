# Frame plans: each DBC message's signal layout compiled into pack and unpack functions of wire integers.
"""A frame plan per DBC message, built from cantools' own signal definitions.

Each signal's start bit, length, byte order and sign become a struct code
(byte-aligned 16, 32 or 64-bit little-endian signals), a byte with a shift and
mask (a little-endian field inside one byte) or a shift and mask of the whole
payload as an integer (anything else, either byte order, with cantools' bit
numbering), and a sign extension for signed signals. Python source for
``unpack`` and ``pack`` is generated from that and compiled once per message,
so a frame costs one call without loops or look-ups; the codec inlines the
same source into its own generated functions. The plans know wire integers, scale, offset and
range only; which typed message a frame is lives in :mod:`hand_protocol.codec`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Callable

import cantools

from .database import e2e_data_ids, e2e_profile5_data_id

#: struct codes of byte-aligned little-endian signals: length in bits -> (unsigned, signed)
#: (a signal of one byte is that byte, read by indexing)
_STRUCT_CODES = {16: ("H", "h"), 32: ("I", "i"), 64: ("Q", "q")}


@dataclass(frozen=True)
class SignalPlan:
    """One signal of a frame plan.

    raw_low, raw_high: the wire integers its bits hold. Values that no
    rounding or range tolerance can take out of the DBC range: band_low,
    band_high, wire integers (for decoding), and inner_low, inner_high,
    physical values (for encoding), both within the bits. For an integer
    signal (scale 1, offset 0, integral range) that is the range itself;
    otherwise one scale step inside it, since a value and its wire grid point
    differ by up to half a step and products like 65535 * 0.0001 by an ulp.
    identity: cantools decodes the wire integer as the value itself.
    """

    signal: cantools.database.can.Signal
    raw_low: int
    raw_high: int
    band_low: int
    band_high: int
    inner_low: float
    inner_high: float
    identity: bool

    @property
    def name(self) -> str:
        return self.signal.name

    def value_source(self, raw: str) -> str:
        """Python expression of the physical value of the wire integer named
        ``raw``, computed as cantools' ``raw_to_scaled`` computes it."""
        if self.identity:
            return raw
        scale, offset = self.signal.scale, self.signal.offset
        if _integral(scale) and _integral(offset):  # cantools' LinearIntegerConversion
            scale, offset = int(scale), int(offset)
        if offset == 0 and scale > 0:  # adding 0 changes nothing (0 * scale is 0.0, not -0.0)
            return f"({raw} * {scale!r})"
        return f"({raw} * {scale!r} + {offset!r})"

    def raw_source(self, value: str, constant: str) -> str:
        """Python expression of the wire integer of the value named ``value``,
        rounded as cantools' ``numeric_scaled_to_raw`` rounds it (``constant``:
        the name under which the generated code finds this signal's
        conversion, for the integer-scaled case that cantools treats apart)."""
        if self.identity:
            return f"round({value})"
        if _integral(self.signal.scale) and _integral(self.signal.offset):
            return f"{constant}.numeric_scaled_to_raw({value})"
        if self.signal.offset == 0:  # x - 0 is x
            return f"round({value} / {self.signal.scale!r})"
        return f"round(({value} - {self.signal.offset!r}) / {self.signal.scale!r})"


@dataclass(frozen=True)
class FramePlan:
    """A DBC message's layout, compiled.

    unpack(data) -> the wire integers of ``signals``, in DBC order, from a
    payload of exactly ``length`` bytes; pack(*raws) -> the payload of those
    wire integers (each within its bits; bits of no signal are 0).
    data_ids: the E2E profile 2 DataIDList (None: not protected by profile 2);
    profile5_data_id: the E2E profile 5 data id of a CAN FD message (None:
    not protected by profile 5).
    unpack_statements, packed_expression, namespace: the source of both, for
    code that inlines them (wire integers named ``r0, r1, ...``, the
    payload ``data``, ``packed_expression`` the payload as a little-endian
    integer; the names they use besides).
    """

    message: cantools.database.can.Message
    signals: tuple[SignalPlan, ...]
    data_ids: tuple[int, ...] | None
    unpack_statements: tuple[str, ...]
    packed_expression: str
    namespace: dict = field(repr=False)
    unpack: Callable[[bytes], tuple[int, ...]] = field(repr=False)
    pack: Callable[..., bytes] = field(repr=False)
    source: str = field(repr=False)
    profile5_data_id: int | None = None

    @property
    def frame_id(self) -> int:
        return self.message.frame_id

    @property
    def length(self) -> int:
        return self.message.length


def _integral(number: float) -> bool:
    return float(number).is_integer()


def _raw_bits(signal: cantools.database.can.Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def signal_plan(signal: cantools.database.can.Signal) -> SignalPlan:
    """The plan of one integer signal (float signals are refused)."""
    if signal.conversion.is_float:
        raise ValueError(f"{signal.name}: float signals are not compiled")
    raw_low, raw_high = _raw_bits(signal)
    identity = signal.scale == 1 and signal.offset == 0
    minimum = -math.inf if signal.minimum is None else signal.minimum
    maximum = math.inf if signal.maximum is None else signal.maximum
    exact = identity and _integral(minimum) and _integral(maximum)
    step = 0 if exact else abs(signal.scale)
    ends = sorted(((minimum - signal.offset) / signal.scale, (maximum - signal.offset) / signal.scale))
    band_low = raw_low if math.isinf(ends[0]) else max(raw_low, math.ceil(ends[0]) + (not exact))
    band_high = raw_high if math.isinf(ends[1]) else min(raw_high, math.floor(ends[1]) - (not exact))
    wire = sorted((raw_low * signal.scale + signal.offset, raw_high * signal.scale + signal.offset))
    return SignalPlan(signal, raw_low, raw_high, band_low, band_high, max(minimum + step, wire[0] + step),
                      min(maximum - step, wire[1] - step), identity)


def _msb_first_start(signal: cantools.database.can.Signal) -> int:
    """A big-endian signal's first bit counted from the MSB of byte 0
    (cantools' ``start_bit``)."""
    return 8 * (signal.start // 8) + (7 - signal.start % 8)


def _sign(expression: str, signal: cantools.database.can.Signal) -> str:
    if not signal.is_signed:
        return expression
    bit = 1 << (signal.length - 1)
    return f"(({expression} ^ {bit}) - {bit})"


def _shifted(operand: str, shift: int, operator: str = ">>") -> str:
    return f"({operand} {operator} {shift})" if shift else operand


def _layout(message: cantools.database.can.Message) -> tuple[list[str], str, str | None]:
    """Statements that set ``r0, r1, ...`` (the wire integers in DBC order)
    from ``data``, the expression of the payload of ``r0, r1, ...`` as a
    little-endian integer, and the
    struct format that the statements call as ``_aligned`` (None: no
    byte-aligned signal)."""
    bits = 8 * message.length
    struct_items, extract, little, big, used_bytes = [], [], [], [], set()
    for index, signal in enumerate(message.signals):
        mask = (1 << signal.length) - 1
        raw = f"r{index}"
        if signal.byte_order == "little_endian":
            little.append(_shifted(f"({raw} & {mask})", signal.start, "<<"))
            if signal.start % 8 == 0 and signal.length in _STRUCT_CODES:
                struct_items.append((signal.start // 8, _STRUCT_CODES[signal.length][signal.is_signed], raw))
                continue
            if signal.start // 8 == (signal.start + signal.length - 1) // 8:
                used_bytes.add(signal.start // 8)
                field_source = f"byte{signal.start // 8}" if signal.length == 8 else (
                    f"({_shifted(f'byte{signal.start // 8}', signal.start % 8)} & {mask})")
            else:
                field_source = f"({_shifted('little', signal.start)} & {mask})"
        else:
            shift = bits - _msb_first_start(signal) - signal.length
            big.append(_shifted(f"({raw} & {mask})", shift, "<<"))
            field_source = f"({_shifted('big', shift)} & {mask})"
        extract.append(f"{raw} = {_sign(field_source, signal)}")
    statements, struct_format = [], None
    if struct_items:
        struct_format, offset = "<", 0
        for byte, code, _ in sorted(struct_items):
            struct_format += "x" * (byte - offset) + code
            offset = byte + struct.calcsize("<" + code)
        struct_format += "x" * (message.length - offset)
        statements.append(f"{', '.join(raw for _, _, raw in sorted(struct_items))}, = _aligned(data)")
    statements += [f"byte{byte} = data[{byte}]" for byte in sorted(used_bytes)]
    if any("little >>" in line for line in extract):
        statements.append("little = int.from_bytes(data, 'little')")
    if big:
        statements.append("big = int.from_bytes(data, 'big')")
    packed = " | ".join(little) or "0"
    if big:
        packed = f"{packed} | int.from_bytes(({' | '.join(big)}).to_bytes({message.length}, 'big'), 'little')"
    return statements + extract, packed, struct_format


def frame_plan(message: cantools.database.can.Message) -> FramePlan:
    """Compile the layout of one DBC message (multiplexed, container and
    float-signal messages are refused with ValueError)."""
    if message.is_multiplexed() or message.is_container:
        raise ValueError(f"{message.name}: multiplexed and container messages are not compiled")
    signals = tuple(signal_plan(signal) for signal in message.signals)
    statements, packed_expression, struct_format = _layout(message)
    namespace = {"_aligned": struct.Struct(struct_format).unpack if struct_format else None}
    names = [f"r{index}" for index in range(len(signals))]
    source = "\n".join(["def unpack(data):", *(f"    {line}" for line in statements),
                        f"    return ({''.join(name + ', ' for name in names)})", "",
                        f"def pack({', '.join(names)}):",
                        f"    return ({packed_expression}).to_bytes({message.length}, 'little')", ""])
    compiled = dict(namespace)
    exec(compile(source, f"<frame plan {message.name}>", "exec"), compiled)
    return FramePlan(message, signals, e2e_data_ids(message), tuple(statements), packed_expression, namespace,
                     compiled["unpack"], compiled["pack"], source, e2e_profile5_data_id(message))


def frame_plans(database: cantools.database.can.Database) -> dict[int, FramePlan]:
    """Frame id -> plan, for every message of ``database``."""
    return {message.frame_id: frame_plan(message) for message in database.messages}
