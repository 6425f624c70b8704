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


@pytest.mark.parametrize("length", [1, 2, 3, 5, 7, 8])
@pytest.mark.parametrize("extended", [False, True])
def test_crc8_linear_form_equals_the_bytewise_crc(length: int, extended: bool) -> None:
    # the generated decoders and encoders inline the linear form; it must be the same CRC
    import random

    rng = random.Random(f"{length}/{extended}")
    profile = get_profile("torquecomp-crc8")
    for _ in range(20):
        arbitration_id = rng.getrandbits(29 if extended else 11)
        keep = bytes(rng.choice((0xFF, 0x00, 0x0F, 0xF0)) for _ in range(length))
        linear = profile.linear_form(arbitration_id, extended, keep)
        assert linear is not None
        names = [f"t{j}" for j in range(len(linear.tables))]
        inline = eval(  # the exact source the code generator emits
            "lambda le: " + linear.expression("le", names), dict(zip(names, linear.tables, strict=True))
        )
        for _ in range(200):
            data = bytes(rng.getrandbits(8) for _ in range(length))
            expected = profile.checksum(arbitration_id, extended, data, keep)
            le = int.from_bytes(data, "little")
            assert linear(le) == expected
            assert inline(le) == expected


def test_profiles_without_a_linear_form_fall_back_to_bytes() -> None:
    for name in ("nibble-sum", "id-sum", "none"):
        assert get_profile(name).linear_form(0x100, False, b"\xff" * 8) is None
