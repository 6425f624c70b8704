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
from vcan_sim import candump as sim_candump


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


# -- the simulator's writer and reader (vcan_sim.candump), CAN FD lines included ----------------------

FD_LENGTHS = (0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # the payload sizes of CAN FD's DLC codes


def _sim_frame(rng: random.Random) -> sim_candump.LogFrame:
    extended = rng.random() < 0.3
    can_id = rng.randrange(1 << 29) if extended else rng.randrange(0x800)
    fd = rng.random() < 0.6
    size = rng.choice(FD_LENGTHS) if fd else rng.randrange(9)
    data = bytes(rng.randrange(256) for _ in range(size))
    t_us = 1_700_000_000_000_000 + rng.randrange(4_000_000_000)
    return sim_candump.LogFrame(t_us, "vcan0", can_id, data, extended, rng.randrange(4) if fd else None)


def _sim_line(frame: sim_candump.LogFrame) -> str:
    t, channel, can_id, data, extended, flags = frame
    if flags is None:
        return sim_candump.format_line(0, t, channel, can_id, data, extended)
    return sim_candump.format_fd_line(0, t, channel, can_id, data, flags, extended)


def test_sim_lines_round_trip_and_read_as_the_firmware_reads_them() -> None:
    rng = random.Random(11)
    for _ in range(3000):
        frame = _sim_frame(rng)
        line = _sim_line(frame)
        assert ("##" in line) is (frame.fd_flags is not None)
        assert sim_candump.parse_frame(line) == frame
        assert sim_candump.parse_line(line) == frame[:4]
        key = frame.can_id | 0x8000_0000 if frame.extended else frame.can_id
        assert parse_line(line.strip()) == (float(line[1 : line.index(")")]), key, frame.data)


def test_sim_fd_line_is_candumps_form() -> None:
    line = sim_candump.format_fd_line(1_000_000, 5, "can1", 0x100, bytes(range(24)))
    assert line == f"(1.000005) can1 100##1{bytes(range(24)).hex().upper()}\n"
    assert sim_candump.CANFD_BRS == 1 and sim_candump.CANFD_ESI == 2
    ext = sim_candump.format_fd_line(0, 0, "x", 0x18FEF100, b"\x01", sim_candump.CANFD_ESI, True)
    assert ext == "(0.000000) x 18FEF100##201\n"


def test_sim_log_formatter_writes_the_fd_ids_as_fd_frames() -> None:
    fmt = sim_candump.log_formatter(1_700_000_000_000_000, "vcan0", {0x100}, sim_candump.CANFD_BRS)
    fd, classic = fmt(12, 0x100, bytes(24)), fmt(12, 0x101, bytes(8))
    assert fd == f"(1700000000.000012) vcan0 100##1{'00' * 24}\n"
    assert classic == f"(1700000000.000012) vcan0 101#{'00' * 8}\n"
    assert sim_candump.parse_frame(fd).fd_flags == 1 and sim_candump.parse_frame(classic).fd_flags is None
    plain = sim_candump.log_formatter(0, "vcan0")
    assert plain(3, 0x100, b"\xab") == sim_candump.format_line(0, 3, "vcan0", 0x100, b"\xab")
    assert sim_candump.log_formatter(0, "x", {0x100}, 0)(0, 0x100, b"") == "(0.000000) x 100##0\n"


FD_ODD_LINES = [
    "(1700000000.000000) vcan0 100##",  # no flags
    "(1700000000.000000) vcan0 100##G00",
    "(1700000000.000000) vcan0 100##1",  # flags, no data
    "(1700000000.000000) vcan0 100##10",  # odd hex
    "(1700000000.000000) vcan0 100##1" + "00" * 64,
    "(1700000000.000000) vcan0 100##1" + "00" * 65,  # beyond 64 bytes
    "(1700000000.000000) vcan0 100##F" + "0g" * 2,
    "(1700000000.000000) vcan0 100###100",
    "(1700000000.000000) vcan0 18FEF100##300 T",
    "(1700000000.000000) vcan0 20000004##100",  # error frame
    "(1700000000.000000) vcan0 100##1R",
    "(1700000000.000000) vcan0 100##1 00",
]


def _stamp_is_candumps(line: str) -> bool:
    stamp = line.strip()[1 : line.strip().find(")")] if ")" in line else ""
    sec, _, frac = stamp.partition(".")
    ok = sec.isdigit() and sec.isascii() and len(frac) == 6 and frac.isdigit() and frac.isascii()
    return ok and float(stamp) <= 1e10


def test_sim_reader_accepts_what_the_firmware_accepts() -> None:
    """On every line with candump's timestamp form, the two readers accept the same frames."""
    checked = 0
    for raw in ODD_LINES + FD_ODD_LINES:
        line = raw.strip()
        if not line or not line.startswith("(") or not _stamp_is_candumps(line):
            with pytest.raises(ValueError):
                sim_candump.parse_frame(raw)
            continue
        firmware = parse_line(line)
        try:
            frame = sim_candump.parse_frame(raw)
        except ValueError:
            assert firmware is None or firmware is SKIP, raw
        else:
            key = frame.can_id | 0x8000_0000 if frame.extended else frame.can_id
            assert firmware == (frame.t_us / 1e6, key, frame.data), raw
        checked += 1
    assert checked > 30
