"""CRC-8 with the AUTOSAR polynomial 0x2F (``Crc_CalculateCRC8H2F``), as in E2E profile 2.

Parameters: polynomial 0x2F, initial value 0xFF, final XOR 0xFF, no reflection. Check value over
the ASCII string ``"123456789"`` is 0xDF. The implementation is table driven: one 256-entry
table, built once per process by :func:`crc8_h2f_table` and then only read.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

__all__ = ["CRC8_H2F_INIT", "CRC8_H2F_POLY", "CRC8_H2F_XOR_OUT", "crc8_h2f", "crc8_h2f_table"]

CRC8_H2F_POLY = 0x2F
CRC8_H2F_INIT = 0xFF
CRC8_H2F_XOR_OUT = 0xFF


@lru_cache(maxsize=1)
def crc8_h2f_table() -> tuple[int, ...]:
    """The 256-entry lookup table of the 0x2F polynomial (MSB first), as an immutable tuple."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_H2F_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


def crc8_h2f(data: bytes | bytearray | memoryview | Iterable[int]) -> int:
    """CRC-8 H2F of ``data`` (AUTOSAR ``Crc_CalculateCRC8H2F`` with a fresh start value).

    Args:
        data: the bytes to protect, or an iterable of ints in 0..255.

    Returns:
        The CRC as an int in 0..255.

    Raises:
        ValueError: if an element of ``data`` is not in 0..255.
    """
    table = crc8_h2f_table()
    crc = CRC8_H2F_INIT
    if isinstance(data, bytes | bytearray | memoryview):
        for byte in bytes(data):
            crc = table[crc ^ byte]
    else:
        for index, byte in enumerate(data):
            if not 0 <= byte <= 0xFF:
                raise ValueError(f"data: element {index} is {byte}, expected a byte in 0..255")
            crc = table[crc ^ byte]
    return crc ^ CRC8_H2F_XOR_OUT
