"""Reading CAN logs: candump ``-L`` natively and tolerantly, every other format through python-can.

`read_frames(path, stats)` yields ``(t_s, key, data)`` per data frame, where `key`
is `codec.key_of(arbitration_id, is_extended)`. Candump logs (``.log``,
``.log.gz``) are parsed here, so that a malformed line is counted in
`stats.malformed` and skipped rather than ending the read. Other formats (``.asc``,
``.blf``, ``.trc``, ``.csv``, ``.db``, ``.mf4`` and their ``.gz`` where python-can
supports it) go through `can.LogReader`; an error inside such a file ends the read
with `stats.error` set (those readers cannot resume), and the frames before it count.
Remote and error frames are counted in `stats.skipped` and not yielded.
"""

from __future__ import annotations

import gzip
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from .codec import EXTENDED_FLAG
from .errors import LogFormatError

#: Suffixes python-can's LogReader understands (besides candump .log, read here).
PYTHON_CAN_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".db", ".mf4")
_CAN_ERR_FLAG = 0x2000_0000


@dataclass(slots=True)
class LogStats:
    """What reading a log met: data frames yielded, malformed lines, skipped frames, a fatal error."""

    frames: int = 0
    malformed: int = 0
    skipped: int = 0
    error: str = ""
    first_malformed_line: int = 0
    #: Size of the file, and the bytes of it read so far (text logs only): for progress bars.
    size_bytes: int = 0
    read_bytes: int = 0


def _suffixes(path: Path) -> tuple[str, bool]:
    suffixes = [s.lower() for s in path.suffixes]
    compressed = bool(suffixes) and suffixes[-1] == ".gz"
    if compressed:
        suffixes = suffixes[:-1]
    return (suffixes[-1] if suffixes else ""), compressed


def read_frames(path: str | Path, stats: LogStats) -> Iterator[tuple[float, int, bytes]]:
    """Yield ``(t_s, key, data)`` for every data frame of the log at `path`.

    Raises `LogFormatError` at once for a missing file or an unknown suffix.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    suffix, compressed = _suffixes(path)
    stats.size_bytes = 0 if compressed else path.stat().st_size
    if suffix == ".log":
        with (
            gzip.open(path, "rt", encoding="ascii", errors="replace")
            if compressed
            else path.open("r", encoding="ascii", errors="replace")
        ) as lines:
            yield from _read_candump(lines, stats)
        return
    if suffix not in PYTHON_CAN_SUFFIXES:
        raise LogFormatError(
            f"{path}: unknown log format {suffix or '(no suffix)'!r}; expected .log (candump -L) or one of "
            f"{', '.join(PYTHON_CAN_SUFFIXES)} (optionally .gz)"
        )
    yield from _read_python_can(path, stats)


def _read_candump(lines: IO[str], stats: LogStats) -> Iterator[tuple[float, int, bytes]]:
    for number, line in enumerate(lines, 1):
        stats.read_bytes += len(line)
        line = line.strip()
        if not line:
            continue
        frame = _parse_candump_line(line)
        if frame is None:
            stats.malformed += 1
            if not stats.first_malformed_line:
                stats.first_malformed_line = number
            continue
        if frame is _SKIP:
            stats.skipped += 1
            continue
        stats.frames += 1
        yield frame


_SKIP = (0.0, -1, b"")


def _parse_candump_line(line: str) -> tuple[float, int, bytes] | None:
    """One candump -L line, ``(ts) channel ID#DATA [R|T]``; None when malformed, `_SKIP` for remote/error."""
    if line[0] != "(":
        return None
    close = line.find(")")
    if close < 0:
        return None
    try:
        t_s = float(line[1:close])
    except ValueError:
        return None
    parts = line[close + 1 :].split()
    # python-can's writer appends a direction flag (R received, T transmitted).
    if len(parts) != 2 and not (len(parts) == 3 and parts[2] in ("R", "T")):
        return None
    ident, sep, payload = parts[1].partition("#")
    if not sep or not ident or len(ident) not in (3, 8):
        return None
    try:
        arbitration_id = int(ident, 16)
    except ValueError:
        return None
    extended = len(ident) == 8
    if extended and arbitration_id & _CAN_ERR_FLAG:
        return _SKIP
    if payload[:1] in ("R", "r"):
        return _SKIP
    limit = 8
    if payload[:1] == "#":  # CAN FD: ##<flags><data>
        payload = payload[2:]
        limit = 64
    if len(payload) % 2:
        return None
    try:
        data = bytes.fromhex(payload)
    except ValueError:
        return None
    if len(data) > limit or t_s != t_s:
        return None
    key = (arbitration_id & 0x1FFF_FFFF) | EXTENDED_FLAG if extended else arbitration_id
    if not extended and arbitration_id > 0x7FF:
        return None
    return t_s, key, data


def _read_python_can(path: Path, stats: LogStats) -> Iterator[tuple[float, int, bytes]]:
    import can

    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # python-can raises ValueError, OSError, struct.error, ... for bad files
        raise LogFormatError(f"{path}: cannot open as a log ({exc})") from None
    try:
        with reader:
            for msg in reader:
                if msg.is_error_frame or msg.is_remote_frame:
                    stats.skipped += 1
                    continue
                stats.frames += 1
                key = msg.arbitration_id | EXTENDED_FLAG if msg.is_extended_id else msg.arbitration_id
                yield float(msg.timestamp), key, bytes(msg.data)
    except Exception as exc:  # a corrupt record ends a binary log; keep what came before
        stats.error = f"{path}: read stopped after {stats.frames} frames: {type(exc).__name__}: {exc}"
