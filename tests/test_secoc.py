"""SecOC-style authentication: AES-128-CMAC, the secured-frame layout, verifier, signer, key file.

The CMAC is checked against RFC 4493's published examples (section 4, "Test Vectors") and against
`cryptography.hazmat.primitives.cmac.CMAC`, an implementation independent of firmware_py's.
"""

from __future__ import annotations

import errno
import hmac
import os
import random
import stat
import struct
import tomllib
from pathlib import Path
from typing import Any

import cantools
import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from firmware_py import secoc
from firmware_py.secoc import (
    ACCEPTED,
    CREDENTIAL_NAME,
    FRESHNESS_MAX,
    MAC_FAILED,
    STALE,
    AuthLayout,
    Cmac,
    KeyFileError,
    Signer,
    Verifier,
    default_data_id,
    default_key_path,
    load_key,
    mac_input,
)

ROOT = Path(__file__).resolve().parent.parent
FD_DBC = ROOT / "dbc" / "torquecomp_p2_fd.dbc"
CLASSIC_DBC = ROOT / "dbc" / "torquecomp_p2.dbc"

# RFC 4493 section 4: K, the 64-byte message M and the MACs of its first 0, 16, 40 and 64 bytes.
RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172a"
    "ae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52ef"
    "f69f2445df4f9b17ad2b417be66c3710"
)
RFC4493_EXAMPLES = [
    (0, "bb1d6929e95937287fa37d129b756746"),
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"),
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),
]

KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
LAYOUT = AuthLayout(8, 8, 8, 16, 8)
AUTHENTIC = bytes.fromhex("a00f640001000377")


def _load(path: Path) -> Any:
    return cantools.database.load_file(str(path), strict=True)


def reference_mac(key: bytes, message: bytes) -> bytes:
    c = CMAC(algorithms.AES(key))
    c.update(message)
    return c.finalize()


def reference_frame(key: bytes, data_id: int, authentic: bytes, freshness: int) -> bytes:
    """A secured frame built from the profile's definition with cryptography's CMAC."""
    tag = reference_mac(key, data_id.to_bytes(2, "big") + authentic + freshness.to_bytes(8, "big"))[:8]
    return authentic + freshness.to_bytes(8, "big") + tag


# --- the CMAC ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("length", "tag"), RFC4493_EXAMPLES)
def test_cmac_matches_rfc4493_examples(length: int, tag: str) -> None:
    assert Cmac(RFC4493_KEY).mac(RFC4493_MESSAGE[:length]).hex() == tag


def test_cmac_matches_cryptography_for_every_length_and_random_keys() -> None:
    rng = random.Random(4493)
    for length in range(0, 81):
        key = rng.randbytes(16)
        message = rng.randbytes(length)
        assert Cmac(key).mac(message) == reference_mac(key, message), length


def test_cmac_tagger_is_reusable_and_the_message_is_its_big_endian_integer() -> None:
    cmac = Cmac(KEY)
    tag = cmac.tagger(18)
    rng = random.Random(1)
    for _ in range(200):
        message = rng.randbytes(18)
        assert tag(int.from_bytes(message, "big")) == reference_mac(KEY, message)


@pytest.mark.parametrize("size", [0, 15, 24, 32])
def test_cmac_takes_aes128_keys_only(size: int) -> None:
    with pytest.raises(ValueError, match="16 bytes"):
        Cmac(bytes(size))


# --- verifier and signer ----------------------------------------------------------------------


def test_mac_input_is_data_id_payload_freshness() -> None:
    assert mac_input(0x0100, AUTHENTIC, 5) == b"\x01\x00" + AUTHENTIC + bytes(7) + b"\x05"
    assert default_data_id(0x100) == 0x100
    assert default_data_id(0x18FEF100) == 0xF100


def test_verifier_accepts_a_frame_built_from_the_definition() -> None:
    v = Verifier(KEY, 0x100, LAYOUT)
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 7)) == ACCEPTED
    assert v.freshness == 7
    assert v.verify(bytearray(reference_frame(KEY, 0x100, AUTHENTIC, 8))) == ACCEPTED
    assert (v.freshness, v.failures_mac, v.failures_stale) == (8, 0, 0)


def test_signer_writes_what_the_definition_gives_and_counts_up_from_its_start() -> None:
    s = Signer(KEY, 0x120, LAYOUT, 41)
    assert s.freshness == 40
    for freshness in (41, 42, 43):
        buf = bytearray(AUTHENTIC + bytes(16))
        s.sign(buf)
        assert bytes(buf) == reference_frame(KEY, 0x120, AUTHENTIC, freshness)
        assert s.freshness == freshness


def test_signer_ignores_what_the_auth_bytes_held_before() -> None:
    s1, s2 = Signer(KEY, 0x100, LAYOUT, 1), Signer(KEY, 0x100, LAYOUT, 1)
    a, b = bytearray(AUTHENTIC + bytes(16)), bytearray(AUTHENTIC + b"\xa5" * 16)
    s1.sign(a)
    s2.sign(b)
    assert a == b


def test_every_single_bit_flip_fails_the_mac_and_leaves_the_mark() -> None:
    good = reference_frame(KEY, 0x100, AUTHENTIC, 1000)
    v = Verifier(KEY, 0x100, LAYOUT)
    v.restore_freshness(10)
    for bit in range(8 * len(good)):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert v.verify(bad) == MAC_FAILED, bit
    assert (v.freshness, v.failures_mac, v.failures_stale) == (10, 192, 0)
    assert v.verify(good) == ACCEPTED


def test_a_forged_frame_with_a_high_freshness_never_moves_the_mark() -> None:
    v = Verifier(KEY, 0x100, LAYOUT)
    forged = bytearray(reference_frame(KEY, 0x100, AUTHENTIC, 5))
    forged[8:16] = (FRESHNESS_MAX).to_bytes(8, "big")  # freshness raised, MAC left
    assert v.verify(forged) == MAC_FAILED
    assert v.freshness == 0
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 5)) == ACCEPTED


def test_replays_and_older_or_equal_freshness_are_stale() -> None:
    v = Verifier(KEY, 0x100, LAYOUT)
    recorded = [reference_frame(KEY, 0x100, AUTHENTIC, f) for f in (1, 2, 3)]
    assert [v.verify(f) for f in recorded] == [ACCEPTED] * 3
    assert [v.verify(f) for f in recorded] == [STALE] * 3  # the same frames again
    assert (v.freshness, v.failures_mac, v.failures_stale) == (3, 0, 3)
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 10)) == ACCEPTED
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 9)) == STALE  # a gap is fine, going back is not
    assert v.freshness == 10


def test_freshness_zero_is_never_accepted() -> None:
    assert Verifier(KEY, 0x100, LAYOUT).verify(reference_frame(KEY, 0x100, AUTHENTIC, 0)) == STALE


def test_the_data_id_and_the_key_are_covered() -> None:
    frame = reference_frame(KEY, 0x100, AUTHENTIC, 1)
    assert Verifier(KEY, 0x101, LAYOUT).verify(frame) == MAC_FAILED
    assert Verifier(bytes(16), 0x100, LAYOUT).verify(frame) == MAC_FAILED


@pytest.mark.parametrize("length", [0, 8, 23, 25, 64])
def test_a_frame_of_another_length_fails_the_mac(length: int) -> None:
    v = Verifier(KEY, 0x100, LAYOUT)
    frame = reference_frame(KEY, 0x100, AUTHENTIC, 1)
    assert v.verify((frame * 3)[:length]) == MAC_FAILED
    assert v.failures_mac == 1


def test_the_mac_is_compared_in_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[bytes, bytes]] = []
    compare = hmac.compare_digest

    def spy(a: Any, b: Any) -> bool:
        calls.append((bytes(a), bytes(b)))
        return compare(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)  # the module secoc calls it through
    frame = reference_frame(KEY, 0x100, AUTHENTIC, 1)
    assert Verifier(KEY, 0x100, LAYOUT).verify(frame) == ACCEPTED
    assert calls == [(frame[16:], frame[16:])]


def test_restore_freshness_only_raises_the_mark() -> None:
    v = Verifier(KEY, 0x100, LAYOUT)
    v.restore_freshness(100)
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 100)) == STALE
    v.restore_freshness(5)
    assert v.freshness == 100
    assert v.verify(reference_frame(KEY, 0x100, AUTHENTIC, 101)) == ACCEPTED
    for bad in (-1, FRESHNESS_MAX + 1):
        with pytest.raises(ValueError):
            v.restore_freshness(bad)


def test_signer_refuses_to_wrap_and_other_lengths() -> None:
    s = Signer(KEY, 0x100, LAYOUT, FRESHNESS_MAX)
    buf = bytearray(AUTHENTIC + bytes(16))
    s.sign(buf)
    assert Verifier(KEY, 0x100, LAYOUT).verify(buf) == ACCEPTED
    before = bytes(buf)
    with pytest.raises(OverflowError):
        s.sign(buf)
    assert bytes(buf) == before and s.freshness == FRESHNESS_MAX
    with pytest.raises(ValueError):
        s.sign(bytearray(8))


@pytest.mark.parametrize("start", [0, -1, FRESHNESS_MAX + 1])
def test_signer_start_must_be_a_positive_64_bit_value(start: int) -> None:
    with pytest.raises(ValueError, match="freshness_start"):
        Signer(KEY, 0x100, LAYOUT, start)


@pytest.mark.parametrize("data_id", [-1, 0x10000])
def test_data_id_is_16_bits(data_id: int) -> None:
    with pytest.raises(ValueError, match="data ID"):
        Verifier(KEY, data_id, LAYOUT)


def test_a_longer_mac_and_authentic_part_work_too() -> None:
    layout = AuthLayout(20, 20, 8, 28, 16)  # a 44-byte frame, full 128-bit MAC
    s, v = Signer(KEY, 7, layout, 1), Verifier(KEY, 7, layout)
    authentic = bytes(range(20))
    buf = bytearray(authentic + bytes(24))
    s.sign(buf)
    assert buf[28:] == reference_mac(KEY, mac_input(7, authentic, 1))
    assert v.verify(buf) == ACCEPTED


# --- the layout from a DBC --------------------------------------------------------------------


def test_every_message_of_the_fd_contract_has_the_shipped_layout() -> None:
    db = _load(FD_DBC)
    for message in db.messages:
        layout = AuthLayout.of(message, "SecOcFreshness", "SecOcMac")
        assert layout == LAYOUT and layout.frame_bytes == 24, message.name
    assert LAYOUT.keep_mask() == b"\xff" * 8 + bytes(16)


def test_the_layout_agrees_with_cantools_encoding() -> None:
    db = _load(FD_DBC)
    message = db.get_message_by_name("ENG_1")
    values = {"EngSpeed": 1000, "EngTrqNetNom": 10, "EngRunning": 1, "AliveCounter": 3, "Checksum": 0}
    data = message.encode({**values, "SecOcFreshness": 0x0102030405060708, "SecOcMac": 0x1112131415161718})
    assert data[LAYOUT.freshness_offset : LAYOUT.mac_offset] == bytes(range(1, 9))
    assert data[LAYOUT.mac_offset :] == bytes(range(0x11, 0x19))


def _message(signals: str, length: int = 24) -> Any:
    text = f'VERSION ""\nNS_ :\nBS_:\nBU_: A B\nBO_ 256 M: {length} A\n{signals}\n'
    db: Any = cantools.database.load_string(text, strict=False)
    return db.get_message_by_name("M")


GOOD = (
    ' SG_ X : 0|16@1+ (1,0) [0|0] "" B\n'
    ' SG_ F : 71|64@0+ (1,0) [0|0] "" B\n'
    ' SG_ T : 135|64@0+ (1,0) [0|0] "" B'
)


MAC_FIRST = (
    ' SG_ X : 0|16@1+ (1,0) [0|0] "" B\n'
    ' SG_ T : 71|64@0+ (1,0) [0|0] "" B\n'
    ' SG_ F : 135|64@0+ (1,0) [0|0] "" B'
)
NO_AUTHENTIC = ' SG_ F : 7|64@0+ (1,0) [0|0] "" B\n SG_ T : 71|64@0+ (1,0) [0|0] "" B'


@pytest.mark.parametrize(
    ("signals", "length", "reason"),
    [
        (GOOD.replace(" SG_ F ", " SG_ G "), 24, "M: no signal F"),
        (GOOD.replace(" SG_ T ", " SG_ U "), 24, "M: no signal T"),
        (GOOD.replace("71|64@0+", "64|64@1+"), 24, "M.F: must be big-endian"),
        (GOOD.replace("135|64@0+", "128|64@1+"), 24, "M.T: must be big-endian"),
        (GOOD.replace("71|64@0+", "70|64@0+"), 24, "M.F: must start on a byte boundary"),
        (GOOD.replace("135|64@0+", "135|60@0+"), 24, "M.T: must start on a byte boundary and fill whole"),
        (GOOD.replace("71|64@0+", "71|32@0+").replace("135|64", "103|64"), 20, "M.F: must be 64 bits"),
        (GOOD.replace("135|64@0+", "135|32@0+"), 20, "M.T: must be 64 to 128 bits"),
        (GOOD.replace("135|64@0+", "143|64@0+"), 25, "M.T: must start right after F"),
        (MAC_FIRST, 24, "M.T: must start right after F"),
        (GOOD, 32, "M.T: must end the 32-byte frame"),
        (GOOD.replace("0|16@1+", "60|8@1+"), 24, "M.X: overlaps F/T"),
        (GOOD.replace("0|16@1+", "63|16@0+"), 24, "M.X: overlaps F/T"),  # Motorola: bytes 7 and 8
        (NO_AUTHENTIC, 16, "M.F: leaves no authentic part"),
    ],
)
def test_layout_of_refuses_with_a_one_line_reason(signals: str, length: int, reason: str) -> None:
    with pytest.raises(ValueError) as info:
        AuthLayout.of(_message(signals, length), "F", "T")
    assert str(info.value).startswith(reason), str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("other", ["0|16@1+", "7|16@0+", "56|8@1+", "39|32@0+"])
def test_layout_of_takes_any_signal_within_the_authentic_part(other: str) -> None:
    assert AuthLayout.of(_message(GOOD.replace("0|16@1+", other)), "F", "T") == LAYOUT


@pytest.mark.parametrize(
    "fields",
    [
        (0, 0, 8, 8, 8),
        (8, 8, 4, 12, 8),
        (8, 8, 8, 16, 4),
        (8, 8, 8, 16, 17),
        (8, 9, 8, 17, 8),
        (8, 8, 8, 17, 8),
    ],
)
def test_an_inconsistent_layout_is_refused(fields: tuple[int, int, int, int, int]) -> None:
    with pytest.raises(ValueError):
        AuthLayout(*fields)


# --- the shipped FD contract ------------------------------------------------------------------


def _signal_facts(s: Any) -> tuple[Any, ...]:
    return (s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum, s.unit,
            s.choices, s.receivers, s.comment)  # fmt: skip


def test_fd_contract_is_the_classic_one_in_24_byte_fd_frames_plus_tqc_cmd() -> None:
    fd = _load(FD_DBC)
    classic = _load(CLASSIC_DBC)
    for old in classic.messages:
        new = fd.get_message_by_frame_id(old.frame_id)
        assert (new.name, new.length, new.is_fd, new.is_extended_frame) == (old.name, 24, True, False)
        assert (new.senders, new.cycle_time, new.comment) == (old.senders, old.cycle_time, old.comment)
        assert {s.name for s in new.signals} == {s.name for s in old.signals} | {"SecOcFreshness", "SecOcMac"}
        for s in old.signals:
            assert _signal_facts(new.get_signal_by_name(s.name)) == _signal_facts(s), (old.name, s.name)
    cmd = fd.get_message_by_name("TQC_CMD")
    assert (cmd.frame_id, cmd.length, cmd.is_fd, cmd.senders) == (0x310, 24, True, ["DIAG"])
    assert {s.name: (s.start, s.length) for s in cmd.signals} == {
        "Command": (0, 4),
        "CHatCmd": (8, 16),
        "AliveCounter": (48, 4),
        "Checksum": (56, 8),
        "SecOcFreshness": (71, 64),
        "SecOcMac": (135, 64),
    }
    assert cmd.get_signal_by_name("CHatCmd").scale == 0.0001
    assert dict(cmd.get_signal_by_name("Command").choices) == {
        0: "NONE",
        1: "SET_C_HAT",
        2: "FREEZE",
        3: "UNFREEZE",
    }
    assert {m.name for m in fd.messages} == {m.name for m in classic.messages} | {"TQC_CMD"}


def test_fd_configuration_is_the_shipped_one_plus_the_auth_and_command_tables() -> None:
    classic = tomllib.loads((ROOT / "dbc" / "torquecomp.toml").read_text())
    fd = tomllib.loads((ROOT / "dbc" / "torquecomp_fd.toml").read_text())
    assert fd["contract"].pop("auth") == {
        "key_file": "",
        "freshness_signal": "SecOcFreshness",
        "mac_signal": "SecOcMac",
        "sign_outputs": True,
    }
    assert fd["contract"].pop("commands") == {
        "message": "TQC_CMD",
        "command_signal": "Command",
        "value_signal": "CHatCmd",
    }
    assert fd["contract"].pop("dbc") == "torquecomp_p2_fd.dbc"
    classic["contract"].pop("dbc")
    assert fd == classic


# --- the key file -----------------------------------------------------------------------------


def _key_file(tmp_path: Path, content: bytes, mode: int = 0o600, name: str = "key") -> Path:
    path = tmp_path / name
    path.write_bytes(content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize(
    "content",
    [KEY.hex().encode(), KEY.hex().encode() + b"\n", KEY.hex().upper().encode(), KEY],
)
def test_key_file_hex_or_raw(tmp_path: Path, content: bytes) -> None:
    assert load_key(_key_file(tmp_path, content)) == KEY


def test_raw_key_may_hold_any_byte(tmp_path: Path) -> None:
    raw = b"\n" * 15 + b"0"
    assert load_key(_key_file(tmp_path, raw, 0o400)) == raw


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o601, 0o610, 0o660, 0o666, 0o440, 0o444])
def test_key_file_readable_by_others_is_refused(tmp_path: Path, mode: int) -> None:
    path = _key_file(tmp_path, KEY.hex().encode(), mode)
    with pytest.raises(KeyFileError) as info:
        load_key(path)
    message = str(info.value)
    assert message == (
        f"{path}: the key file is readable by group or others (mode {mode:04o}): chmod 600 {path}"
    )


@pytest.mark.parametrize(
    "content",
    [
        b"",
        KEY.hex().encode()[:-1],
        KEY.hex().encode() + b"0",
        KEY.hex().encode() + b"\n\n",
        KEY.hex().encode() + b"\r\n",
        b" " + KEY.hex().encode()[1:],
        KEY.hex().encode()[:-1] + b"g",
        b"0011 2233 4455 6677 8899 aabb ccdd eeff"[:32],
        KEY + b"\n",
        KEY * 2,
        b"0" * 4096,
    ],
)
def test_key_file_content_other_than_a_key_is_refused(tmp_path: Path, content: bytes) -> None:
    path = _key_file(tmp_path, content)
    with pytest.raises(KeyFileError) as info:
        load_key(path)
    message = str(info.value)
    assert message.startswith(f"{path}: the key file must hold 32 hex digits") and "\n" not in message


def test_not_a_regular_file_is_refused_and_a_fifo_does_not_block(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo, 0o600)
    directory = tmp_path / "dir"
    directory.mkdir(mode=0o700)
    for path in (fifo, directory, Path("/dev/null")):
        with pytest.raises(KeyFileError, match="not a regular file") as info:
            load_key(path)
        assert str(info.value).startswith(f"{path}: ")


def test_a_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError) as info:
        load_key(tmp_path / "absent")
    assert str(info.value) == f"{tmp_path / 'absent'}: cannot open the key file: No such file or directory"


def test_a_symlink_is_followed_and_its_target_checked(tmp_path: Path) -> None:
    good = _key_file(tmp_path, KEY.hex().encode(), 0o600, "good")
    loose = _key_file(tmp_path, KEY.hex().encode(), 0o644, "loose")
    (tmp_path / "to-good").symlink_to(good)
    (tmp_path / "to-loose").symlink_to(loose)
    assert load_key(tmp_path / "to-good") == KEY
    with pytest.raises(KeyFileError, match="mode 0644"):
        load_key(tmp_path / "to-loose")
    assert stat.S_ISLNK(os.lstat(tmp_path / "to-good").st_mode)


# POSIX ACLs as Linux stores them in system.posix_acl_access (include/uapi/linux/posix_acl_xattr.h):
# version 2, then (tag, permissions, id) per entry; set with os.setxattr, which is what setfacl does.
USER_OBJ, USER, GROUP_OBJ, GROUP, MASK, OTHER = 1, 2, 4, 8, 16, 32
NO_ID = 0xFFFF_FFFF
R = 4


def _acl(*named: tuple[int, int, int], group_obj: int = 0, mask: int = R) -> bytes:
    """An access ACL: the owner reads, `named` (tag, permissions, id) entries, the owning group's
    permissions, the mask, nothing for others (entries in the kernel's order: by tag, then id)."""
    entries = [(USER_OBJ, R, NO_ID), *sorted(named), (GROUP_OBJ, group_obj, NO_ID)]
    entries = sorted(entries, key=lambda e: (e[0], e[2] if e[2] != NO_ID else -1))
    entries += [(MASK, mask, NO_ID), (OTHER, 0, NO_ID)]
    return struct.pack("<I", 2) + b"".join(struct.pack("<HHI", *e) for e in entries)


def _with_acl(path: Path, raw: bytes) -> Path:
    try:
        os.setxattr(path, "system.posix_acl_access", raw)
    except OSError as exc:
        if exc.errno in (errno.ENOTSUP, errno.EOPNOTSUPP, errno.EPERM):
            pytest.skip(f"no POSIX ACLs on {path.parent}: {exc.strerror}")
        raise
    return path


def test_a_credential_readable_through_an_acl_entry_for_this_process_is_accepted(tmp_path: Path) -> None:
    """What systemd's LoadCredential= writes where its credentials file system takes ACLs: 0400,
    owned by the manager, an ACL entry reading for the service's user (mode shown 0440)."""
    path = _key_file(tmp_path, KEY.hex().encode() + b"\n", 0o400)
    if os.geteuid() == 0:
        os.chown(path, 4242, 4242)  # as systemd: the owner is not the reader
    _with_acl(path, _acl((USER, R, os.geteuid())))
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o440
    assert load_key(path) == KEY


@pytest.mark.parametrize(
    ("named", "group_obj", "who"),
    [
        ([(USER, R, 4343)], 0, "user 4343"),
        ([(GROUP, R, 4344)], 0, "group 4344"),
        ([], R, "the owning group"),
        ([(USER, 1, 4343), (GROUP, 2, 4344)], 1, "user 4343, the owning group, group 4344"),
    ],
)
def test_an_acl_that_gives_anyone_else_access_is_refused(
    tmp_path: Path, named: list[tuple[int, int, int]], group_obj: int, who: str
) -> None:
    path = _key_file(tmp_path, KEY.hex().encode(), 0o400)
    _with_acl(path, _acl((USER, R, os.geteuid()), *named, group_obj=group_obj, mask=7))
    mode = stat.S_IMODE(os.stat(path).st_mode)
    with pytest.raises(KeyFileError) as info:
        load_key(path)
    assert str(info.value) == (
        f"{path}: the key file's ACL (mode {mode:04o}) gives {who} access besides its owner and this "
        f"process (uid {os.geteuid()}): setfacl -b {path} && chmod 600 {path}"
    )


def test_acl_entries_the_mask_takes_away_give_no_access(tmp_path: Path) -> None:
    path = _key_file(tmp_path, KEY.hex().encode(), 0o400)
    _with_acl(path, _acl((USER, R, 4343), (GROUP, R, 4344), group_obj=R, mask=0))
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o400
    assert load_key(path) == KEY


def test_an_acl_does_not_excuse_permissions_for_others(tmp_path: Path) -> None:
    path = _key_file(tmp_path, KEY.hex().encode(), 0o400)
    _with_acl(path, _acl((USER, R, os.geteuid())))
    path.chmod(0o444)
    with pytest.raises(KeyFileError, match=r"readable by group or others \(mode 0444\): chmod 600"):
        load_key(path)


@pytest.mark.parametrize(
    "raw",
    [b"", b"\x02\x00\x00", struct.pack("<I", 1) + _acl()[4:], _acl()[:-1], _acl((64, R, 7))],
    ids=["empty", "short", "version-1", "cut-entry", "unknown-tag"],
)
def test_an_acl_that_cannot_be_read_refuses_the_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, raw: bytes
) -> None:
    """Not version 2, not whole entries, an unknown tag: refused (faked, the kernel stores no such ACL)."""
    path = _key_file(tmp_path, KEY.hex().encode(), 0o440)
    monkeypatch.setattr(secoc, "_read_acl", lambda fd: raw)
    with pytest.raises(KeyFileError, match="gives an unreadable ACL access"):
        load_key(path)


@pytest.mark.parametrize("code", [errno.ENODATA, errno.ENOTSUP, errno.EOPNOTSUPP])
def test_group_bits_without_an_acl_are_group_permissions(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int
) -> None:
    """A file system without ACLs (ramfs, or not supported) or a file without one: refused as before."""
    path = _key_file(tmp_path, KEY.hex().encode(), 0o440)

    def no_acl(target: int, name: str) -> bytes:
        assert isinstance(target, int) and name == "system.posix_acl_access"  # the opened descriptor's
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(os, "getxattr", no_acl)
    with pytest.raises(KeyFileError, match=r"readable by group or others \(mode 0440\)"):
        load_key(path)


def test_an_acl_read_error_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _key_file(tmp_path, KEY.hex().encode(), 0o440)

    def broken(target: int, name: str) -> bytes:
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(os, "getxattr", broken)
    with pytest.raises(KeyFileError) as info:
        load_key(path)
    assert str(info.value) == f"{path}: cannot read the key file: {os.strerror(errno.EIO)}"


def test_default_key_path_is_the_systemd_credential() -> None:
    assert (
        default_key_path({"CREDENTIALS_DIRECTORY": "/run/credentials/torquecomp.service"})
        == Path("/run/credentials/torquecomp.service") / CREDENTIAL_NAME
    )
    assert CREDENTIAL_NAME == "torquecomp-secoc-key"
    assert default_key_path({}) is None
    assert default_key_path({"CREDENTIALS_DIRECTORY": ""}) is None


def test_default_key_path_reads_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", "/run/credentials/x")
    assert default_key_path() == Path("/run/credentials/x/torquecomp-secoc-key")
    monkeypatch.delenv("CREDENTIALS_DIRECTORY")
    assert default_key_path() is None
