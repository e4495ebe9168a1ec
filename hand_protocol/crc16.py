# CRC-16 CCITT-FALSE of AUTOSAR E2E profile 5: the standard library's CRC-CCITT, and a table one as its check.
"""The E2E profile 5 CRC-16 (CCITT-FALSE, AUTOSAR's CRC16: polynomial
0x1021, init 0xFFFF, no reflection, no final xor, check value 0x29B1 over
``b"123456789"``). Profile 5's payloads go through ``binascii.crc_hqx``
(the standard library's CRC-CCITT in C, the same polynomial from a given
register, a tenth of a Python loop's time on a 64-byte frame); :func:`crc16`
computes it a byte at a time from a 256-entry table built at import from the
polynomial, for the tests to hold the two against each other.

Profile 5 puts the CRC little-endian in bytes 0-1 and computes it over bytes
2..N-1 followed by the 16-bit data id, low byte first (the data id is not
sent); the same signatures as ``cantools.autosar.end_to_end``'s
``compute_profile5_crc`` and ``check_profile5_crc`` called with an integer
data id (offset 0, as cantools assumes).
"""

from __future__ import annotations

import binascii

POLYNOMIAL = 0x1021
INITIAL = 0xFFFF


def _table(polynomial: int) -> tuple[int, ...]:
    """CRC of each single byte in the top byte of the register (MSB first), init 0."""
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ polynomial) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


TABLE = _table(POLYNOMIAL)


def crc16(data: bytes, crc: int = INITIAL) -> int:
    """CRC-16 CCITT-FALSE of ``data`` (``crc``: the register to start from)."""
    for byte in data:
        crc = ((crc << 8) & 0xFF00) ^ TABLE[(crc >> 8) ^ byte]
    return crc


def compute_profile5_crc(payload: bytes, data_id: int) -> int:
    """Profile 5's CRC of a payload (bytes 2.., then ``data_id`` 0..65535
    low byte, high byte); bytes 0-1, where the CRC goes, are not covered (cantools refuses payloads under 4 bytes)."""
    return binascii.crc_hqx(payload[2:] + bytes((data_id & 0xFF, data_id >> 8)), INITIAL)


def check_profile5_crc(payload: bytes, data_id: int) -> bool:
    """Whether bytes 0-1 of ``payload`` are its profile 5 CRC (little-endian) under ``data_id``."""
    return len(payload) >= 4 and payload[0] | payload[1] << 8 == compute_profile5_crc(payload, data_id)
