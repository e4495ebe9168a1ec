# Worst-case bus load of a tick schedule, from stuffed frame lengths and the DBC.
"""Bus-load budget.

A classic CAN frame with an 11-bit id and n data bytes takes at most
``34 + 8n + floor((34 + 8n - 1) / 4) + 13`` bit times: 34 + 8n bits from
start-of-frame to the end of the CRC, worst-case stuffing of those (one bit
per four after the first), then CRC delimiter, ACK, end of frame and
intermission (13). This is the Linux ``can_frame_bits()`` convention: 135 bits
at n = 8, 55 at n = 0.

A CAN FD frame (ISO 11898-1:2015) with an 11-bit id, n data bytes (0-8,
12, 16, 20, 24, 32, 48 or 64) and bit-rate switching has two phases.
At the nominal (arbitration) rate: SOF, id, RRS, IDE, FDF, res, BRS (17
bits, at most 4 stuff bits), and after the CRC the CRC delimiter, ACK slot
and delimiter, end of frame and intermission (1 + 2 + 7 + 3): 34 bits. At the
data rate: ESI and DLC (5), the data (8n), the worst-case dynamic stuff bits
of SOF to the end of the data less those of the arbitration part
(``floor((22 + 8n - 1) / 4) - 4``), the stuff count (4: 3-bit Gray count
and parity), the CRC (17 bits up to 16 data bytes, else 21) and its fixed
stuff bits (one before the stuff count and one after every 4 bits of stuff
count and CRC: 6 with CRC-17, 7 with CRC-21). So 8 bytes are 34 nominal +
113 data bits, 16 bytes 34 + 193, 64 bytes 34 + 678. Without bit-rate
switching all of it runs at the nominal rate. The load of a schedule is the
fraction of each second the bus is busy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .database import cycle_time_s, database, finger_message
from .errors import ProtocolError

#: Messages that flow once per tick by default: "{node}" is each finger.
DEFAULT_TICK_MESSAGES = ("SYNC", "FINGER_{node}_STATE", "WRENCH_FORCE", "WRENCH_TORQUE",
                         "FINGER_{node}_SETPOINT", "CONTROLLER_STATUS")
#: The same on a CAN FD bus: one wrench frame, one setpoint frame for every finger.
FD_TICK_MESSAGES = ("SYNC", "FINGER_{node}_STATE", "WRENCH", "SETPOINT_ALL", "CONTROLLER_STATUS")
#: The same with authentication (:mod:`hand_protocol.secoc`): the secured frames, setpoints per finger.
AUTH_TICK_MESSAGES = ("SYNC_SECURED", "FINGER_{node}_STATE_SECURED", "WRENCH_SECURED",
                      "FINGER_{node}_SETPOINT_SECURED", "CONTROLLER_STATUS")
DEFAULT_WARN_LOAD = 0.70
#: The default CAN FD bus: 1 Mbit/s nominal, 5 Mbit/s in the data phase.
DEFAULT_BITRATE = 1_000_000
DEFAULT_DATA_BITRATE = 5_000_000
#: The data lengths a CAN FD frame can have (DLC 0-15).
FD_DATA_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class BusLoadError(ProtocolError):
    """A schedule needs more than the whole bus."""


def frame_bits(data_length: int) -> int:
    """Worst-case length in bit times of a classic standard-id data frame
    with ``data_length`` (0 to 8) bytes, stuffing and intermission included."""
    if not 0 <= data_length <= 8:
        raise ValueError(f"data_length: must be 0..8, got {data_length}")
    unstuffed = 34 + 8 * data_length
    return unstuffed + (unstuffed - 1) // 4 + 13


def fd_frame_bits(data_length: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with
    an 11-bit id and ``data_length`` bytes (one of FD_DATA_LENGTHS), with
    bit-rate switching (see the module docstring)."""
    if data_length not in FD_DATA_LENGTHS:
        raise ValueError(f"data_length: a CAN FD frame has one of {FD_DATA_LENGTHS} bytes, got {data_length}")
    arbitration_stuff = (17 - 1) // 4
    dynamic_stuff = (22 + 8 * data_length - 1) // 4
    crc = 17 if data_length <= 16 else 21
    fixed_stuff = 1 + (4 + crc) // 4
    nominal = 17 + arbitration_stuff + 1 + 2 + 7 + 3
    data = 5 + 8 * data_length + dynamic_stuff - arbitration_stuff + 4 + crc + fixed_stuff
    return nominal, data


def fd_length(data_length: int) -> int:
    """The smallest CAN FD data length that holds ``data_length`` bytes."""
    return next(length for length in FD_DATA_LENGTHS if length >= data_length)


@dataclass(frozen=True)
class BusLoadConfig:
    """n_fingers: 1..8; tick_hz: Hz; bitrate: bit/s (the nominal rate on CAN
    FD); tick_messages: DBC message names sent once per tick ("{node}"
    expands to every finger; None: DEFAULT_TICK_MESSAGES, or
    FD_TICK_MESSAGES with ``fd``, AUTH_TICK_MESSAGES with ``auth``);
    heartbeats: add every node's heartbeat at its DBC cycle time. fd: every
    frame is a CAN FD frame, with bit-rate switching to ``data_bitrate``
    (bit/s, None: DEFAULT_DATA_BITRATE) when ``bitrate_switch``; auth (with
    fd): the frames that carry forces are secured."""

    n_fingers: int
    tick_hz: float
    bitrate: int = DEFAULT_BITRATE
    tick_messages: tuple[str, ...] | None = None
    heartbeats: bool = True
    fd: bool = False
    data_bitrate: int | None = None
    bitrate_switch: bool = True
    auth: bool = False


@dataclass(frozen=True)
class BusLoad:
    """load: fraction of the time the bus is busy (1.0 = full; classic CAN:
    of the bitrate); bits_per_second: bit times per second at the (nominal)
    bitrate; frames: (message name, frames per second, bits per frame; on
    CAN FD bit times at the nominal rate, data phase included, a float)."""

    load: float
    bits_per_second: float
    frames: list[tuple[str, float, int]] = field(default_factory=list)


def bus_load(config: BusLoadConfig) -> BusLoad:
    """Worst-case load of ``config`` on its bus."""
    data_bitrate = config.data_bitrate or DEFAULT_DATA_BITRATE
    if not 1 <= config.n_fingers <= 8 or not config.tick_hz > 0 or not config.bitrate > 0 or not data_bitrate > 0:
        raise ValueError(f"bus load: bad configuration {config}")
    if config.auth and not config.fd:
        raise ValueError("bus load: secured frames are CAN FD frames, give fd too")
    if config.fd:
        if config.bitrate_switch and data_bitrate < config.bitrate:
            raise ValueError(f"bus load: the data bitrate {data_bitrate} is below the nominal {config.bitrate}")
        data_share = config.bitrate / data_bitrate if config.bitrate_switch else 1.0

        def bits(length: int) -> float:
            nominal, data = fd_frame_bits(fd_length(length))
            return nominal + data * data_share
    else:
        bits = frame_bits
    db = database()
    frames = []
    tick_messages = config.tick_messages or (AUTH_TICK_MESSAGES if config.auth else
                                             FD_TICK_MESSAGES if config.fd else DEFAULT_TICK_MESSAGES)
    for name in tick_messages:
        names = [name.format(node=node) for node in range(1, config.n_fingers + 1)] if "{node}" in name else [name]
        for each in names:
            message = db.get_message_by_name(each)
            if message.is_fd and not config.fd:
                raise ValueError(f"bus load: {each} is a CAN FD frame, on a classic CAN bus")
            frames.append((each, config.tick_hz, bits(message.length)))
    if config.heartbeats:
        beats = [finger_message("HEARTBEAT", node) for node in range(1, config.n_fingers + 1)]
        beats += [db.get_message_by_name(name) for name in ("WRENCH_HEARTBEAT", "CONTROLLER_HEARTBEAT")]
        frames += [(beat.name, 1.0 / cycle_time_s(beat), bits(beat.length)) for beat in beats]
    bits = sum(rate * length for _, rate, length in frames)
    return BusLoad(bits / config.bitrate, bits, frames)


def check_bus_load(load: BusLoad, warn_above: float = DEFAULT_WARN_LOAD) -> str | None:
    """Raise BusLoadError above 100 %; return a warning text above
    ``warn_above`` (a fraction), else None."""
    if load.load > 1.0:
        raise BusLoadError(None, f"bus load {load.load:.0%} exceeds the bus: lower the tick rate, "
                                 f"fingers or frames, or raise the bitrate")
    if load.load > warn_above:
        return f"bus load {load.load:.0%} is above {warn_above:.0%}"
    return None


def budget_rows(fingers: tuple[int, ...] = (4, 8), rates_hz: tuple[float, ...] = (250.0, 500.0, 1000.0),
                bitrate: int = DEFAULT_BITRATE, data_bitrate: int = DEFAULT_DATA_BITRATE,
                warn_above: float = DEFAULT_WARN_LOAD) -> list[dict]:
    """The default schedule's load for each finger count and rate, classic
    CAN at ``bitrate``, CAN FD at ``bitrate``/``data_bitrate``, and CAN FD
    with secured frames: dicts with fingers, tick_hz, bus ("classic", "fd"
    or "fd_auth"), load and verdict ("ok", "warn": above ``warn_above``,
    "refused": above the whole bus)."""
    rows = []
    for count in fingers:
        for rate in rates_hz:
            for bus, fd, auth in (("classic", False, False), ("fd", True, False), ("fd_auth", True, True)):
                load = bus_load(BusLoadConfig(count, rate, bitrate, fd=fd, data_bitrate=data_bitrate,
                                              auth=auth)).load
                verdict = "refused" if load > 1.0 else ("warn" if load > warn_above else "ok")
                rows.append({"fingers": count, "tick_hz": rate, "bus": bus, "load": load, "verdict": verdict})
    return rows


def budget_table(bitrate: int = DEFAULT_BITRATE, data_bitrate: int = DEFAULT_DATA_BITRATE) -> str:
    """Markdown: :func:`budget_rows` as one row per finger count and rate."""
    rows = budget_rows(bitrate=bitrate, data_bitrate=data_bitrate)
    pairs = {}
    for row in rows:
        pairs.setdefault((row["fingers"], row["tick_hz"]), {})[row["bus"]] = row
    fd = f"CAN FD {bitrate / 1e6:g} / {data_bitrate / 1e6:g} Mbit/s"
    lines = [f"| fingers | tick rate | classic CAN {bitrate / 1e6:g} Mbit/s | {fd} | {fd}, secured (--auth) |",
             "| ---: | ---: | ---: | ---: | ---: |"]
    for (count, rate), each in pairs.items():
        cells = [f"{each[bus]['load']:.1%}" + {"ok": "", "warn": " (above 70 %)", "refused": " refused"}[
            each[bus]["verdict"]] for bus in ("classic", "fd", "fd_auth")]
        lines.append(f"| {count} | {rate:g} Hz | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"
