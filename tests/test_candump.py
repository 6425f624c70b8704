"""The block parser of candump -L logs agrees with the line-by-line definition on every line."""

from __future__ import annotations

import gzip
import io
import random
import zlib

import pytest

from firmware_py import logs
from firmware_py.candump import SKIP, parse_line
from firmware_py.logs import LogStats, read_frames
from tests.conftest import spy_block_sizes


def reference(raw: bytes) -> tuple[list[tuple[float, int, bytes]], tuple[int, int, int, int]]:
    """The log read as a text file (universal newlines), each stripped line through `parse_line`."""
    frames = []
    malformed = skipped = first = 0
    text = io.TextIOWrapper(io.BytesIO(raw), encoding="ascii", errors="replace")
    for number, line in enumerate(text, 1):
        line = line.strip()
        if not line:
            continue
        frame = parse_line(line)
        if frame is None:
            malformed += 1
            first = first or number
        elif frame is SKIP:
            skipped += 1
        else:
            frames.append(frame)
    return frames, (len(frames), malformed, skipped, first)


def _valid(rng: random.Random) -> str:
    ts = f"{1_700_000_000 + rng.random() * 4000:.6f}"
    ident = f"{rng.randrange(0x800):03X}" if rng.random() < 0.7 else f"{rng.randrange(1 << 29):08X}"
    data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
    hexed = data.hex()
    hexed = hexed.upper() if rng.random() < 0.8 else hexed
    flag = rng.choice(["", "", " R", " T"])
    return f"({ts}) {rng.choice(['vcan0', 'can1', 'x'])} {ident}#{hexed}{flag}"


#: Lines the block parser must hand to the line parser, valid or not.
ODD_LINES = [
    "",
    "   ",
    "garbage",
    "(1700000000.000000) vcan0 100#01020",  # odd hex
    "(1700000000.000000) vcan0 XYZ#00",
    "(1700000000.000000) vcan0 123#R",  # remote
    "(1700000000.000000) vcan0 123#R R",
    "(1700000000.000000) vcan0 20000004#0000000000000000",  # error frame
    "(notatime) vcan0 100#00",
    "(1700000000.000000) vcan0 100#010203040506070809",  # 9 bytes, classic
    "(1700000000.000000) vcan0 123##1001122",  # FD
    "(1700000000.000000) vcan0 800#00",  # 11-bit ID out of range
    "(1700000000.000000) vcan0 0x1#00",  # int() takes the prefix
    "(1700000000.000000) vcan0 1_2#00",
    "(1_700_000_000.5) vcan0 100#00",
    "(inf) vcan0 100#00",
    "(nan) vcan0 100#00",
    "(12) vcan0 100#00",  # no dot
    "(1.) vcan0 100#00",
    "(.5) vcan0 100#00",
    "(.) vcan0 100#00",
    "(1.2.3) vcan0 100#00",
    "(1700000000.000000) vcan0 100#00 R\t",
    "(1700000000.000000)  vcan0 100#00",  # two spaces
    "(1700000000.000000)\tvcan0 100#00",
    " (1700000000.000000) vcan0 100#00",
    "(1700000000.000000) vcan0 100#00 ",
    "(1700000000.000000) vcan0 100#00 X",
    "(1700000000.000000) vcan0 100#00 R T",
    "(1700000000.000000) vcan0 100#00\x1f",
    "(1700000000.000000) v\xe4n0 100#0011",  # not ASCII (a byte of the channel)
    "(1700000000.000000) vcan0 1\xe40#00",
    "(1700000000.000000) vc)an0 100#00",
    "(1700000000.000000) vc#an0 100#00",
    "(1700000000.000000) vcan0 100#",
    "(1700000000.000000) vcan0 #00",
    "(1700000000.000000) vcan0 12345678901#00",
    "(123456789012345678901.5) vcan0 100#00",  # more digits than an exact integer holds
    "(9223372036854775808) vcan0 100#00",  # 2**63: beyond int64
    "(9999999999999999999) vcan0 100#00",
    "(999999999999999999) vcan0 100#00",  # 18 digits
    "(-1.5) vcan0 100#00",
    "(1e3) vcan0 100#00",
    "(1.5) vcan0 -12#00",  # int() takes a sign
    "(1.5) vcan0 +12#00",
    "(1700000000.000000) vcan0 100#0G",
    "(1700000000.000000)vcan0 100#00",
    "(1700000000.000000 vcan0 100#00",
    "1700000000.000000) vcan0 100#00",
]


def _log(rng: random.Random, lines: int, odd_share: float, eol: str = "\n") -> bytes:
    out = []
    for _ in range(lines):
        out.append(rng.choice(ODD_LINES) if rng.random() < odd_share else _valid(rng))
    return (eol.join(out) + (eol if rng.random() < 0.5 else "")).encode("latin-1")


def _read(tmp_path, raw: bytes, name: str = "x.log") -> tuple[list[tuple[float, int, bytes]], LogStats]:
    path = tmp_path / name
    path.write_bytes(gzip.compress(raw) if name.endswith(".gz") else raw)
    stats = LogStats()
    return list(read_frames(path, stats)), stats


def _assert_same(tmp_path, raw: bytes, name: str = "x.log") -> list[tuple[float, int, bytes]]:
    frames, stats = _read(tmp_path, raw, name)
    want, (n, malformed, skipped, first) = reference(raw)
    assert frames == want  # values and order, the timestamps to the bit
    assert all(type(t) is float and type(k) is int and type(d) is bytes for t, k, d in frames)
    assert (stats.frames, stats.malformed, stats.skipped, stats.first_malformed_line) == (
        n,
        malformed,
        skipped,
        first,
    )
    assert stats.error == ""
    return frames


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("chunk", [64, 4096, 1 << 20])
def test_block_parser_agrees_with_the_line_parser(tmp_path, monkeypatch, seed: int, chunk: int) -> None:
    monkeypatch.setattr(logs, "CHUNK_BYTES", chunk)  # small chunks: lines across chunk edges
    rng = random.Random(seed)
    frames = _assert_same(tmp_path, _log(rng, 3000, odd_share=0.15 if seed % 2 else 0.01))
    assert len(frames) > 2000  # mostly the plain shape, which the block parser reads itself


def test_every_odd_line_alone_and_between_valid_ones(tmp_path) -> None:
    rng = random.Random(7)
    for odd in ODD_LINES:
        raw = "\n".join([_valid(rng), odd, _valid(rng)]).encode("latin-1")
        _assert_same(tmp_path, raw)
        _assert_same(tmp_path, odd.encode("latin-1"))


@pytest.mark.parametrize("eol", ["\r\n", "\r"])
def test_crlf_and_lone_cr_line_ends(tmp_path, monkeypatch, eol: str) -> None:
    monkeypatch.setattr(logs, "CHUNK_BYTES", 4096)
    _assert_same(tmp_path, _log(random.Random(3), 2000, 0.05, eol))


def test_gzip_gives_the_same_frames(tmp_path) -> None:
    raw = _log(random.Random(4), 2000, 0.05)
    assert _assert_same(tmp_path, raw, "x.log.gz") == reference(raw)[0]


def test_truncated_gzip_keeps_the_frames_before_the_break(tmp_path) -> None:
    raw = _log(random.Random(5), 20000, 0.0) + b"\n"
    packed = gzip.compress(raw)
    path = tmp_path / "x.log.gz"
    path.write_bytes(packed[: len(packed) // 2])
    stats = LogStats()
    frames = list(read_frames(path, stats))
    assert "read stopped after" in stats.error and str(path) in stats.error
    assert 0 < len(frames) == stats.frames < len(reference(raw)[0])
    assert frames == reference(raw)[0][: len(frames)]


def test_data_ending_in_zero_bytes_and_empty_payloads_survive(tmp_path) -> None:
    raw = b"(1.000000) vcan0 100#0100\n(2.000000) vcan0 101#\n(3.000000) vcan0 1FFFFFFF#0000000000000000\n"
    frames = _assert_same(tmp_path, raw)
    assert frames == [
        (1.0, 0x100, b"\x01\x00"),
        (2.0, 0x101, b""),
        (3.0, 0x1FFF_FFFF | 0x8000_0000, bytes(8)),
    ]


def test_signs_prefixes_and_infinite_times_are_malformed() -> None:
    for line in ("(1.5) vcan0 -12#00", "(1.5) vcan0 0x1#00", "(1.5) vcan0 1_2#00", "(inf) vcan0 100#00"):
        assert parse_line(line) is None, line


def test_corrupt_gzip_ends_the_read_with_an_error_never_a_crash(tmp_path) -> None:
    raw = _log(random.Random(8), 3000, 0.0) + b"\n"
    packed = gzip.compress(raw)
    rng = random.Random(9)
    errors = 0
    for _ in range(60):
        broken = bytearray(packed)
        i = rng.randrange(10, len(broken) - 8)  # the deflate body
        broken[i] ^= 1 << rng.randrange(8)
        path = tmp_path / "x.log.gz"
        path.write_bytes(bytes(broken))
        stats = LogStats()
        frames = list(read_frames(path, stats))  # must not raise
        assert stats.frames == len(frames)
        errors += bool(stats.error)
    assert errors > 30  # most flips are caught by the decoder or the CRC


def _sync_flushed_gzip(data: bytes) -> bytes:
    """A gzip stream of `data` that stops after a sync flush, as a writer killed mid-file leaves it."""
    c = zlib.compressobj(6, zlib.DEFLATED, 31)
    return c.compress(data) + c.flush(zlib.Z_SYNC_FLUSH)


def test_a_gzip_cut_mid_line_drops_that_line(tmp_path) -> None:
    line = b"(2.000000) vcan0 123#1122334455667788\n"
    path = tmp_path / "x.log.gz"
    path.write_bytes(_sync_flushed_gzip(b"(1.000000) vcan0 123#00\n" + line[:30]))
    stats = LogStats()
    assert list(read_frames(path, stats)) == [(1.0, 0x123, b"\x00")]
    assert stats.error and stats.malformed == 0


def test_lone_cr_logs_are_parsed_in_bounded_blocks(tmp_path, monkeypatch) -> None:
    sizes = spy_block_sizes(monkeypatch, 4096)
    _assert_same(tmp_path, _log(random.Random(10), 5000, 0.02, "\r"))
    assert len(sizes) > 10 and max(sizes) < 2 * 4096
