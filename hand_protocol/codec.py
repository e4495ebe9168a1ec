# Encode typed messages to CAN frames and decode frames back, with E2E CRC, range and counter checks.
"""Frames to messages and back, compiled from the shipped DBC.

``encode(message) -> (frame_id, data)`` and ``decode(frame_id, data)`` are
pure functions; :class:`Decoder` adds the per-id counter continuity check.
Decoding checks, in order: id (standard 11-bit data frame in the DBC), DLC,
E2E profile 2 CRC-8 (:mod:`hand_protocol.crc8`, the data id chosen by the
frame's counter from the DBC's ``E2EDataIdList``) or, for the CAN FD
messages, profile 5's CRC-16 (:mod:`hand_protocol.crc16`, the DBC's
``E2EProfile5DataId``), signal ranges, and enumerated values. Every failure
is a :class:`~hand_protocol.errors.DecodeError`
subclass; the DBC has no multiplexed message (:mod:`hand_protocol.frame_plans`
refuses to compile one), so MultiplexerError comes only from the reference.

At import every DBC message gets an encoder and a decoder: Python source
generated from its frame plan and its message class, one call per frame with
the ranges, scales and field names as constants. Values at the edge of a
range, which rounding or cantools' tolerance could move across it, take a
slow path with the same checks as :mod:`hand_protocol.reference`, the
cantools codec this one is tested against.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import fields
from typing import Any, Callable

# The generated code finds len, check_profile2_crc, compute_profile2_crc (and profile 5's), the
# error classes and the slow paths below among these globals.
from . import messages as m
from .crc8 import check_profile2_crc, compute_profile2_crc
from .crc16 import check_profile5_crc, compute_profile5_crc
from .database import counter_modulus, database
from .e2e_check import P02_MAX_NO_NEW_OR_REPEATED, Profile2Check, Profile5Check, Status
from .errors import (CounterError, CrcError, DecodeError, EncodeError, LengthError, RangeError,
                     UnknownFrameError)
from .frame_plans import FramePlan, frame_plans
from .geometry import GeometryAssembler
from .message_map import CONVERTERS as _CONVERTERS
from .message_map import EXTRA_SIGNALS, field_types, wire_scales
from .message_map import frame_kinds as _frame_plan
from .message_map import in_range as _in_range

Frame = tuple[int, bytes]

__all__ = ["Decoder", "EVENT_MAX_DELTA", "Frame", "decode", "encode", "wire_scales"]


def encode(message: Any) -> Frame:
    """The CAN frame (id, data) of a typed message.

    Raises EncodeError for a value outside its DBC range, a non-finite value,
    or a node without such a message; never wraps a value silently.
    """
    encoder = _ENCODERS.get(message.message_name())
    if encoder is None:
        raise EncodeError(None, f"{type(message).__name__}: no DBC message "
                                f"{message.message_name()!r} (node out of range?)")
    return encoder(message)


def decode(frame_id: int, data: bytes, *, extended: bool = False, remote: bool = False) -> Any:
    """The typed message of a received frame; raises DecodeError subclasses only."""
    try:
        if extended or remote:
            raise UnknownFrameError(frame_id, "extended or remote frames are not part of the protocol")
        decoder = _DECODERS.get(frame_id)
        if decoder is None:
            if _frame_plan().get(frame_id) is None:
                raise UnknownFrameError(frame_id, "id not in the protocol")
            raise DecodeError(frame_id, "undecodable: the id has no frame plan")
        return decoder(bytes(data))
    except DecodeError:
        raise
    except Exception as error:  # a corner we did not foresee: still typed
        raise DecodeError(frame_id, f"undecodable: {error}") from None


# --- the slow paths of the generated code: values at the edge of a range ---------------------

def _edge_raw(plan: FramePlan, index: int, value: Any) -> int:
    """The wire integer of ``value`` for signal ``index``, which lies outside
    the signal's inner range, with the reference codec's checks: finite,
    cantools' strict range check (tolerance 1e-6 step, enumerated values
    exempt), within the bits, and its wire grid point within the range."""
    signal = plan.signals[index].signal
    name, frame_id = signal.name, plan.frame_id
    if isinstance(value, float) and not math.isfinite(value):
        raise EncodeError(frame_id, f"{name}: value must be finite, got {value}")
    try:
        raw = signal.conversion.numeric_scaled_to_raw(value)
        tolerance = abs(signal.scale) * 1e-6
        if not (signal.choices and raw in signal.choices) and (
                value < signal.minimum - tolerance or value > signal.maximum + tolerance):
            raise EncodeError(frame_id, f'Expected signal "{name}" value within [{signal.minimum}, '
                                        f'{signal.maximum}] in message "{plan.message.name}", but got {value}.')
    except (TypeError, ValueError, ArithmeticError) as error:  # 1e308 / 0.001 is inf, which round() refuses
        raise EncodeError(frame_id, f"{name}: {value}: {error}") from None
    low, high = plan.signals[index].raw_low, plan.signals[index].raw_high
    if not low <= raw <= high:
        raise EncodeError(frame_id, f"{name}: {value} is {raw} on the wire, outside the {signal.length} bits")
    sent = signal.conversion.raw_to_scaled(raw, decode_choices=False)
    if not _in_range(signal, sent):
        raise EncodeError(frame_id, f"{name}: {value} is {sent} on the wire, outside "
                                    f"[{signal.minimum}, {signal.maximum}]")
    return raw


def _check_ranges(plan: FramePlan, raws: tuple[int, ...]) -> None:
    """RangeError for the first signal whose decoded value is outside its
    DBC range (called when some wire integer lies outside its band)."""
    for signal_plan, raw in zip(plan.signals, raws):
        if signal_plan.band_low <= raw <= signal_plan.band_high:
            continue
        signal = signal_plan.signal
        value = signal.conversion.raw_to_scaled(raw, decode_choices=False)
        if not _in_range(signal, value):
            raise RangeError(plan.frame_id, f"{plan.message.name}.{signal.name}: {value} outside "
                                            f"[{signal.minimum}, {signal.maximum}]")


def _unknown_value(plan: FramePlan, kind: type, raws: tuple[int, ...], error: ValueError) -> DecodeError:
    """The error of a decoded value that its field's type refused (an
    enumeration without that value)."""
    types = field_types(kind)
    names = [signal_plan.name for signal_plan in plan.signals]
    for field, signal_name in kind.SIGNALS.items():
        signal = plan.signals[names.index(signal_name)].signal
        value = signal.conversion.raw_to_scaled(raws[names.index(signal_name)], decode_choices=False)
        try:
            _CONVERTERS[types[field]](value)
        except ValueError:
            return RangeError(plan.frame_id, f"{plan.message.name}.{signal_name}: {value} is not a known value")
    return DecodeError(plan.frame_id, f"undecodable: {error}")


# --- code generation --------------------------------------------------------------------------

def _field_sources(plan: FramePlan, kind: type, node: int | None) -> dict[str, str]:
    """Field name -> Python expression of its decoded value from the wire
    integers ``r0, r1, ...`` (as the reference: converters on the field
    signals, ``int`` on the extra signals, the node of the frame id, the wire
    integers of the field signals)."""
    index = {signal_plan.name: position for position, signal_plan in enumerate(plan.signals)}
    types = field_types(kind)
    sources = {}
    for field, signal_name in kind.SIGNALS.items():
        position = index[signal_name]
        sources[field] = f"_CONVERTERS[{types[field]!r}]({plan.signals[position].value_source(f'r{position}')})"
    if "node" in types and "node" not in sources:
        sources["node"] = repr(node)
    for field, signal_name in EXTRA_SIGNALS.items():
        if field in types and signal_name in index:
            position = index[signal_name]
            sources[field] = f"r{position}" if plan.signals[position].identity else f"int(r{position})"
    if "wire" in types:
        sources["wire"] = "(" + "".join(f"r{index[signal]}, " for signal in kind.SIGNALS.values()) + ")"
    return sources


def _constructs_directly(kind: type, sources: dict[str, str]) -> bool:
    """Whether a decoded message may be made by filling its ``__dict__``
    (every field given, nothing run at construction), skipping the frozen
    dataclass ``__init__`` and its per-field ``object.__setattr__``."""
    return (set(sources) == {field.name for field in fields(kind)} and not hasattr(kind, "__post_init__")
            and not hasattr(kind, "__slots__"))


def _decoder_source(plan: FramePlan, kind: type, node: int | None) -> list[str]:
    """``decode(data)`` of one message: the checks from the DLC on, in the
    order of the module docstring, then the message."""
    name, frame_id = plan.message.name, plan.frame_id
    raws = [f"r{position}" for position in range(len(plan.signals))]
    raw_tuple = "(" + "".join(raw + ", " for raw in raws) + ")"
    lines = ["def decode(data):"]
    if kind is m.Sync:
        lines += ["    if not data:", "        return kind()  # CiA 301: a SYNC may come without its counter (DLC 0)"]
    lines += [f"    if len(data) != {plan.length}:",
              f"        raise LengthError({frame_id}, f'{name}: {{len(data)}} data bytes, expected {plan.length}')"]
    if plan.data_ids is not None:
        lines += ["    if not check_profile2_crc(data, data_ids[data[1] & 15]):",
                  f"        raise CrcError({frame_id}, f'{name}: CRC 0x{{data[0]:02X}} does not match the payload')"]
    elif plan.profile5_data_id is not None:
        lines += [f"    if not check_profile5_crc(data, {plan.profile5_data_id}):",
                  f"        raise CrcError({frame_id}, f'{name}: CRC 0x{{data[1]:02X}}{{data[0]:02X}} does not match "
                  "the payload')"]
    lines += [f"    {statement}" for statement in plan.unpack_statements]
    checks = [f"{s.band_low} <= r{position} <= {s.band_high}" for position, s in enumerate(plan.signals)
              if (s.band_low, s.band_high) != (s.raw_low, s.raw_high)]
    if checks:
        lines += [f"    if not ({' and '.join(checks)}):", f"        _check_ranges(plan, {raw_tuple})"]
    sources = _field_sources(plan, kind, node)
    arguments = ", ".join(f"{field}={source}" for field, source in sources.items())
    lines.append("    try:")
    if _constructs_directly(kind, sources):
        lines += ["        message = new(kind)", f"        message.__dict__.update({arguments})",
                  "        return message"]
    else:
        lines.append(f"        return kind({arguments})")
    lines += ["    except ValueError as error:",
              f"        raise _unknown_value(plan, kind, {raw_tuple}, error) from None"]
    return lines


def _encoder_source(plan: FramePlan, kind: type) -> list[str]:
    """``encode(message)`` of one message: each signal's wire integer,
    inside its inner range at once, else through :func:`_edge_raw`."""
    types = field_types(kind)
    fields_of = {signal: field for field, signal in kind.SIGNALS.items()}
    fields_of.update({signal: field for field, signal in EXTRA_SIGNALS.items() if field in types})
    lines = ["def encode(message):"]
    if kind is m.Sync:
        lines += ["    if message.count is None:",
                  f"        return {plan.frame_id}, b''  # CiA 301's SYNC without a counter"]
    lines.append("    try:")
    raws = []
    for position, signal_plan in enumerate(plan.signals):
        if signal_plan.name == "Crc" and (plan.data_ids is not None or plan.profile5_data_id is not None):
            raws.append("0")  # set below, once the rest is packed
            continue
        value, raw, field = f"v{position}", f"r{position}", fields_of[signal_plan.name]
        lines.append(f"        {value} = message.{field}")
        test = "if"
        if types[field] == "bool" and signal_plan.identity and signal_plan.inner_low <= 0 < 1 <= signal_plan.inner_high:
            lines += [f"        if {value} is True:", f"            {raw} = 1",  # a flag as it should be
                      f"        elif {value} is False:", f"            {raw} = 0"]
            test = "elif"
        lines += [f"        {test} {signal_plan.inner_low!r} <= {value} <= {signal_plan.inner_high!r}:",
                  f"            {raw} = {signal_plan.raw_source(value, f'conversions[{position}]')}"]
        if _zero_at_the_edge(signal_plan):  # e.g. a normal force of 0 N: exactly the range's end, on the grid
            lines += [f"        elif {value} == 0:", f"            {raw} = 0"]
        lines += ["        else:", f"            {raw} = _edge_raw(plan, {position}, {value})"]
        raws.append(raw)
    lines += ["    except TypeError as error:", f"        raise EncodeError({plan.frame_id}, str(error)) from None",
              f"    packed = {_substitute(plan.packed_expression, raws)}",
              f"    data = packed.to_bytes({plan.length}, 'little')"]
    if plan.data_ids is not None:  # profile 2's CRC is byte 0, the low byte of the packed integer
        lines += ["    crc = compute_profile2_crc(data, data_ids[data[1] & 15])",
                  f"    return {plan.frame_id}, (packed | crc).to_bytes({plan.length}, 'little')"]
    elif plan.profile5_data_id is not None:  # profile 5's CRC is bytes 0-1 little-endian: the low 16 bits
        lines += [f"    crc = compute_profile5_crc(data, {plan.profile5_data_id})",
                  f"    return {plan.frame_id}, (packed | crc).to_bytes({plan.length}, 'little')"]
    else:
        lines.append(f"    return {plan.frame_id}, data")
    return lines


def _zero_at_the_edge(signal_plan) -> bool:
    """Whether 0 is a valid value outside the signal's inner range (the
    range ends at 0, as setpoint normals do): its wire integer is 0, which
    the slow path would find after all its checks."""
    signal = signal_plan.signal
    return (signal.offset == 0 and signal.minimum <= 0 <= signal.maximum and signal_plan.raw_low <= 0
            <= signal_plan.raw_high and not signal_plan.inner_low <= 0 <= signal_plan.inner_high)


def _substitute(expression: str, sources: list[str]) -> str:
    """``expression`` of ``r0, r1, ...`` with each replaced by its source."""
    return re.sub(r"\br(\d+)\b", lambda match: sources[int(match.group(1))], expression)


def _compile(plan: FramePlan, kind: type, node: int | None) -> tuple[Callable[[bytes], Any], Callable[[Any], Frame]]:
    """The decoder and encoder of one DBC message, generated and compiled.

    Their constants (the plan, the message class, the data ids) are closure
    variables; everything else they find in this module's globals, so a
    test that replaces ``len``, ``check_profile2_crc`` or ``_CONVERTERS``
    here changes them too, as it would hand-written code.
    """
    constants = {**plan.namespace, "plan": plan, "kind": kind, "new": object.__new__, "data_ids": plan.data_ids,
                 "conversions": [signal_plan.signal.conversion for signal_plan in plan.signals]}
    body = _decoder_source(plan, kind, node) + [""] + _encoder_source(plan, kind) + ["", "return decode, encode"]
    source = "\n".join([f"def make({', '.join(constants)}):", *(f"    {line}" if line else "" for line in body), ""])
    made: dict = {}
    exec(compile(source, f"<codec {plan.message.name}>", "exec"), globals(), made)
    return made["make"](**constants)


def _compile_all() -> tuple[dict[int, Callable[[bytes], Any]], dict[str, Callable[[Any], Frame]]]:
    """Decoder by frame id and encoder by DBC message name, for every message."""
    plans = frame_plans(database())
    decoders, encoders = {}, {}
    for frame_id, (kind, node) in _frame_plan().items():
        decoders[frame_id], encoders[plans[frame_id].message.name] = _compile(plans[frame_id], kind, node)
    return decoders, encoders


_DECODERS, _ENCODERS = _compile_all()
#: frame id -> (lowest counter value, number of values): 4-bit (0, 16) for profile 2, (0, 256) for
#: profile 5's rolling counter, (1, 240) for the FD wrench's SYNC counter
_COUNTER_CYCLES = {message.frame_id: cycle for message in database().messages
                   if (cycle := counter_modulus(message)) is not None}


#: MaxDeltaCounter of the event frames (geometry pages, sent on request):
#: any step forward that a 4-bit counter tells from one behind, since a
#: lost page is what the next request makes up for.
EVENT_MAX_DELTA = 7

#: The CounterError kind of each refusing status; a wrong sequence is a
#: "skip" forward or "behind" (half the cycle or more back: an older frame).
_REFUSAL_KINDS = {Status.REPEATED: "repeat", Status.SYNC: "sync"}


class Decoder:
    """:func:`decode` plus the E2E counter check per protected frame id:
    profile 2's (:class:`~hand_protocol.e2e_check.Profile2Check`) for the
    4-bit counters, profile 5's (:class:`~hand_protocol.e2e_check.Profile5Check`)
    for the CAN FD frames' counters (256 values, or the FD wrench's SYNC
    counter 1..240).

    max_delta_counter: profile 2's MaxDeltaCounterInit (1..7); the step a
    frame may take grows by one with each call of the check, with or
    without new data, so a receiver that calls :meth:`cycle` once per SYNC
    accepts max_delta_counter + 1 after a frame in time, and one more for
    each cycle without a frame. sync_frames: SyncCounterInit, the frames in
    sequence refused as "sync" after a wrong sequence (0..15).
    max_no_new_data: MaxNoNewOrRepeatedData (0..14), the cycles without new
    data (or with repeats) after which the next frame in sequence starts a
    resynchronisation; 5 keeps the widest step profile 2 then accepts,
    1 + 5 + 1 = 7, short of half the 4-bit cycle, where "behind" starts.
    Profile 5 has a fixed MaxDeltaCounter: that widest step of profile 2,
    max_delta_counter + max_no_new_data + 1.

    The first frame of an id is taken as it is (INITIAL). A refused frame
    raises CounterError with its kind: "repeat" (REPEATED), "skip" or
    "behind" (WRONGSEQUENCE: a step beyond the window forward, or half the
    cycle or more back, an older delayed frame), "sync" (SYNC). Each
    CounterError carries the decoded message (whose CRC was good).

    Geometry pages (a frame id and counter per page, sent on request, so no
    cycle without them is a cycle without new data) accept any step forward
    up to EVENT_MAX_DELTA. Those that pass these checks
    also go through the decoder's own :class:`GeometryAssembler`: the page
    that completes a version which is not physical (mu <= 0, normal and
    tangent1 not unit and orthogonal) raises GeometryError, so a receiver
    that assembles only the pages decode returns never builds that geometry.
    """

    def __init__(self, max_delta_counter: int = 1, sync_frames: int = 1, max_no_new_data: int = 5):
        if not 1 <= max_delta_counter <= 7:
            raise ValueError(f"max_delta_counter must be in 1..7, got {max_delta_counter}")
        if not 0 <= sync_frames <= 15:
            raise ValueError(f"sync_frames must be in 0..15, got {sync_frames}")
        if not 0 <= max_no_new_data <= P02_MAX_NO_NEW_OR_REPEATED:
            raise ValueError(f"max_no_new_data must be in 0..{P02_MAX_NO_NEW_OR_REPEATED}, got {max_no_new_data}")
        self.max_delta_counter = max_delta_counter
        self.sync_frames = sync_frames
        self.max_no_new_data = max_no_new_data
        self.profile5_max_delta_counter = max_delta_counter + max_no_new_data + 1
        self._checks: dict[int, Profile2Check | Profile5Check] = {}
        self._events: set[int] = set()  # the geometry page ids: no cycle without them is a loss
        self._heard: set[int] = set()  # ids with a frame since the last cycle
        self.statuses: Counter = Counter()  # status name -> calls
        self.widest_step = 0  # the largest counter step accepted
        self._geometry = GeometryAssembler(clock=lambda: 0.0)

    def summary(self) -> dict:
        """The receiver's windows and what it saw: its settings, the statuses
        counted (ok_some_lost: frames taken after lost ones) and the widest
        counter step it accepted."""
        return {"profile2": {"max_delta_counter_init": self.max_delta_counter, "sync_counter_init": self.sync_frames,
                             "max_no_new_or_repeated_data": self.max_no_new_data},
                "profile5": {"max_delta_counter": self.profile5_max_delta_counter},
                "statuses": dict(sorted(self.statuses.items())), "widest_step_accepted": self.widest_step}

    def reset(self, frame_id: int | None = None) -> None:
        """Forget the counter history of one id or all (the check's init)."""
        if frame_id is None:
            self._checks.clear()
        else:
            self._checks.pop(frame_id, None)

    def reset_node(self, node: int) -> None:
        """Forget the counter history of every frame node ``node`` (1-8
        fingers, 9 wrench source) sends or receives: it booted, and a
        booted node restarts its counters."""
        for frame_id, (_, owner) in _frame_plan().items():
            if owner == node:
                self.reset(frame_id)

    def reset_sender(self, sender: str) -> None:
        """Forget the counter history of every frame that ``sender`` (a DBC
        node name: CONTROLLER, FINGER_1, ...) sends: a new one of it booted."""
        for message in database().messages:
            if sender in message.senders:
                self.reset(message.frame_id)

    def cycle(self) -> None:
        """A check cycle ended (the receiver calls this once per SYNC): each
        cyclic id heard before that got no frame since the last cycle is
        checked without new data (NONEWDATA), which widens profile 2's window."""
        for frame_id, check in self._checks.items():
            if frame_id not in self._heard and frame_id not in self._events:
                check.no_new_data()
                self.statuses[Status.NO_NEW_DATA.value] += 1
        self._heard.clear()

    def decode(self, frame_id: int, data: bytes, *, extended: bool = False, remote: bool = False) -> Any:
        """Decode a frame, check its counter against the last valid one and,
        for a geometry page, the geometry it completes."""
        return self.check(frame_id, decode(frame_id, data, extended=extended, remote=remote))

    def check(self, frame_id: int, message: Any, *, resync_behind: bool = True) -> Any:
        """The counter and geometry checks of :meth:`decode` on a message
        already decoded from ``frame_id``; returns it. ``resync_behind``
        False: a counter behind the reference is refused without becoming
        the reference (for a frame the receiver knows to be an old one, a
        late answer to an earlier SYNC delayed behind newer ones, which must
        not make the fresh frames after it look out of sequence)."""
        counter = getattr(message, "counter", None)
        if counter is None:
            return message
        self._heard.add(frame_id)
        check = self._checks.get(frame_id)
        if check is None:
            self._checks[frame_id] = self._new_check(frame_id, message, counter)
            if isinstance(message, m.GeometryPage):
                self._events.add(frame_id)
            status, step = Status.INITIAL, 0
        else:
            low, cycle = _COUNTER_CYCLES.get(frame_id, (0, 16))
            expected = (check.reference - low + 1) % cycle + low
            status, step = check.check(counter, resync_behind)
            if not status.usable:
                self.statuses[status.value] += 1
                kind = _REFUSAL_KINDS.get(status) or ("skip" if step < cycle // 2 else "behind")
                raise CounterError(frame_id, kind, expected, counter, message, cycle)
        self.statuses[status.value] += 1
        self.widest_step = max(self.widest_step, step)
        if isinstance(message, m.GeometryPage):
            self._geometry.add(message, frame_id)  # raises GeometryError for a refused geometry
        return message

    def _new_check(self, frame_id: int, message: Any, counter: int) -> Profile2Check | Profile5Check:
        low, cycle = _COUNTER_CYCLES.get(frame_id, (0, 16))
        if cycle != 16:
            return Profile5Check(self.profile5_max_delta_counter, counter, cycle)
        if isinstance(message, m.GeometryPage):  # the first call after a good page widens the window by one
            return Profile2Check(EVENT_MAX_DELTA - 1, self.sync_frames, P02_MAX_NO_NEW_OR_REPEATED, counter)
        return Profile2Check(self.max_delta_counter, self.sync_frames, self.max_no_new_data, counter)
