# CRC-8H2F of AUTOSAR E2E profile 2, from a 256-entry table generated from the polynomial.
"""The E2E profile 2 CRC-8 (CRC-8H2F: polynomial 0x2F, init 0xFF, final xor
0xFF, check value 0xDF over ``b"123456789"``), a byte at a time through a
table built at import.

Profile 2 puts the CRC in byte 0 and computes it over bytes 1..N-1 followed
by one data id byte; the same signatures as ``cantools.autosar.end_to_end``'s
``compute_profile2_crc`` and ``check_profile2_crc`` called with an integer
data id.
"""

from __future__ import annotations

POLYNOMIAL = 0x2F
INITIAL = 0xFF
FINAL_XOR = 0xFF


def _table(polynomial: int) -> tuple[int, ...]:
    """CRC of each single byte (MSB first, no reflection), init 0, no final xor."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ polynomial) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _table(POLYNOMIAL)


def crc8(data: bytes) -> int:
    """CRC-8H2F of ``data``."""
    crc = INITIAL
    for byte in data:
        crc = TABLE[crc ^ byte]
    return crc ^ FINAL_XOR


def compute_profile2_crc(payload: bytes, data_id: int) -> int:
    """Profile 2's CRC of a payload (bytes 1.. and then ``data_id``, 0..255);
    byte 0, where the CRC goes, is not covered."""
    crc = INITIAL
    for byte in payload[1:]:
        crc = TABLE[crc ^ byte]
    return TABLE[crc ^ data_id] ^ FINAL_XOR


def check_profile2_crc(payload: bytes, data_id: int) -> bool:
    """Whether byte 0 of ``payload`` is its profile 2 CRC under ``data_id``."""
    return payload[0] == compute_profile2_crc(payload, data_id)

