"""The candump ``-L`` line format, ``(ts) channel ID#DATA [R|T]``: one line, or a block at once.

`parse_line` is the definition: it returns ``(t_s, key, data)``, None for a malformed line, or
`SKIP` for a remote or error frame. `parse_block` reads a block of whole lines with numpy: every
line of the plain shape (a timestamp of digits and one dot, a channel, a 3- or 8-digit hex ID, an
even number of hex digits up to 8 bytes, python-can's R or T flag or none, single spaces, no other
whitespace) is parsed column-wise, and every other line, valid or not, goes through `parse_line`,
so the two agree line for line (tested on generated logs). This is about twice as fast as line by
line; what is left is mostly making each frame's Python objects (a float, an int, a bytes, a tuple).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .layout import EXTENDED_FLAG

_CAN_ERR_FLAG = 0x2000_0000  # SocketCAN's error-frame bit of a 29-bit ID
_EXT_ID_MASK = 0x1FFF_FFFF
_MAX_STD_ID = 0x7FF
_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")
#: What a timestamp may be written with (`float` also takes underscores, spaces, "inf" and "nan").
_TS_CHARS = frozenset("0123456789.+-eE")
#: The largest timestamp, s, a log may carry (the year 2286): a double's spacing is 2 µs there,
#: and beyond about 1e14 s a replay's 10 ms grid stops advancing (`loop.replay_frames` hangs).
MAX_TIMESTAMP_S = 1e10
#: ``(t_s, key, data)``: receive time (s, the log's clock), `codec.key_of` of the ID, payload.
Frame = tuple[float, int, bytes]
#: What `parse_line` returns for a remote or error frame (counted as skipped, not yielded).
SKIP: Frame = (0.0, -1, b"")


def parse_line(line: str) -> Frame | None:
    """One stripped, non-empty candump -L line; None when malformed (a timestamp beyond
    `MAX_TIMESTAMP_S` too), `SKIP` for remote/error."""
    if line[0] != "(":
        return None
    close = line.find(")")
    if close < 0:
        return None
    stamp = line[1:close]
    if not _TS_CHARS.issuperset(stamp):
        return None
    try:
        t_s = float(stamp)
    except ValueError:
        return None
    if not abs(t_s) <= MAX_TIMESTAMP_S:
        return None
    parts = line[close + 1 :].split()
    # python-can's writer appends a direction flag (R received, T transmitted).
    if len(parts) != 2 and not (len(parts) == 3 and parts[2] in ("R", "T")):
        return None
    ident, sep, payload = parts[1].partition("#")
    if not sep or len(ident) not in (3, 8) or not _HEX_DIGITS.issuperset(ident):
        return None
    arbitration_id = int(ident, 16)
    extended = len(ident) == 8
    if extended and arbitration_id & _CAN_ERR_FLAG:
        return SKIP
    if payload[:1] in ("R", "r"):
        return SKIP
    limit = 8
    if payload[:1] == "#":  # CAN FD: ##<flags><data>, the flags one hex digit
        if payload[1:2] not in _HEX_DIGITS:
            return None
        payload = payload[2:]
        limit = 64
    if len(payload) % 2:
        return None
    try:
        data = bytes.fromhex(payload)
    except ValueError:
        return None
    if len(data) > limit:
        return None
    key = (arbitration_id & _EXT_ID_MASK) | EXTENDED_FLAG if extended else arbitration_id
    if not extended and arbitration_id > _MAX_STD_ID:
        return None
    return t_s, key, data


class LineCounts(Protocol):
    """Where `parse_block` books the lines it read, the malformed ones (and the first one's number),
    the skipped frames and those of another channel (`logs.LogStats` is one)."""

    lines: int
    malformed: int
    first_malformed_line: int
    skipped: int
    other_channel: int


@dataclass(frozen=True, slots=True)
class ChannelFilter:
    """Which channel of a multi-bus log each frame is read from: `by_key` (frame key -> channel)
    for the messages that name their bus, `default` for every other frame ("": any channel)."""

    default: str = ""
    by_key: Mapping[int, str] = field(default_factory=dict)

    def wants(self, key: int, channel: str) -> bool:
        """Whether a frame of `key` logged on `channel` is read."""
        required = self.by_key.get(key, self.default)
        return not required or channel == required


def channel_of(line: str) -> str:
    """The channel field of a stripped candump -L line that `parse_line` accepted."""
    return line[line.find(")") + 1 :].split(None, 1)[0]


# byte -> hex digit value, 255 for a byte that is not one
_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
_IS_TS = np.zeros(256, dtype=bool)  # digits and the dot
_IS_TS[list(b"0123456789.")] = True
_NL, _SPACE, _OPEN, _CLOSE, _HASH, _DOT = (ord(c) for c in "\n ()#.")
_DIRECTION = np.zeros(256, dtype=bool)  # python-can's direction flags
_DIRECTION[list(b"RT")] = True

_Ints = npt.NDArray[np.int64]
_Bytes = npt.NDArray[np.uint8]


def _positions(a: _Bytes, mask: npt.NDArray[np.bool_], ends: _Ints) -> tuple[_Ints, _Ints, _Ints]:
    """Where `mask` holds in `a`: the byte positions, how many fall in each line, and for each line
    the index into those positions of its first one."""
    positions = np.flatnonzero(mask).astype(np.int64)
    line = np.searchsorted(ends, positions)
    count = np.bincount(line, minlength=len(ends)).astype(np.int64)
    first = np.searchsorted(line, np.arange(len(ends)))
    return positions, count, first


def _nth(positions: _Ints, count: _Ints, first: _Ints, k: int) -> _Ints:
    """Per line, the position of its k-th (0-based) occurrence, -1 where it has fewer."""
    out = np.full(len(count), -1, dtype=np.int64)
    has = count > k
    out[has] = positions[first[has] + k]
    return out


def _gather(a: _Bytes, starts: _Ints, width: int) -> _Bytes:
    """Rows of `width` bytes of `a` starting at `starts`."""
    rows: _Bytes = a[starts[:, None] + np.arange(width)]
    return rows


def parse_block(block: bytes, counts: LineCounts, channels: ChannelFilter | None = None) -> list[Frame]:
    """The frames of `block`, whole lines (a missing last line end is supplied), in order.

    Lines end as a text file's do: LF, CRLF or a lone CR. They are numbered on from
    `counts.lines`; the block's lines, malformed lines and skipped frames are added to `counts`.
    With `channels`, a frame the filter does not want is left out and counted in
    `counts.other_channel` (those blocks are parsed line by line: a multi-bus log reads slower).
    """
    first_line = counts.lines + 1
    block = block.replace(b"\r\n", b"\n")
    if block and block[-1:] not in (b"\n", b"\r"):
        block += b"\n"
    if b"\r" in block or channels is not None:  # a lone CR ends a line too: per line, as text
        return _parse_text(block, first_line, counts, channels)
    a = np.frombuffer(block, dtype=np.uint8)
    ends = np.flatnonzero(a == _NL).astype(np.int64)
    n = len(ends)
    counts.lines += n
    if n == 0:
        return []
    starts = np.concatenate(([0], ends[:-1] + 1)).astype(np.int64)
    close_at = _positions(a, a == _CLOSE, ends)
    hash_at = _positions(a, a == _HASH, ends)
    white_at = _positions(a, (a <= _SPACE) & (a != _NL), ends)  # whitespace and control bytes, CR too
    close, hash_ = _nth(*close_at, 0), _nth(*hash_at, 0)
    space1, space2, space3 = (_nth(*white_at, k) for k in range(3))
    n_white = white_at[1]
    flagged = (n_white == 3) & (space3 == ends - 2) & _DIRECTION[a[ends - 1]]
    flagged &= a[np.maximum(space3, 0)] == _SPACE
    data_end = np.where(flagged, space3, ends)
    fast = (ends > starts) & (a[np.minimum(starts, len(a) - 1)] == _OPEN)
    fast &= (close_at[1] == 1) & (hash_at[1] == 1) & ((n_white == 2) | flagged)
    fast &= (close > starts + 1) & (space1 == close + 1) & (space2 > space1 + 1) & (hash_ > space2)
    fast &= (a[np.maximum(space1, 0)] == _SPACE) & (a[np.maximum(space2, 0)] == _SPACE)
    fast &= hash_ < data_end
    id_len = hash_ - space2 - 1
    data_len = data_end - hash_ - 1
    fast &= ((id_len == 3) | (id_len == 8)) & (data_len % 2 == 0) & (data_len <= 16)
    t_s = np.zeros(n)
    key = np.zeros(n, dtype=np.int64)
    data = np.empty(n, dtype=object)
    ts_len = close - starts - 1
    for width in np.unique(ts_len[fast]).tolist():
        rows = np.flatnonzero(fast & (ts_len == width))
        chars = _gather(a, starts[rows] + 1, width)
        dots = (chars == _DOT).sum(axis=1)
        ok = _IS_TS[chars].all(axis=1) & (dots <= 1) & (dots < width)
        fast[rows[~ok]] = False
        t_s[rows[ok]] = _timestamps(chars[ok])
    fast &= t_s <= MAX_TIMESTAMP_S  # a later one is malformed: `parse_line` counts it
    for width in (3, 8):
        rows = np.flatnonzero(fast & (id_len == width))
        nibbles = _HEX[_gather(a, space2[rows] + 1, width)].astype(np.int64)
        ok = (nibbles != 255).all(axis=1)
        value = (nibbles << (4 * np.arange(width - 1, -1, -1))).sum(axis=1)
        if width == 3:
            ok &= value <= _MAX_STD_ID
        else:
            ok &= (value & _CAN_ERR_FLAG) == 0
            value = (value & _EXT_ID_MASK) | EXTENDED_FLAG
        fast[rows[~ok]] = False
        key[rows[ok]] = value[ok]
    for width in np.unique(data_len[fast]).tolist():
        rows = np.flatnonzero(fast & (data_len == width))
        hex_digits = _HEX[_gather(a, hash_[rows] + 1, width)]
        ok = (hex_digits != 255).all(axis=1)
        fast[rows[~ok]] = False
        packed = (hex_digits[ok, 0::2] << 4 | hex_digits[ok, 1::2]).tobytes()
        size = width // 2
        # a void dtype's items are the bytes themselves (an "S" dtype would drop trailing zeros)
        data[rows[ok]] = np.frombuffer(packed, dtype=f"V{size}").tolist() if size else [b""] * int(ok.sum())
    times, keys, payloads = t_s.tolist(), key.tolist(), data.tolist()
    frames: list[Frame] = []
    done = 0
    for row in np.flatnonzero(~fast).tolist():
        frames += zip(times[done:row], keys[done:row], payloads[done:row], strict=True)
        done = row + 1
        _take(block[starts[row] : ends[row]].decode("ascii", "replace"), first_line + row, counts, frames)
    frames += zip(times[done:], keys[done:], payloads[done:], strict=True)
    return frames


def _timestamps(chars: _Bytes) -> npt.NDArray[np.float64]:
    """Rows of decimal digits with at most one dot, as `float` reads them (correctly rounded)."""
    width = chars.shape[1]
    digits = chars != _DOT
    scale = width - 1 - np.argmax(chars == _DOT, axis=1)  # digits after the dot
    scale[digits.all(axis=1)] = 0
    if width <= 18:  # at most 18 digits: fits int64; exactness needs < 2**53, checked below
        value = np.zeros(len(chars), dtype=np.int64)
        for j in range(width):
            column = chars[:, j].astype(np.int64) - 48
            is_digit = digits[:, j]
            value = np.where(is_digit, value * 10 + column, value)
        if (value < 2**53).all():
            # an exact integer over an exact power of ten: IEEE division rounds once, as float() does
            exact: npt.NDArray[np.float64] = value.astype(np.float64) / 10.0 ** scale.astype(np.float64)
            return exact
    parsed: npt.NDArray[np.float64] = chars.copy().view(f"S{width}").ravel().astype(np.float64)
    return parsed


def _take(
    line: str, number: int, counts: LineCounts, frames: list[Frame], channels: ChannelFilter | None = None
) -> None:
    """One raw line, number `number`, through `parse_line`: its frame appended, or it counted."""
    line = line.strip()
    if not line:
        return
    frame = parse_line(line)
    if frame is None:
        counts.malformed += 1
        if not counts.first_malformed_line:
            counts.first_malformed_line = number
    elif frame is SKIP:
        counts.skipped += 1
    elif channels is not None and not channels.wants(frame[1], channel_of(line)):
        counts.other_channel += 1
    else:
        frames.append(frame)


def _parse_text(
    block: bytes, first_line: int, counts: LineCounts, channels: ChannelFilter | None = None
) -> list[Frame]:
    """A block line by line as a text file reads it (lone carriage returns end lines too)."""
    lines = block.decode("ascii", "replace").replace("\r", "\n").split("\n")[:-1]  # CRLF is LF by now
    counts.lines += len(lines)
    frames: list[Frame] = []
    for number, line in enumerate(lines, first_line):
        _take(line, number, counts, frames, channels)
    return frames
