"""Reading CAN logs: candump ``-L`` natively and tolerantly, every other format through python-can.

`read_frames(path, stats)` yields ``(t_s, key, data)`` per data frame, where `key`
is `codec.key_of(arbitration_id, is_extended)`; `read_frame_blocks` yields the same frames in
lists (a block of the file at a time), which is what a fast consumer iterates: every Python
generator between the parser and the loop costs a resumption per frame. Candump logs (``.log``,
``.log.gz``) are read in blocks of whole lines and parsed by `firmware_py.candump`, so
that a malformed line is counted in `stats.malformed` and skipped rather than ending
the read; a ``.gz`` that breaks off ends the read with `stats.error` set. Other formats (``.asc``,
``.blf``, ``.trc``, ``.csv``, ``.db``, ``.mf4`` and their ``.gz`` where python-can
supports it) go through python-can's readers (the text ones on a file opened here as ASCII,
any other byte read as U+FFFD); an error inside such a file ends the read with `stats.error`
set (those readers cannot resume), and the frames before it count. A candump log of which over
half the lines are malformed is refused after the read (`LogStats.check_not_mostly_malformed`).
Remote and error frames are counted in `stats.skipped` and not yielded; a frame whose timestamp
is not finite or beyond `candump.MAX_TIMESTAMP_S`, a line longer than `CHUNK_BYTES` and a line
python-can's TRC reader cannot parse count in `stats.malformed`.
"""

from __future__ import annotations

import gzip
import io
import itertools
import logging
import sys
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING

from .candump import MAX_TIMESTAMP_S, ChannelFilter, Frame, parse_block
from .codec import EXTENDED_FLAG
from .errors import LogFormatError

if TYPE_CHECKING:
    from can.io.generic import MessageReader

#: Suffixes python-can's LogReader understands (besides candump .log, read here).
PYTHON_CAN_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".db", ".mf4")


@dataclass(slots=True)
class LogStats:
    """What reading a log met: data frames yielded, malformed lines, skipped frames, a fatal error."""

    frames: int = 0
    #: Text lines read (candump logs only).
    lines: int = 0
    malformed: int = 0
    skipped: int = 0
    #: Frames left out because they were logged on another channel than the one read (`channels`).
    other_channel: int = 0
    error: str = ""
    first_malformed_line: int = 0
    #: Size of the file, and the bytes of it read so far (text logs only): for progress bars.
    size_bytes: int = 0
    read_bytes: int = 0

    def check_not_mostly_malformed(self, path: str | Path) -> None:
        """Raise `LogFormatError` when over half the text lines read were malformed: such a file
        is not a log of this format (a binary file, another format under a .log name), and
        replaying the few lines that happen to parse would report a result from noise."""
        if self.lines and 2 * self.malformed > self.lines:
            raise LogFormatError(
                f"{path}: {self.malformed} of its {self.lines} lines are malformed (first at line "
                f"{self.first_malformed_line}): not a candump -L log"
            )


def _suffixes(path: Path) -> tuple[str, bool]:
    suffixes = [s.lower() for s in path.suffixes]
    compressed = bool(suffixes) and suffixes[-1] == ".gz"
    if compressed:
        suffixes = suffixes[:-1]
    return (suffixes[-1] if suffixes else ""), compressed


#: What `--format` may name: a log's format without its suffix (the suffix's own spelling).
LOG_FORMATS = ("log", *(suffix[1:] for suffix in PYTHON_CAN_SUFFIXES))
#: The path that means standard input (a `--format` is then needed).
STDIN = "-"


def is_log_file(path: Path) -> bool:
    """Whether `path`'s suffix names a format replay reads (`LOG_FORMATS`, gzip or not)."""
    suffix, _ = _suffixes(path)
    return bool(suffix) and suffix[1:] in LOG_FORMATS


#: Formats python-can cannot read from a stream (a database file, a seekable MF4).
_FILE_ONLY_FORMATS = ("db", "mf4")


def read_frames(
    path: str | Path, stats: LogStats, fmt: str | None = None, channels: ChannelFilter | None = None
) -> Iterator[Frame]:
    """Every data frame ``(t_s, key, data)`` of the log at `path`, in order.

    Raises `LogFormatError` at once for a missing file or an unknown suffix.
    """
    return itertools.chain.from_iterable(read_frame_blocks(path, stats, fmt, channels))


def read_frame_blocks(
    path: str | Path, stats: LogStats, fmt: str | None = None, channels: ChannelFilter | None = None
) -> Iterator[list[Frame]]:
    """The frames of `read_frames` in consecutive lists (a block of the file each, never empty).

    `fmt` (one of `LOG_FORMATS`) overrides the format the suffix names; `path` `STDIN` reads
    standard input in format `fmt`, gzip-compressed or not (told by its first bytes). `channels`
    keeps, of a multi-bus log, the frames logged on the channel each is read from (the others are
    counted in `stats.other_channel`; python-can's readers give the channel as `str(msg.channel)`,
    "" when the format has none). Raises
    `LogFormatError` at once for a missing file, an unknown suffix or format, or standard input
    without a format.
    """
    if fmt is not None and fmt not in LOG_FORMATS:
        raise LogFormatError(f"unknown log format {fmt!r}; expected one of {', '.join(LOG_FORMATS)}")
    if str(path) == STDIN:
        if fmt is None:
            raise LogFormatError(f"standard input ({STDIN}) needs --format, one of {', '.join(LOG_FORMATS)}")
        if fmt in _FILE_ONLY_FORMATS:
            raise LogFormatError(f"a .{fmt} log cannot be read from standard input: name its file")
        return _read_stdin(fmt, stats, channels)
    path = Path(path)
    if not path.is_file():
        if path.is_dir():
            raise LogFormatError(f"{path}: a directory, not a log file")
        raise LogFormatError(f"{path}: {'not a regular file' if path.exists() else 'no such log file'}")
    suffix, compressed = _suffixes(path)
    if fmt is not None:
        suffix = f".{fmt}"
    if suffix != ".log" and suffix not in PYTHON_CAN_SUFFIXES:
        raise LogFormatError(
            f"{path}: unknown log format {suffix or '(no suffix)'!r}; expected .log (candump -L) or one of "
            f"{', '.join(PYTHON_CAN_SUFFIXES)} (optionally .gz), or name it with --format"
        )
    stats.size_bytes = 0 if compressed else path.stat().st_size
    if suffix == ".log":
        return _read_candump_file(path, compressed, stats, channels)
    return _read_python_can(path, suffix, compressed, stats, channels, by_class=fmt is not None)


def _read_stdin(fmt: str, stats: LogStats, channels: ChannelFilter | None) -> Iterator[list[Frame]]:
    """The frames of standard input, a log in format `fmt`; gzip when it starts with gzip's magic."""
    raw = sys.stdin.buffer
    stream: IO[bytes] | gzip.GzipFile = raw
    if isinstance(raw, io.BufferedReader) and raw.peek(2)[:2] == _GZIP_MAGIC:
        stream = gzip.GzipFile(fileobj=raw, mode="rb")
    name = Path(STDIN)
    if fmt == "log":
        read1 = getattr(stream, "read1", stream.read)
        yield from _read_candump(read1, stats, name, channels)
        return
    yield from _read_python_can(name, f".{fmt}", False, stats, channels, by_class=True, stream=stream)


_GZIP_MAGIC = b"\x1f\x8b"


def _read_candump_file(
    path: Path, compressed: bool, stats: LogStats, channels: ChannelFilter | None
) -> Iterator[list[Frame]]:
    try:
        stream = gzip.open(path, "rb") if compressed else path.open("rb")  # noqa: SIM115 (the with below)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open as a log ({exc.strerror or exc})") from None
    with stream:
        yield from _read_candump(stream.read1, stats, path, channels)


#: Bytes of a candump log parsed at a time (in whole lines).
CHUNK_BYTES = 1 << 20
#: What is kept of a line longer than a chunk (no candump line is): a malformed line's start.
_OVERLONG = b"~"


def _read_candump(
    read1: Callable[[int], bytes], stats: LogStats, path: Path, channels: ChannelFilter | None = None
) -> Iterator[list[Frame]]:
    """The frames of a candump log, parsed `CHUNK_BYTES` at a time in whole lines (a list each).

    A read that fails (a corrupt or truncated .gz) ends the log with `stats.error` set: the whole
    lines before it count, a line it cut is dropped.
    """
    broken: BaseException | None = None
    tail = b""
    while True:
        pieces: list[bytes] = [tail]
        size = 0  # new bytes
        while size < CHUNK_BYTES and broken is None:
            try:
                piece = read1(CHUNK_BYTES)
            except (OSError, EOFError, zlib.error) as exc:
                broken = exc
                break
            if not piece:
                break
            stats.read_bytes += len(piece)
            pieces.append(piece)
            size += len(piece)
        chunk = b"".join(pieces)
        at_end = size < CHUNK_BYTES
        # a line ends at LF, CRLF or a lone CR; a CR that is the chunk's last byte may be a CRLF's
        cut = max(chunk.rfind(b"\n"), chunk.rfind(b"\r", 0, len(chunk) - 1)) + 1
        if at_end and broken is None:
            cut = len(chunk)  # the last line, even without its line end
        if cut == 0 and not at_end:  # no line ends in this chunk: read on
            # past a chunk the line is malformed whatever follows: keep a mark (and a CR that may
            # start a CRLF), not its bytes
            tail = chunk if len(chunk) <= CHUNK_BYTES else _OVERLONG + chunk[-1:]
            continue
        block, tail = chunk[:cut], chunk[cut:]
        frames = parse_block(block, stats, channels)
        stats.frames += len(frames)
        if frames:
            yield frames
        if at_end:
            break
    if broken is not None:
        stats.error = f"{path}: read stopped after {stats.frames} frames: {type(broken).__name__}: {broken}"


#: Frames per list from python-can's readers.
PYTHON_CAN_BLOCK = 10_000


class _CountSkippedLines(logging.Filter):
    """Counts the lines python-can's TRC reader warns it could not parse (and drops) as malformed,
    instead of letting the warning reach stderr."""

    def __init__(self, stats: LogStats) -> None:
        super().__init__()
        self.stats = stats

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        self.stats.malformed += 1
        return False


def _open_python_can(
    path: Path,
    suffix: str,
    compressed: bool,
    by_class: bool = False,
    stream: IO[bytes] | gzip.GzipFile | None = None,
) -> MessageReader:
    """python-can's reader of `path` (or of `stream`, already open, when given). Text logs are
    opened here, as ASCII with any other byte read as U+FFFD: python-can would decode them in the
    locale's encoding, and one byte invalid in it ends the read, losing the frames decoded with
    it. `by_class`: the reader is the format's own class, not the one python-can's `LogReader`
    picks from the file name (the format was named by `--format`)."""
    import can

    text_readers = {".asc": can.ASCReader, ".trc": can.TRCReader, ".csv": can.CSVReader}
    binary_readers = {".blf": can.BLFReader, ".db": can.SqliteReader, ".mf4": can.MF4Reader}
    if suffix not in text_readers:
        binary: MessageReader
        if stream is not None:
            binary = binary_readers[suffix](stream)
        elif by_class and not compressed:
            binary = binary_readers[suffix](str(path))
        else:
            binary = can.LogReader(str(path))
        return binary
    if stream is not None:
        text: IO[str] = io.TextIOWrapper(stream, encoding="ascii", errors="replace")
    elif compressed:  # the reader closes it
        text = gzip.open(path, "rt", encoding="ascii", errors="replace")  # noqa: SIM115
    else:
        text = path.open(encoding="ascii", errors="replace")
    try:
        reader: MessageReader = text_readers[suffix](text)
    except BaseException:
        text.close()
        raise
    return reader


def _read_python_can(
    path: Path,
    suffix: str,
    compressed: bool,
    stats: LogStats,
    channels: ChannelFilter | None = None,
    by_class: bool = False,
    stream: IO[bytes] | gzip.GzipFile | None = None,
) -> Iterator[list[Frame]]:
    try:
        reader = _open_python_can(path, suffix, compressed, by_class, stream)
    except Exception as exc:  # python-can raises ValueError, OSError, struct.error, ... for bad files
        raise LogFormatError(f"{path}: cannot open as a log ({exc})") from None
    block: list[Frame] = []
    trc_log = logging.getLogger("can.io.trc")
    counter = _CountSkippedLines(stats)
    trc_log.addFilter(counter)
    try:
        with reader:
            for msg in reader:
                if msg.is_error_frame or msg.is_remote_frame:
                    stats.skipped += 1
                    continue
                t_s = float(msg.timestamp)
                if not abs(t_s) <= MAX_TIMESTAMP_S:  # NaN, infinite, or no clock's
                    stats.malformed += 1
                    continue
                key = msg.arbitration_id | EXTENDED_FLAG if msg.is_extended_id else msg.arbitration_id
                if channels is not None and not channels.wants(
                    key, "" if msg.channel is None else str(msg.channel)
                ):
                    stats.other_channel += 1
                    continue
                stats.frames += 1
                block.append((t_s, key, bytes(msg.data)))
                if len(block) == PYTHON_CAN_BLOCK:
                    yield block
                    block = []
    except Exception as exc:  # a corrupt record ends a binary log; keep what came before
        stats.error = f"{path}: read stopped after {stats.frames} frames: {type(exc).__name__}: {exc}"
    finally:
        trc_log.removeFilter(counter)
    if block:
        yield block
