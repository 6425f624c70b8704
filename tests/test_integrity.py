"""Integrity profiles: known check values, masking of the checksum field, pluggability."""

from __future__ import annotations

import pytest

from firmware_py.integrity import IntegrityProfile, get_profile, profile_names, register_profile

ALL = b"\xff" * 9


def test_crc8_j1850_check_value() -> None:
    # CRC-8/SAE-J1850 of "123456789" is 0x4B (reveng catalogue). With the ID prefix the profile
    # adds, feed the first two characters as the "ID" bytes.
    profile = get_profile("torquecomp-crc8")
    assert profile.checksum(0x3132, False, b"3456789", ALL) == 0x4B


def test_crc8_covers_id_and_payload_but_not_the_checksum_field() -> None:
    profile = get_profile("torquecomp-crc8")
    keep = b"\xff" * 7 + b"\x00"
    data = bytes(range(8))
    base = profile.checksum(0x100, False, data, keep)
    assert profile.checksum(0x101, False, data, keep) != base
    assert profile.checksum(0x100, True, data, keep) != base  # 29-bit IDs hash 4 ID bytes
    assert profile.checksum(0x100, False, data[:7] + b"\x99", keep) == base
    assert profile.checksum(0x100, False, b"\x01" + data[1:], keep) != base


def test_nibble_sum() -> None:
    profile = get_profile("nibble-sum")
    # nibbles 1+2+3+4 = 10 -> (16 - 10) % 16 = 6
    assert profile.checksum(0x200, False, b"\x12\x34", b"\xff\xff") == 6
    assert profile.checksum(0x200, False, b"\x12\x34\xf0", b"\xff\xff\x0f") == 6


def test_id_sum() -> None:
    profile = get_profile("id-sum")
    # len 3 + 0x02 + 0x10 + 0x01 + 0x02 = 24 (last byte masked out)
    assert profile.checksum(0x210, False, b"\x01\x02\xee", b"\xff\xff\x00") == 24


def test_counter_rule() -> None:
    profile = get_profile("torquecomp-crc8")
    assert profile.next_counter(14, 16) == 15
    assert profile.next_counter(15, 16) == 0


def test_maker_specific_profile_can_be_registered() -> None:
    class XorProfile(IntegrityProfile):
        name = "test-xor"
        counter_step = 2

        def checksum(self, arbitration_id: int, is_extended: bool, data, keep: bytes) -> int:
            value = 0
            for i in range(len(data)):
                value ^= data[i] & keep[i]
            return value

    register_profile("test-xor", XorProfile)
    assert "test-xor" in profile_names()
    profile = get_profile("test-xor")
    assert profile.checksum(0, False, b"\x0f\xf0", b"\xff\xff") == 0xFF
    assert profile.next_counter(3, 4) == 1
    with pytest.raises(KeyError):
        get_profile("no-such-profile")
