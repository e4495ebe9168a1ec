# The protocol table (Markdown) generated from the DBC, for docs/protocol.md.
"""Render every message and signal of the DBC as a Markdown table."""

from __future__ import annotations

from .bus_load import budget_table
from .database import cycle_time_s, database, e2e_data_ids, e2e_profile5_data_id


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:g}"


def protocol_table() -> str:
    """Markdown: one section row per message (id, name, sender, period,
    E2E DataIDList) followed by its signals (bits, unit, factor, offset, range)."""
    lines = [
        "# Hand CAN protocol",
        "",
        "Generated from `hand_protocol/hand.dbc` by `python -m hand_protocol table`; "
        "do not edit by hand (a test fails when this file and the DBC drift apart).",
        "",
        "Classic CAN, 11-bit ids, little-endian signals, and two CAN FD messages for the FD bus profile "
        "(DLC over 8; see below). Nodes: fingers 1-8, wrench source 9, "
        "controller 16. Frames with an E2E data id carry `Crc` (CRC-8 AUTOSAR, E2E profile 2) "
        "in byte 0 and a 4-bit rolling `Counter` in the low nibble of byte 1; the CRC covers bytes 1-7 and then "
        "the data id that the counter picks from the message's 16 E2E ids (profile 2's DataIDList, in "
        "counter order). The CAN FD messages carry E2E profile 5: `Crc` (CRC-16 CCITT-FALSE) little-endian "
        "in bytes 0-1 over bytes 2.. and then the message's one 16-bit data id (low byte first), an 8-bit "
        "`Counter` in byte 2; the E2E ids column shows that data id as `P5 0x....`.",
        "",
        "| id | message | sender | period ms | DLC | E2E ids | signal | bits | unit | factor | offset | range |",
        "| --- | --- | --- | ---: | ---: | ---: | --- | --- | --- | ---: | ---: | --- |",
    ]
    for message in sorted(database().messages, key=lambda item: item.frame_id):
        period = cycle_time_s(message)
        data_ids, profile5 = e2e_data_ids(message), e2e_profile5_data_id(message)
        ids = ' '.join(map(str, data_ids)) if data_ids is not None else (
            f"P5 0x{profile5:04X}" if profile5 is not None else "")
        lines.append(f"| 0x{message.frame_id:03X} | {message.name}{' (FD)' if message.is_fd else ''} | "
                     f"{', '.join(message.senders)} | "
                     f"{'' if period is None else f'{period * 1000:g}'} | {message.length} | {ids} | | | | | | |")
        for signal in message.signals:
            mux = f" (page {', '.join(map(str, signal.multiplexer_ids))})" if signal.multiplexer_ids else ""
            kind = "mux " if signal.is_multiplexer else ""
            lines.append(f"| | | | | | | {kind}{signal.name}{mux} | {signal.start}+{signal.length}"
                         f"{'s' if signal.is_signed else 'u'} | {signal.unit or ''} | "
                         f"{_number(signal.scale)} | {_number(signal.offset)} | "
                         f"{_number(signal.minimum)} .. {_number(signal.maximum)} |")
    lines += ["", "Value tables:", ""]
    seen = set()
    for message in database().messages:
        for signal in message.signals:
            if signal.choices and signal.name not in seen:
                seen.add(signal.name)
                values = ", ".join(f"{value} {name}" for value, name in sorted(signal.choices.items()))
                lines.append(f"- `{signal.name}`: {values}")
    lines += ["", "Geometry pages:", "",
              "- Each finger's contact geometry travels as four pages, each a message of its own "
              "(`FINGER_<n>_GEOMETRY_POSITION`, `_NORMAL`, `_TANGENT`, `_FRICTION`: the page kind is the id). "
              "Every page is E2E protected like the state and setpoint frames: byte 0 `Crc`, byte 1 `Counter` "
              "(low nibble) and `GeometryVersion` (bits 12-14, 0..7, shared by the four pages of one geometry), "
              "bytes 2-7 the three 16-bit values (the friction page: `Mu` in bytes 2-3, `LeftHanded` bit 32).",
              "- A finger sends all four at boot, on a contact change (next version) and on a GEOMETRY_REQUEST, "
              "with one counter value for the four (each page id keeps its own counter sequence). The receiver "
              "checks the counter per page id (`Decoder`).",
              "- A completed geometry is refused with `GeometryError` (a `DecodeError`) when mu <= 0 or when "
              "normal and tangent1 are not unit and orthogonal within 4 steps of their scale "
              "(`hand_protocol.check_geometry`); the `Decoder` refuses the page that completes it, so it never "
              "becomes a `ContactGeometry`.",
              "- `GeometryAssembler(clock).pending()` returns `{node: (version, first_page_seen_s)}` for every "
              "finger with an incomplete version (on the assembler's clock), so the controller can send a "
              "GEOMETRY_REQUEST when a version stays incomplete too long; a refused or lost page leaves its "
              "version pending, and a resend of the four pages completes it.",
              "- Every `FINGER_<n>_STATE` carries the `GeometryVersion` its finger holds: the controller "
              "checks it every tick, takes a finger that reports a version it does not hold out of control "
              "at once (no setpoint of another geometry) and asks it for its geometry.",
              "", "Answers to SYNC:", "",
              "- A state or wrench frame's `Counter` is the counter of the SYNC it answers, mod 16 (the SYNC "
              "counter runs 1..240, a multiple of 16, so the E2E counter still steps by one per SYNC across "
              "its wrap; after a SYNC without a counter it steps by one). A frame that answers an earlier SYNC "
              "is late in whatever window it arrives; both wrench halves of one tick carry the same counter.",
              "", "The CAN FD bus profile (`--fd`, `--data-bitrate` on `controller run`, `controller demo` and "
              "`firmware_sim run`):", "",
              "- Every frame goes out as a CAN FD frame with bit-rate switching (those of 8 bytes or fewer too, "
              "decoded as on classic CAN). The four finger setpoint frames become one `SETPOINT_ALL` (0x200, "
              "64 bytes: finger n's three forces where bit n-1 of `FingerMask` is set; a finger without its bit, "
              "lost or stopped, gets no setpoint that tick), and the two wrench halves one `WRENCH` (0x18B, 16 "
              "bytes). Each finger stays its own node with its own 8-byte, profile 2 `FINGER_<n>_STATE` (an FD frame "
              "on the FD bus, its layout the classic one).",
              "- Counters: `SETPOINT_ALL`'s is profile 5's rolling 8-bit counter (0..255, then 0). `WRENCH`'s "
              "is the counter of the SYNC it answers, 1..240, whole: the state frames' convention (their 4-bit "
              "counter is that counter mod 16), without the mod, so a frame up to 239 SYNCs late is still told "
              "apart; the receiver's MaxDeltaCounter check counts modulo 240 (240 is followed by 1), late and "
              "duplicate frames are handled as the classic wrench halves are.",
              "- Default bus: 1 Mbit/s nominal, 5 Mbit/s data; classic CAN stays the default. Worst-case bus "
              "load of the default schedule (`python -m hand_protocol budget`; SYNC, states, wrench, setpoints, "
              "status per tick, heartbeats every 100 ms; over 70 % is a warning, over 100 % refused):", "",
              *budget_table().splitlines(),
              "", "C sources for an embedded node: `cantools generate_c_source hand_protocol/hand.dbc`.", ""]
    return "\n".join(lines)
