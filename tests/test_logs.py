"""Log reading: candump -L natively with malformed lines counted; other formats through python-can."""

from __future__ import annotations

import gzip

import can
import pytest

from firmware_py import logs
from firmware_py.errors import LogFormatError
from firmware_py.logs import LogStats, read_frame_blocks, read_frames

CANDUMP = """\
(1700000000.000000) vcan0 100#0102030405060708
(1700000000.010000) vcan0 1ABCDE00#0102
garbage line here
(1700000000.020000) vcan0 100#01020
(1700000000.030000) vcan0 XYZ#00
(1700000000.040000) vcan0 123#R
(1700000000.050000) vcan0 20000004#0000000000000000
(notatime) vcan0 100#00
(1700000000.060000) vcan0 100#010203040506070809
(1700000000.070000) vcan0 7FF#

(1700000000.080000) vcan0 123##1001122
"""


def test_candump_malformed_lines_are_counted_and_skipped(tmp_path) -> None:
    path = tmp_path / "x.log"
    path.write_text(CANDUMP, encoding="ascii")
    stats = LogStats()
    frames = list(read_frames(path, stats))
    assert [(round(t, 2), hex(k), d.hex()) for t, k, d in frames] == [
        (1700000000.0, "0x100", "0102030405060708"),
        (1700000000.01, hex(0x1ABCDE00 | 0x8000_0000), "0102"),
        (1700000000.07, "0x7ff", ""),
        (1700000000.08, "0x123", "001122"),
    ]
    # garbage, odd hex, bad id, bad timestamp, 9-byte classic frame
    assert stats.malformed == 5
    assert stats.first_malformed_line == 3
    assert stats.skipped == 2  # remote frame and error frame
    assert stats.frames == 4


def test_gzip_candump(tmp_path) -> None:
    path = tmp_path / "x.log.gz"
    with gzip.open(path, "wt", encoding="ascii") as f:
        f.write(CANDUMP)
    assert len(list(read_frames(path, LogStats()))) == 4


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".csv", ".log"])
def test_python_can_formats_round_trip(tmp_path, suffix: str) -> None:
    path = tmp_path / f"x{suffix}"
    sent = [
        can.Message(
            timestamp=1700000000.0 + i * 0.01,
            arbitration_id=0x100 + i,
            data=bytes([i] * 8),
            is_extended_id=False,
        )
        for i in range(5)
    ]
    with can.Logger(str(path)) as logger:
        for msg in sent:
            logger.on_message_received(msg)
    stats = LogStats()
    frames = list(read_frames(path, stats))
    assert [(k, d) for _, k, d in frames] == [(m.arbitration_id, bytes(m.data)) for m in sent]
    assert stats.error == ""


def test_unknown_suffix_and_missing_file(tmp_path) -> None:
    path = tmp_path / "x.pcap"
    path.write_bytes(b"\x00")
    with pytest.raises(LogFormatError, match="unknown log format"):
        list(read_frames(path, LogStats()))
    with pytest.raises(LogFormatError, match="no such log file"):
        list(read_frames(tmp_path / "missing.log", LogStats()))


def test_corrupt_binary_log_stops_with_an_error_not_a_crash(tmp_path) -> None:
    path = tmp_path / "x.blf"
    with can.Logger(str(path)) as logger:
        for i in range(50):
            logger.on_message_received(
                can.Message(timestamp=i * 0.01, arbitration_id=0x100, data=b"\x00" * 8)
            )
    raw = bytearray(path.read_bytes())
    raw[200:260] = b"\xff" * 60
    path.write_bytes(bytes(raw))
    stats = LogStats()
    try:
        frames = list(read_frames(path, stats))
    except LogFormatError:
        return  # refused at open: a clear error is acceptable too
    assert stats.frames == len(frames) <= 50


def test_progress_only_on_a_terminal(capsys) -> None:
    from firmware_py.progress import Progress

    p = Progress(10, "x")
    p.enabled = False
    p.advance(5)
    p.close()
    assert capsys.readouterr().err == ""
    p = Progress(200_000, "replay")
    p.enabled = True
    p.update(100_000)
    p.close()
    err = capsys.readouterr().err
    assert "replay [" in err and "50 %" in err


def test_text_logs_report_bytes_read_for_progress(tmp_path) -> None:
    path = tmp_path / "x.log"
    path.write_text(CANDUMP, encoding="ascii")
    stats = LogStats()
    list(read_frames(path, stats))
    assert stats.size_bytes == path.stat().st_size == stats.read_bytes


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_frame_blocks_are_the_frames_in_nonempty_lists(tmp_path, monkeypatch, suffix: str) -> None:
    """`read_frame_blocks` cuts the log into lists (several here: small blocks) whose
    concatenation is `read_frames`, with the same counts."""
    monkeypatch.setattr(logs, "CHUNK_BYTES", 256)
    monkeypatch.setattr(logs, "PYTHON_CAN_BLOCK", 7)
    path = tmp_path / f"x{suffix}"
    messages = [
        can.Message(timestamp=1.0 + 0.01 * i, arbitration_id=0x100 + i % 3, data=bytes([i % 256] * 8))
        for i in range(100)
    ]
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)
    a, b = LogStats(), LogStats()
    blocks = list(read_frame_blocks(path, a))
    frames = list(read_frames(path, b))
    assert len(blocks) > 3 and all(blocks)
    assert [f for block in blocks for f in block] == frames
    assert len(frames) == 100 and a.frames == b.frames == 100


def test_a_missing_or_unknown_log_is_refused_when_asked_for_not_when_read(tmp_path) -> None:
    with pytest.raises(LogFormatError, match="no such log file"):
        read_frame_blocks(tmp_path / "missing.log", LogStats())
    (tmp_path / "x.txt").write_text("", encoding="ascii")
    with pytest.raises(LogFormatError, match="unknown log format"):
        read_frames(tmp_path / "x.txt", LogStats())
