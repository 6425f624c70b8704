"""The makers' checksum profiles against frames opendbc's tests record, published frames, and the
algorithms as opendbc publishes them; each vector names its source.

opendbc is commaai/opendbc; its functions are in opendbc/can/car_specific.cc (also
opendbc/can/_checksums.py). The checksum field's bits are zeroed by `keep`, as the codec does.
"""

from __future__ import annotations

import pytest

from firmware_py.integrity import ProfileError, get_profile, profile_names

#: Volkswagen MQB frames as opendbc/can/tests/test_checksums.py records them ("recorded reference
#: messages", one per alive counter 0-15; byte 0 is the CRC), by (identifier, message name).
VW_MQB_FRAMES = {
    (0x086, "LWI_01"): (
        "6b00bd0000000000",
        "ee010a0000000000",
        "d802a90000000000",
        "0303bea212000000",
        "7b04312003000000",
        "8b05e28509000000",
        "6306132100000000",
        "6607050000000000",
        "49080d0000000000",
        "5f097e6001000000",
        "af0a722000000000",
        "590b1b0000000000",
        "a80c060000000000",
        "bc0d722000000000",
        "f90e0f0000000000",
        "600f62c000000000",
    ),
    (0x09F, "LH_EPS_03"): (
        "11302e00051c8030",
        "5b318e0305530030",
        "cb32d30605730030",
        "f233280005260030",
        "0b344400055b8030",
        "ed35800003340030",
        "f0368800053d8030",
        "9e37440305410030",
        "6838060105188030",
        "8739510005118030",
        "8c3a290005ac0030",
        "083bbd00058e0030",
        "d43c190005058030",
        "293d5400055b0030",
        "a13e490103048030",
        "e23f0500050a0030",
    ),
    (0x0AD, "Getriebe_11"): (
        "f8e0bfff5f202020",
        "b0e1bfffc6982180",
        "d2e2bfff5f202020",
        "00e3bfffaa202010",
        "f1e4bfff5f202020",
        "c4e5bfff5f202020",
        "dae6bfff5f202020",
        "85e7bfff5f202020",
        "12e8bfff5f202020",
        "45e9bfffaa202010",
        "03eabfffcc202010",
        "fcebbfff5f202120",
        "feecbfffad202010",
        "bdedbfffaa202010",
        "67eebfffaa202010",
        "36efbfffaa202010",
    ),
    (0x0FD, "ESP_21"): (
        "66d01f8045050000",
        "87d11f8052050000",
        "cdd21f8050060000",
        "fdd31f8035020000",
        "fad41f8022050000",
        "fdd51f8084040000",
        "2ed61f80f0030000",
        "9fd71f8000000000",
        "1ed81f80b3030000",
        "61d91f806d050000",
        "44da1f8047020000",
        "86db1f803a020000",
        "39dc1f80cb010000",
        "19dd1f8000000000",
        "8cde1f80ba040000",
        "fbdf1f8046000000",
    ),
    (0x106, "ESP_05"): (
        "908064000000e710",
        "f48164000000e710",
        "908263000000e810",
        "a08363000000e610",
        "e78463000000e810",
        "2e8578040000ea30",
        "7b8663000000e610",
        "718779040000d030",
        "508879040000ea30",
        "818964000000e110",
        "6a8a68000004d010",
        "178b6a040000e610",
        "c78c63000000d110",
        "538d64040000e210",
        "248e63000000e710",
        "3f8f82040000e630",
    ),
    (0x117, "ACC_10"): (
        "9b000040680000ff",
        "ff010040680000ff",
        "53020040680000ff",
        "37030040680000ff",
        "24040040680000ff",
        "40050040680000ff",
        "ec060040680000ff",
        "88070040680000ff",
        "ca080040680000ff",
        "ae090040680000ff",
        "020a0040680000ff",
        "660b0040680000ff",
        "750c0040680000ff",
        "110d0040680000ff",
        "bd0e0040680000ff",
        "d90f0040680000ff",
    ),
    (0x120, "TSK_06"): (
        "c10000020008ff21",
        "340100020008ff21",
        "cc0200020008ff21",
        "1e0300020008ff21",
        "480400020008ff21",
        "4a0500020008ff21",
        "a50600020008ff21",
        "a70700020008ff21",
        "fe0800020008ff21",
        "a80900020008ff21",
        "730a00020008ff21",
        "df0b00020008ff21",
        "050c00020008ff21",
        "b50d00020008ff21",
        "de0e00020008ff21",
        "0b0f00020008ff21",
    ),
    (0x121, "Motor_20"): (
        "b90000c039467efe",
        "853120001a467efe",
        "c71200401a467efe",
        "5393000019467efe",
        "a43400801a467efe",
        "0e55206018467efe",
        "3f0600c0374c7efe",
        "0c07004039467efe",
        "2a0800003a467efe",
        "7f4920801a467efe",
        "2f0a00c039467efe",
        "70bb000017467efe",
        "060c000039467efe",
        "4b9d20e0164c7efe",
        "73fe004016467efe",
        "af0f2080394c7efe",
    ),
    (0x122, "ACC_06"): (
        "148000fe07000018",
        "9f8100fe07000018",
        "0a8200fe07000028",
        "408300fe07000018",
        "2d8400fe07000028",
        "db8500fe07000018",
        "4d8600fe07000028",
        "358700fe07000018",
        "238800fe07000028",
        "4a8900fe07000028",
        "e18a00fe07000028",
        "308b00fe07000028",
        "608c00fe07000028",
        "0d8d00fe07000018",
        "8c8e00fe07000018",
        "6f8f00fe07000028",
    ),
    (0x126, "HCA_01"): (
        "00300dc005fe0700",
        "3e3154c005fe0700",
        "a732bb4005fe0700",
        "963329c005fe0700",
        "5f34000003fe0700",
        "3b35ae4005fe0700",
        "c7367a4005fe0700",
        "6f37764005fe0700",
        "b138000003fe0700",
        "d539000003fe0700",
        "ba3a69c005fe0700",
        "653b104005fe0700",
        "493c72c005fe0700",
        "c63ddf4005fe0700",
        "1d3e2cc105fe0700",
        "9b3f204005fe0700",
    ),
    (0x12B, "GRA_ACC_01"): (
        "8640802a00000000",
        "f441802a00000000",
        "5042802a00000000",
        "0843802a00000000",
        "8844802a00000000",
        "2d45802a00000000",
        "3446802a00000000",
        "1147802a00000000",
        "c448802a00000000",
        "cc49802a00000000",
        "dc4a802a00000000",
        "794b802a00000000",
        "3c4c802a00000000",
        "684d802a00000000",
        "274e802a00000000",
        "0d4f802a00000000",
    ),
    (0x12E, "ACC_07"): (
        "ace07f00fe00c0ff",
        "a2e17f00fe00c0ff",
        "6be27f00fe00c0ff",
        "f2e37f00fe00c0ff",
        "d5e47f00fe00c0ff",
        "35e57f00fe00c0ff",
        "7fe67f00fe00c0ff",
        "6ce77f00fe00c0ff",
        "05e87f00fe00c0ff",
        "79e97f00fe00c0ff",
        "25ea7f00fe00c0ff",
        "d1eb7f00fe00c0ff",
        "72ec7f00fe00c0ff",
        "58ed7f00fe00c0ff",
        "82ee7f00fe00c0ff",
        "85ef7f00fe00c0ff",
    ),
    (0x187, "Motor_EV_01"): (
        "70801500000000f0",
        "07811500000000f0",
        "7a821500000000f0",
        "26831500000000f0",
        "be841500000000f0",
        "5a851500000000f0",
        "fc861500000000f0",
        "9e871500000000f0",
        "af881500000000f0",
        "35891500000000f0",
        "c58a1500000000f0",
        "118b1500000000f0",
        "d08c1500000000f0",
        "e88d1500000000f0",
        "f58e1500000000f0",
        "008f1500000000f0",
    ),
    (0x30C, "ACC_02"): (
        "82f03f0040300040",
        "e6f13f0040300040",
        "4af23f0040300040",
        "2ef33f0040300040",
        "3df43f0040300040",
        "59f53f0040300040",
        "f5f63f0040300040",
        "91f73f0040300040",
        "d3f83f0040300040",
        "b7f93f0040300040",
        "1bfa3f0040300040",
        "7ffb3f0040300040",
        "6cfc3f0040300040",
        "08fd3f0040300040",
        "a4fe3f0040300040",
        "c0ff3f0040300040",
    ),
    (0x30F, "SWA_01"): (
        "1000100000000000",
        "7401100000000000",
        "d802100000000000",
        "bc03100000000000",
        "af04100000000000",
        "cb05100000000000",
        "6706100000000000",
        "0307100000000000",
        "4108100000000000",
        "2509100000000000",
        "890a100000000000",
        "ed0b100000000000",
        "fe0c100000000000",
        "9a0d100000000000",
        "360e100000000000",
        "520f100000000000",
    ),
    (0x324, "ACC_04"): (
        "ba00000000000010",
        "de01000000000010",
        "7202000000000010",
        "1603000000000010",
        "0504000000000010",
        "4405000000000000",
        "e806000000000000",
        "a907000000000010",
        "eb08000000000010",
        "8f09000000000010",
        "060a000000000000",
        "470b000000000010",
        "710c000000000000",
        "150d000000000000",
        "b90e000000000000",
        "dd0f000000000000",
    ),
    (0x3C0, "Klemmen_Status_01"): (
        "74000300",
        "c1010300",
        "31020300",
        "84030300",
        "fe040300",
        "4b050300",
        "bb060300",
        "0e070300",
        "4f080300",
        "fa090300",
        "0a0a0300",
        "bf0b0300",
        "c50c0300",
        "700d0300",
        "800e0300",
        "350f0300",
    ),
    (0x65D, "ESP_20"): (
        "98302b1000002281",
        "c8312b1000002281",
        "9d322b1000002281",
        "1f332b1000002281",
        "6e342b1000002281",
        "61352b1000002281",
        "6f362b1000002281",
        "e5372b1000002281",
        "f8382b1000002281",
        "e1392b1000002281",
        "aa3a2b1000002281",
        "e63b2b1000002281",
        "ef3c2b1000002281",
        "bb3d2b1000002281",
        "9b3e2b1000002281",
        "723f2b1000002281",
    ),
}


def _keep(length: int, checksum_byte: int, mask: int = 0x00) -> bytes:
    """`keep` for a payload of `length` bytes whose checksum field is `checksum_byte` (its bits
    that `mask` leaves 1 are data)."""
    return bytes(mask if i == checksum_byte else 0xFF for i in range(length))


def test_every_maker_profile_is_registered() -> None:
    assert {"toyota", "hyundai-nibble", "hyundai-crc8", "honda", "vw-mqb", "subaru"} <= set(profile_names())


@pytest.mark.parametrize(("ident", "name"), list(VW_MQB_FRAMES))
def test_vw_mqb_reproduces_the_recorded_frames(ident: int, name: str) -> None:
    profile = get_profile("vw-mqb")
    keep = _keep(8, 0)
    check = profile.checker(ident, False, keep)
    for counter, text in enumerate(VW_MQB_FRAMES[(ident, name)]):
        data = bytes.fromhex(text)
        assert data[1] & 0x0F == counter
        assert profile.checksum(ident, False, data, keep) == data[0], (name, counter)
        assert check(data) == data[0]
        damaged = bytes([data[0], data[1], data[2] ^ 0x10, *data[3:]])
        assert check(damaged) != data[0]  # a CRC-8 sees every single-bit error


def test_vw_mqb_refuses_a_message_without_a_data_id() -> None:
    with pytest.raises(ProfileError, match="no E2E data ID for message 0x7FF"):
        get_profile("vw-mqb").checker(0x7FF, False, _keep(8, 0))


def test_vw_mqb_crc_is_autosar_crc8h2f() -> None:
    """The CRC before the data ID is CRC-8H2F: its check value is 0xDF over "123456789" (AUTOSAR's
    Specification of CRC Routines)."""
    from firmware_py.integrity import _CRC8H2F_TABLE

    crc = 0xFF
    for b in b"123456789":
        crc = _CRC8H2F_TABLE[crc ^ b]
    assert crc ^ 0xFF == 0xDF


def test_toyota_matches_opendbcs_packer() -> None:
    """opendbc/can/tests/test_packer_parser.py (test_allow_undefined_msgs): ACC_CONTROL, 0x343,
    all signals 0, packs to 00 00 00 00 00 00 00 4E: 8 + 0x03 + 0x43."""
    data = bytes.fromhex("000000000000004E")
    assert get_profile("toyota").checksum(0x343, False, data, _keep(8, 7)) == 0x4E
    assert get_profile("id-sum").checksum(0x343, False, data, _keep(8, 7)) == 0x4E  # the same sum


def test_honda_matches_opendbcs_test_values() -> None:
    """opendbc/can/tests/test_checksums.py (test_honda_checksum) packs LKAS_HUD (0x33D) and
    LKAS_HUD_A (0x33DA, 29-bit) with counters 0-3 and asserts checksums 11, 10, 9, 8 and 4, 3, 2, 1.
    The frames are rebuilt from the DBC layout (SET_ME_X41 = 0x41 at 6|7, STEERING_REQUIRED and
    SOLID_LANES set; COUNTER 37|2 and CHECKSUM 35|4 in byte 4)."""
    honda = get_profile("honda")
    keep = _keep(5, 4, 0xF0)
    for counter, want in enumerate((11, 10, 9, 8)):
        data = bytes.fromhex(f"41050000{counter << 4 | want:02X}")
        assert honda.checksum(0x33D, False, data, keep) == want
    for counter, want in enumerate((4, 3, 2, 1)):
        data = bytes.fromhex(f"41050000{counter << 4 | want:02X}")
        assert honda.checksum(0x33DA, True, data, keep) == want


def test_hyundai_nibble_sum_matches_published_kia_frames() -> None:
    """Kia EMS_DCT11 (0x081) frames published in rusefi/rusefi_documentation issue #493, with the
    layout of opendbc/dbc/hyundai_kia_generic.dbc: CF_Ems_AliveCounter 56|4 (byte 7's low nibble),
    CF_Ems_ChkSum 60|4 (its high nibble)."""
    profile = get_profile("hyundai-nibble")
    keep = _keep(8, 7, 0x0F)
    for text in ("40845F0000000057", "40845F0000000048", "40845F00000000FD", "40845F00000000C0"):
        data = bytes.fromhex(text)
        assert profile.checksum(0x081, False, data, keep) == data[7] >> 4, text
        assert get_profile("nibble-sum").checksum(0x081, False, data, keep) == data[7] >> 4


def _crcmod_msb(poly: int, init_crc: int, xor_out: int, data: bytes) -> int:
    """crcmod's `mkCrcFun(poly, initCrc, rev=False, xorOut)` bit by bit: crcmod's `initCrc` is the
    CRC of no data, so the register starts at initCrc ^ xorOut (crcmod's documentation)."""
    crc = init_crc ^ xor_out
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ (poly & 0xFF)) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xor_out


def test_hyundai_crc8_is_opendbcs_crcmod_definition() -> None:
    """opendbc/car/hyundai/hyundaican.py: `crcmod.mkCrcFun(0x11D, initCrc=0xFD, rev=False,
    xorOut=0xdf)`, over the payload but the checksum byte (LKAS11: bytes 0-5 and 7)."""
    profile = get_profile("hyundai-crc8")
    assert _crcmod_msb(0x11D, 0xFD, 0xDF, b"") == 0xFD  # the definition's own initCrc
    assert profile.checksum(0x340, False, b"123456789", bytes([0xFF] * 9)) == 0x1E
    for text in ("0A00009E4000E700", "0000000000000000", "FF12345678ABCDEF"):
        data = bytes.fromhex(text)
        covered = data[:6] + data[7:]
        assert profile.checksum(0x340, False, data, _keep(8, 6)) == _crcmod_msb(0x11D, 0xFD, 0xDF, covered)
    assert profile.checksum(0x340, False, bytes.fromhex("0A00009E4000E700"), _keep(8, 6)) == 0xE7


def test_subaru_sums_the_identifier_and_the_payload_but_byte_0() -> None:
    """opendbc's `subaru_checksum`: the identifier's bytes + bytes 1-7, mod 256 (no literal frame
    is published; ES_LKAS 0x122 with a counter of 3 in byte 1: 0x22 + 0x01 + 0x03)."""
    subaru = get_profile("subaru")
    assert subaru.checksum(0x122, False, bytes.fromhex("2603000000000000"), _keep(8, 0)) == 0x26
    data = bytes.fromhex("00FFFFFFFFFFFFFF")  # 7 × 0xFF + 0x40: the sum wraps
    assert subaru.checksum(0x040, False, data, _keep(8, 0)) == (0x40 + 7 * 0xFF) & 0xFF
