"""Frame authentication following AUTOSAR SecOC: a truncated AES-128-CMAC and a freshness counter.

The profile (docs/security.md): a secured frame is the authentic part (the frame's first
`AuthLayout.authentic_bytes` bytes, the classic layout with its counter and checksum), then the
freshness value (8 bytes big-endian, the full 64-bit counter), then the MAC (big-endian). The MAC is
AES-128-CMAC (RFC 4493) over

    DataID (2 bytes big-endian) || authentic part || freshness value (8 bytes big-endian)

truncated to its most significant `mac_bytes` bytes, as AUTOSAR SWS SecOC builds the data to
authenticate (data ID, authentic PDU, freshness value) and truncates the authenticator. A receiver
(`Verifier`) checks the MAC first and only then the freshness, which must be strictly greater than
the greatest it has accepted for that data ID; a sender (`Signer`) counts its freshness up by one
per frame.

Per frame the work is two AES block encryptions (an 18-byte message) on an ECB encryptor made once
per key, with the CMAC subkeys K1/K2 precomputed: no cipher object is created per frame. The module
is pure (no clock); the only I/O is `load_key` reading the key file.
"""

from __future__ import annotations

import errno
import hmac
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

#: `Verifier.verify` results.
ACCEPTED = 0
MAC_FAILED = 1
STALE = 2

KEY_BYTES = 16
FRESHNESS_BYTES = 8
FRESHNESS_MAX = (1 << 64) - 1
DATA_ID_MAX = 0xFFFF
#: The MAC's allowed length, bytes: at least 64 bits (NIST SP 800-38B, appendix A), at most the CMAC.
MAC_BYTES_MIN = 8
MAC_BYTES_MAX = 16
#: The key's name in systemd's credentials directory (LoadCredential=torquecomp-secoc-key:...).
CREDENTIAL_NAME = "torquecomp-secoc-key"

_BLOCK = 16
_MASK128 = (1 << 128) - 1
_RB = 0x87  # RFC 4493 section 2.3: the constant of the subkey doubling in GF(2^128)
_HEX_DIGITS = frozenset(b"0123456789abcdefABCDEF")


def _double(x: int) -> int:
    """x·2 in GF(2^128) as RFC 4493 generates its subkeys (shift left, XOR Rb on carry)."""
    x <<= 1
    return (x ^ _RB) & _MASK128 if x >> 128 else x


class Cmac:
    """AES-128-CMAC (RFC 4493) under one 16-byte key.

    The ECB encryptor is made once and reused (ECB keeps no state between blocks); the subkeys
    K1 = L·2 and K2 = L·4, L = AES(K, 0^128), are computed here once.
    """

    __slots__ = ("_encrypt", "_k1", "_k2")

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"an AES-128 key is {KEY_BYTES} bytes, not {len(key)}")
        self._encrypt: Callable[[bytes], bytes] = (
            Cipher(algorithms.AES128(key), modes.ECB()).encryptor().update
        )
        subkey = int.from_bytes(self._encrypt(bytes(_BLOCK)), "big")
        self._k1 = _double(subkey)
        self._k2 = _double(self._k1)

    def mac(self, message: bytes | bytearray) -> bytes:
        """The full 16-byte CMAC of `message` (any length)."""
        return self.tagger(len(message))(int.from_bytes(message, "big"))

    def tagger(self, length: int) -> Callable[[int], bytes]:
        """A function of a `length`-byte message, given as its big-endian integer, to its 16-byte CMAC.

        The block boundaries, the padding and the last block's subkey depend only on the length and
        are fixed here: the function does n - 1 chained blocks, then the last one XOR K1 (complete)
        or padded with 10...0 and XOR K2 (incomplete or empty), one encryption each.
        """
        if length < 0:
            raise ValueError("a message length is not negative")
        blocks = max(1, -(-length // _BLOCK))
        last = length - _BLOCK * (blocks - 1)  # bytes in the last block, 0..16
        shifts = tuple(8 * (length - _BLOCK * (i + 1)) for i in range(blocks - 1))
        last_mask = (1 << (8 * last)) - 1
        pad_shift = 8 * (_BLOCK - last)
        last_const = self._k1 if last == _BLOCK else (1 << (pad_shift - 1)) ^ self._k2
        encrypt = self._encrypt
        from_bytes = int.from_bytes
        mask = _MASK128

        def tag(m: int) -> bytes:
            x = 0
            for shift in shifts:
                x = from_bytes(encrypt(((x ^ (m >> shift)) & mask).to_bytes(16, "big")), "big")
            y = ((m & last_mask) << pad_shift) ^ last_const
            return encrypt((x ^ y).to_bytes(16, "big"))

        return tag


def mac_input(data_id: int, authentic: bytes | bytearray, freshness: int) -> bytes:
    """The data the MAC covers: DataID (2 bytes BE) || authentic part || freshness (8 bytes BE).

    The reference definition; `Verifier` and `Signer` compute the same without building it.
    """
    return data_id.to_bytes(2, "big") + bytes(authentic) + freshness.to_bytes(FRESHNESS_BYTES, "big")


def default_data_id(frame_id: int) -> int:
    """The data ID of a message unless its configuration gives one: its arbitration ID & 0xFFFF."""
    return frame_id & DATA_ID_MAX


@dataclass(frozen=True, slots=True)
class AuthLayout:
    """Where a secured frame keeps its parts, in bytes.

    Bytes [0, authentic_bytes) are authenticated as they are; the freshness value follows at
    `freshness_offset` (= authentic_bytes, `freshness_bytes` = 8, big-endian), then the MAC at
    `mac_offset` (= freshness_offset + 8, `mac_bytes` 8..16, the CMAC's leading bytes), which
    ends the frame: no byte of a secured frame is outside the three parts.
    """

    authentic_bytes: int
    freshness_offset: int
    freshness_bytes: int
    mac_offset: int
    mac_bytes: int

    def __post_init__(self) -> None:
        if self.authentic_bytes < 1:
            raise ValueError("the authentic part must hold at least one byte")
        if self.freshness_bytes != FRESHNESS_BYTES:
            raise ValueError(
                f"the freshness value must be {FRESHNESS_BYTES} bytes, not {self.freshness_bytes}"
            )
        if not MAC_BYTES_MIN <= self.mac_bytes <= MAC_BYTES_MAX:
            raise ValueError(
                f"the MAC must be {MAC_BYTES_MIN} to {MAC_BYTES_MAX} bytes, not {self.mac_bytes}"
            )
        if self.freshness_offset != self.authentic_bytes:
            raise ValueError("the freshness value must follow the authentic part directly")
        if self.mac_offset != self.freshness_offset + self.freshness_bytes:
            raise ValueError("the MAC must follow the freshness value directly")

    @property
    def frame_bytes(self) -> int:
        """The secured frame's length, bytes."""
        return self.mac_offset + self.mac_bytes

    def keep_mask(self) -> bytes:
        """0xFF over the authentic part, 0 over freshness and MAC: the part a checksum covers.

        AND it with the checksum's own mask (0 over the checksum field).
        """
        return b"\xff" * self.authentic_bytes + bytes(self.freshness_bytes + self.mac_bytes)

    @classmethod
    def of(cls, message: Any, freshness_signal: str, mac_signal: str) -> AuthLayout:
        """The layout of a cantools message whose freshness and MAC are the two named signals.

        ValueError with a one-line reason unless both exist, are big-endian (Motorola), start on a
        byte boundary and fill whole bytes, follow each other in that order to the frame's end,
        and every other signal lies in the bytes before them (the authentic part).
        """
        name = message.name
        by_name = {s.name: s for s in message.signals}
        fields = []
        for signal_name in (freshness_signal, mac_signal):
            signal = by_name.get(signal_name)
            if signal is None:
                raise ValueError(f"{name}: no signal {signal_name}")
            if signal.byte_order != "big_endian":
                raise ValueError(f"{name}.{signal_name}: must be big-endian (Motorola, @0), is little-endian")
            if signal.start % 8 != 7 or signal.length % 8:
                raise ValueError(
                    f"{name}.{signal_name}: must start on a byte boundary and fill whole bytes "
                    f"(start bit {signal.start}, {signal.length} bits)"
                )
            fields.append((signal.start // 8, signal.length // 8))
        (fresh_at, fresh_n), (mac_at, mac_n) = fields
        if fresh_n != FRESHNESS_BYTES:
            raise ValueError(
                f"{name}.{freshness_signal}: must be 64 bits (the full freshness value), is {8 * fresh_n}"
            )
        if not MAC_BYTES_MIN <= mac_n <= MAC_BYTES_MAX:
            raise ValueError(f"{name}.{mac_signal}: must be 64 to 128 bits, is {8 * mac_n}")
        if mac_at != fresh_at + fresh_n:
            raise ValueError(
                f"{name}.{mac_signal}: must start right after {freshness_signal} (byte {fresh_at + fresh_n})"
            )
        if mac_at + mac_n != message.length:
            raise ValueError(f"{name}.{mac_signal}: must end the {message.length}-byte frame")
        if fresh_at < 1:
            raise ValueError(f"{name}.{freshness_signal}: leaves no authentic part before it")
        for signal in message.signals:
            if signal.name in (freshness_signal, mac_signal):
                continue
            if max(_signal_bytes(signal)) >= fresh_at:
                raise ValueError(
                    f"{name}.{signal.name}: overlaps {freshness_signal}/{mac_signal}: "
                    f"every other signal must lie in bytes 0-{fresh_at - 1}"
                )
        return cls(fresh_at, fresh_at, fresh_n, mac_at, mac_n)


def _signal_bytes(signal: Any) -> set[int]:
    """The byte indices a cantools signal's bits occupy."""
    if signal.byte_order == "little_endian":
        return {bit // 8 for bit in range(signal.start, signal.start + signal.length)}
    out = set()
    position = signal.start  # Motorola: the most significant bit, then down each byte, on to the next
    for _ in range(signal.length):
        out.add(position // 8)
        position = position + 15 if position % 8 == 0 else position - 1
    return out


class _Authenticator:
    """What `Verifier` and `Signer` share: the key's CMAC for this layout's message length."""

    __slots__ = ("_length", "_mac_bits", "_mac_bytes", "_prefix", "_tag", "layout")

    def __init__(self, key: bytes, data_id: int, layout: AuthLayout) -> None:
        if not 0 <= data_id <= DATA_ID_MAX:
            raise ValueError(f"a data ID is 0 to {DATA_ID_MAX}, not {data_id}")
        self.layout = layout
        body = layout.authentic_bytes + layout.freshness_bytes
        self._tag = Cmac(key).tagger(2 + body)
        self._prefix = data_id << (8 * body)
        self._length = layout.frame_bytes
        self._mac_bytes = layout.mac_bytes
        self._mac_bits = 8 * layout.mac_bytes


class Verifier(_Authenticator):
    """Checks secured frames of one data ID: the MAC, then the freshness.

    Attributes:
        freshness: the greatest freshness value accepted (0 before any: a frame needs at least 1).
        failures_mac: frames refused for their MAC (or for a length that cannot carry one).
        failures_stale: frames with a good MAC refused for a freshness not above `freshness`.
    """

    __slots__ = ("failures_mac", "failures_stale", "freshness")

    def __init__(self, key: bytes, data_id: int, layout: AuthLayout) -> None:
        super().__init__(key, data_id, layout)
        self.freshness = 0
        self.failures_mac = 0
        self.failures_stale = 0

    def verify(self, data: bytes | bytearray) -> int:
        """ACCEPTED (0: the high-water mark moves to the frame's freshness), MAC_FAILED or STALE.

        The MAC is compared in constant time (`hmac.compare_digest`) before the freshness is
        read, so a forged frame never moves the high-water mark.
        """
        if len(data) != self._length:
            self.failures_mac += 1
            return MAC_FAILED
        body = int.from_bytes(data, "big") >> self._mac_bits
        if not hmac.compare_digest(
            self._tag(self._prefix | body)[: self._mac_bytes], data[-self._mac_bytes :]
        ):
            self.failures_mac += 1
            return MAC_FAILED
        freshness = body & FRESHNESS_MAX
        if freshness <= self.freshness:
            self.failures_stale += 1
            return STALE
        self.freshness = freshness
        return ACCEPTED

    def restore_freshness(self, value: int) -> None:
        """Raise the high-water mark to `value` (a saved one); a lower value leaves it where it is.

        Restoring can only narrow what is accepted, never reopen a window for replays.
        """
        if not 0 <= value <= FRESHNESS_MAX:
            raise ValueError(f"a freshness value is 0 to 2**64 - 1, not {value}")
        if value > self.freshness:
            self.freshness = value


class Signer(_Authenticator):
    """Secures frames of one data ID: freshness `freshness_start`, +1, ... and the MAC.

    Attributes:
        freshness: the last freshness value used (`freshness_start` - 1 before the first frame).
    """

    __slots__ = ("_fresh_at", "_fresh_end", "_tail_bits", "freshness")

    def __init__(self, key: bytes, data_id: int, layout: AuthLayout, freshness_start: int) -> None:
        super().__init__(key, data_id, layout)
        if not 1 <= freshness_start <= FRESHNESS_MAX:
            raise ValueError(f"freshness_start must be 1 to 2**64 - 1, not {freshness_start}")
        self.freshness = freshness_start - 1
        self._fresh_at = layout.freshness_offset
        self._fresh_end = layout.mac_offset
        self._tail_bits = 8 * (layout.freshness_bytes + layout.mac_bytes)

    def sign(self, buf: bytearray) -> None:
        """Write the next freshness value and the MAC over `buf`'s authentic part into `buf`.

        ValueError for a buffer of another length; OverflowError once the freshness would pass
        2**64 - 1 (a sender never wraps: every later frame would be stale). `buf` is unchanged then.
        """
        if len(buf) != self._length:
            raise ValueError(f"a secured frame is {self._length} bytes, not {len(buf)}")
        freshness = self.freshness + 1
        if freshness > FRESHNESS_MAX:
            raise OverflowError("the freshness value is exhausted (2**64 - 1 used)")
        authentic = int.from_bytes(buf, "big") >> self._tail_bits
        body = (authentic << 64) | freshness
        buf[self._fresh_at : self._fresh_end] = freshness.to_bytes(8, "big")
        buf[self._fresh_end :] = self._tag(self._prefix | body)[: self._mac_bytes]
        self.freshness = freshness


class KeyFileError(ValueError):
    """A key file that cannot be used; the message is one line naming the file."""


def default_key_path(environ: Mapping[str, str] | None = None) -> Path | None:
    """$CREDENTIALS_DIRECTORY/torquecomp-secoc-key when that variable is set (systemd's
    LoadCredential=), else None. `environ` defaults to `os.environ`."""
    directory = (os.environ if environ is None else environ).get("CREDENTIALS_DIRECTORY")
    return Path(directory) / CREDENTIAL_NAME if directory else None


#: POSIX access ACL as Linux stores it in this extended attribute: a little-endian u32 version (2),
#: then one (u16 tag, u16 permissions, u32 id) entry per line of the ACL (include/uapi/linux/
#: posix_acl_xattr.h; tags and permission bits from include/uapi/linux/posix_acl.h).
_ACL_XATTR = "system.posix_acl_access"
_ACL_VERSION = 2
_ACL_USER_OBJ, _ACL_USER, _ACL_GROUP_OBJ, _ACL_GROUP, _ACL_MASK, _ACL_OTHER = 1, 2, 4, 8, 16, 32


def _read_acl(fd: int) -> bytes | None:
    """The raw access ACL of the open file `fd`, None when it has none or the file system has no ACLs."""
    try:
        return os.getxattr(fd, _ACL_XATTR)
    except OSError as exc:
        if exc.errno in (errno.ENODATA, errno.ENOTSUP, errno.EOPNOTSUPP):
            return None
        raise


def _acl_grants_others(raw: bytes, uid: int) -> str | None:
    """Who besides the file's owner and `uid` the access ACL `raw` gives any permission to (one
    phrase, e.g. "user 1001, the owning group"), None for no one; "an unreadable ACL" when `raw` is
    not a Linux access ACL. A group-class entry's permissions count as masked by the ACL's mask."""
    if len(raw) < 4 or (len(raw) - 4) % 8 or int.from_bytes(raw[:4], "little") != _ACL_VERSION:
        return "an unreadable ACL"
    entries = [
        (
            int.from_bytes(raw[i : i + 2], "little"),
            raw[i + 2] & 7,
            int.from_bytes(raw[i + 4 : i + 8], "little"),
        )
        for i in range(4, len(raw), 8)
    ]
    masks = [perm for tag, perm, _ in entries if tag == _ACL_MASK]
    mask = masks[0] if masks else 7
    others = []
    for tag, perm, ident in entries:
        if tag == _ACL_USER and ident != uid and perm & mask:
            others.append(f"user {ident}")
        elif tag == _ACL_GROUP_OBJ and perm & mask:
            others.append("the owning group")
        elif tag == _ACL_GROUP and perm & mask:
            others.append(f"group {ident}")
        elif tag == _ACL_OTHER and perm:
            others.append("others")
        elif tag not in (_ACL_USER_OBJ, _ACL_USER, _ACL_GROUP_OBJ, _ACL_GROUP, _ACL_MASK, _ACL_OTHER):
            return "an unreadable ACL"
    return ", ".join(others) or None


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The 16-byte key in `path`: 32 hex digits (optionally one trailing newline) or 16 raw bytes.

    KeyFileError unless the file is a regular file that no one but its owner and this process can
    access, and holds exactly that. Access: no "other" permission bit, and either no group bit
    (mode & 0o077 == 0) or group bits that are the mask of a POSIX ACL whose entries give nothing to
    anyone but the owner and this process's effective uid. The second form is what systemd's
    `LoadCredential=` writes where its credentials file system takes ACLs (mode 0400 owned by root,
    an ACL entry reading for the service's user, shown as mode 0440; docs/security.md). Symbolic
    links are followed: the checks apply to the file opened (`fstat` and the ACL of the descriptor
    read, so nothing can be swapped in between), and a link has no permission bits of its own. The
    file is opened non-blocking so that a FIFO named by mistake is refused instead of waiting for a
    writer.
    """
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise KeyFileError(f"{name}: cannot open the key file: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f"{name}: the key file is not a regular file")
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o077:
            acl = None if mode & 0o007 else _read_acl(fd)
            if acl is None:
                raise KeyFileError(
                    f"{name}: the key file is readable by group or others (mode {mode:04o}): chmod 600 {name}"
                )
            uid = os.geteuid()
            others = _acl_grants_others(acl, uid)
            if others is not None:
                raise KeyFileError(
                    f"{name}: the key file's ACL (mode {mode:04o}) gives {others} access besides its "
                    f"owner and this process (uid {uid}): setfacl -b {name} && chmod 600 {name}"
                )
        content = b""
        while len(content) <= 2 * KEY_BYTES + 1:
            chunk = os.read(fd, 64)
            if not chunk:
                break
            content += chunk
    except OSError as exc:
        raise KeyFileError(f"{name}: cannot read the key file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(content) == KEY_BYTES:
        return content
    digits = content[:-1] if content.endswith(b"\n") else content
    if len(digits) == 2 * KEY_BYTES and _HEX_DIGITS.issuperset(digits):
        return bytes.fromhex(digits.decode("ascii"))
    if len(digits) == 2 * KEY_BYTES:
        found = f"{len(content)} bytes, not all hex digits"
    else:
        found = f"{len(content)} bytes" if len(content) <= 2 * KEY_BYTES + 1 else "more than 33 bytes"
    raise KeyFileError(
        f"{name}: the key file must hold 32 hex digits (optionally a newline) or 16 raw bytes, "
        f"it holds {found}"
    )
