"""CRC-8 (AUTOSAR E2E profile 1 flavour of SAE J1850) and CRC-16/CCITT-FALSE.

CRC-16 is :func:`binascii.crc_hqx` (stdlib, C speed; poly 0x1021, init 0xFFFF) -- a firmware
matches it with a 256-entry table. CRC-8 is hand-written on purpose: the CRC packages on PyPI
(crccheck, crcmod) cost several microseconds per call in pure Python, which would eat the
10 us budget of an encode/decode pair, while a table lookup per byte costs ~60 ns; and the
firmware has to hand-write the very same table anyway, so the Python one is its reference.
"""

from __future__ import annotations

import binascii

CRC8_POLY = 0x1D  # SAE J1850
CRC8_INIT = 0x00  # E2E profile 1 uses start value 0x00 and final XOR 0x00 (not J1850's 0xFF)
CRC16_INIT = 0xFFFF


def _make_crc8_table() -> bytes:
    table = bytearray(256)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[i] = crc
    return bytes(table)


CRC8_TABLE = _make_crc8_table()


def crc8(data: bytes, crc: int = CRC8_INIT) -> int:
    """CRC-8, poly 0x1D, MSB first, no reflection, final XOR 0x00; ``crc`` chains calls."""
    table = CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8_bitwise(data: bytes, crc: int = CRC8_INIT) -> int:
    """Slow bit-by-bit reference of :func:`crc8`, kept to test the table against."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR)."""
    return binascii.crc_hqx(data, CRC16_INIT)
