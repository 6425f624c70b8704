"""candump `-L` log lines, as can-utils writes them: ``(1700000000.012345) vcan0 100#0011223344556677``.

A CAN FD frame is ``ID##<flags><data>``: one hex digit of flags (`CANFD_BRS`, `CANFD_ESI`), then up
to 64 bytes. The reader takes what `firmware_py.candump.parse_line` takes (a 3- or 8-digit ID, up to
8 bytes classic and 64 FD, python-can's trailing R/T direction flag) and gives the same frames.
Timestamps are kept as integer microseconds so the 6-digit fraction is exact and a log is
deterministic; the run starts at a fixed epoch.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from typing import NamedTuple

#: Absolute time of the run's t = 0 in the logs, s since 1970 (fixed so logs are reproducible).
DEFAULT_EPOCH_S = 1_700_000_000
#: CAN FD flags of a frame, as candump writes them after ``##`` (Linux include/uapi/linux/can.h):
#: bit rate switch (the data phase at the data bit rate) and error state indicator.
CANFD_BRS = 0x1
CANFD_ESI = 0x2
#: The longest payloads, bytes: a classic frame and a CAN FD frame.
CLASSIC_MAX_BYTES = 8
FD_MAX_BYTES = 64

_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")
_MAX_STD_ID = 0x7FF
_CAN_ERR_FLAG = 0x2000_0000  # SocketCAN's error-frame bit of a 29-bit ID


def format_line(
    epoch_us: int, t_us: int, channel: str, can_id: int, data: bytes, extended: bool = False
) -> str:
    """One candump -L line (with its newline) for a frame at `t_us` µs after `epoch_us` µs."""
    us = epoch_us + t_us
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({us // 1_000_000}.{us % 1_000_000:06d}) {channel} {ident}#{data.hex().upper()}\n"


def format_fd_line(
    epoch_us: int,
    t_us: int,
    channel: str,
    can_id: int,
    data: bytes,
    flags: int = CANFD_BRS,
    extended: bool = False,
) -> str:
    """One candump -L line of a CAN FD frame, ``(ts) channel ID##<flags><data>``, with its newline."""
    us = epoch_us + t_us
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({us // 1_000_000}.{us % 1_000_000:06d}) {channel} {ident}##{flags:X}{data.hex().upper()}\n"


def line_formatter(epoch_us: int, channel: str) -> Callable[[int, int, bytes], str]:
    """A fast `format_line` for standard-ID frames on one channel: f(t_us, can_id, data) -> line."""
    heads: dict[int, str] = {}

    def fmt(t_us: int, can_id: int, data: bytes) -> str:
        sec, us = divmod(epoch_us + t_us, 1_000_000)
        head = heads.get(can_id)
        if head is None:
            head = heads[can_id] = f" {channel} {can_id:03X}#"
        return f"({sec}.{us:06d}){head}{data.hex().upper()}\n"

    return fmt


def log_formatter(
    epoch_us: int, channel: str, fd_ids: Collection[int] = (), fd_flags: int = CANFD_BRS
) -> Callable[[int, int, bytes], str]:
    """`line_formatter` that writes the standard IDs in `fd_ids` as CAN FD frames with `fd_flags`."""
    classic = line_formatter(epoch_us, channel)
    if not fd_ids:
        return classic
    heads = {can_id: f" {channel} {can_id:03X}##{fd_flags:X}" for can_id in fd_ids}

    def fmt(t_us: int, can_id: int, data: bytes) -> str:
        head = heads.get(can_id)
        if head is None:
            return classic(t_us, can_id, data)
        sec, us = divmod(epoch_us + t_us, 1_000_000)
        return f"({sec}.{us:06d}){head}{data.hex().upper()}\n"

    return fmt


class LogFrame(NamedTuple):
    """One data frame of a log: time (µs since 1970), channel, ID (without flags), payload, whether
    the ID is 29-bit, and the CAN FD flags (None for a classic frame)."""

    t_us: int
    channel: str
    can_id: int
    data: bytes
    extended: bool
    fd_flags: int | None


def parse_frame(line: str) -> LogFrame:
    """The data frame of one candump -L line, classic or CAN FD; ValueError if the line is malformed
    or holds a remote or error frame. Split as `firmware_py.candump.parse_line` splits a line, with
    the timestamp in candump's own form only (digits, a dot, six digits)."""
    line = line.strip()
    close = line.find(")")
    if not line.startswith("(") or close < 0:
        raise ValueError(f"not a candump -L line: {line!r}")
    sec, dot, frac = line[1:close].partition(".")
    if not (dot and sec.isdigit() and sec.isascii() and len(frac) == 6 and frac.isdigit() and frac.isascii()):
        raise ValueError(f"the timestamp must be digits, a dot and 6 digits: {line!r}")
    parts = line[close + 1 :].split()
    if not (len(parts) == 2 or (len(parts) == 3 and parts[2] in ("R", "T"))):
        raise ValueError(f"not a candump -L line: {line!r}")
    channel, frame = parts[:2]
    ident, sep, payload = frame.partition("#")
    if not sep or len(ident) not in (3, 8) or not _HEX_DIGITS.issuperset(ident):
        raise ValueError(f"the ID must be 3 or 8 hex digits before '#': {line!r}")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    if (extended and can_id & _CAN_ERR_FLAG) or payload[:1] in ("R", "r"):
        raise ValueError(f"not a data frame: {line!r}")
    if not extended and can_id > _MAX_STD_ID:
        raise ValueError(f"a 3-digit ID is 11 bits, at most 7FF: {line!r}")
    fd_flags = None
    limit = CLASSIC_MAX_BYTES
    if payload[:1] == "#":
        if payload[1:2] not in _HEX_DIGITS:
            raise ValueError(f"a CAN FD frame needs one hex digit of flags after '##': {line!r}")
        fd_flags = int(payload[1], 16)
        payload = payload[2:]
        limit = FD_MAX_BYTES
    if len(payload) % 2 or not _HEX_DIGITS.issuperset(payload):
        raise ValueError(f"the payload must be pairs of hex digits: {line!r}")
    data = bytes.fromhex(payload)
    if len(data) > limit:
        raise ValueError(f"more than {limit} bytes: {line!r}")
    t_us = int(sec) * 1_000_000 + int(frac)
    return LogFrame(t_us, channel, can_id & 0x1FFF_FFFF, data, extended, fd_flags)


def parse_line(line: str) -> tuple[int, str, int, bytes]:
    """(time µs since 1970, channel, id, payload) of one candump -L line, classic or CAN FD;
    ValueError if malformed (`parse_frame` tells FD frames and 29-bit IDs apart)."""
    frame = parse_frame(line)
    return frame.t_us, frame.channel, frame.can_id, frame.data
