"""CRC-8 H2F against AUTOSAR's published check values and a bitwise reference."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rpic_can.crc import crc8_h2f, crc8_h2f_table


def _bitwise_crc8_h2f(data: bytes) -> int:
    """Straight-from-the-definition CRC: poly 0x2F, init 0xFF, xor-out 0xFF, MSB first."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"123456789", 0xDF),
        (bytes.fromhex("00000000"), 0x12),
        (bytes.fromhex("F20183"), 0xC2),
        (bytes.fromhex("0FAA0055"), 0xC6),
        (bytes.fromhex("00FF5511"), 0x77),
        (bytes.fromhex("332255AABBCCDDEEFF"), 0x11),
        (bytes.fromhex("926B55"), 0x33),
        (bytes.fromhex("FFFFFFFF"), 0x6C),
    ],
)
def test_autosar_check_values(data: bytes, expected: int) -> None:
    assert crc8_h2f(data) == expected


def test_empty_input_is_init_xor_out() -> None:
    assert crc8_h2f(b"") == 0xFF ^ 0xFF


def test_table_is_the_polynomial_applied_to_each_byte() -> None:
    table = crc8_h2f_table()
    assert len(table) == 256
    assert table[0] == 0
    assert table[1] == 0x2F
    assert len(set(table)) == 256  # a CRC table is a permutation of 0..255


@given(st.binary(max_size=64))
def test_table_driven_matches_bitwise_reference(data: bytes) -> None:
    assert crc8_h2f(data) == _bitwise_crc8_h2f(data)
    assert crc8_h2f(list(data)) == crc8_h2f(data)
    assert crc8_h2f(bytearray(data)) == crc8_h2f(memoryview(data))


def test_detects_every_single_byte_error_in_an_8_byte_frame() -> None:
    frame = bytes(range(1, 9))
    reference = crc8_h2f(frame)
    for position in range(len(frame)):
        for mask in range(1, 256):
            corrupted = bytearray(frame)
            corrupted[position] ^= mask
            assert crc8_h2f(corrupted) != reference


def test_rejects_non_byte_elements() -> None:
    with pytest.raises(ValueError, match="element 1 is 256"):
        crc8_h2f([1, 256])
    with pytest.raises(ValueError, match="element 0 is -1"):
        crc8_h2f([-1])
