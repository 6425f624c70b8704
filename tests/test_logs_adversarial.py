"""Bad logs as a careless or hostile user hands them to `replay` and `dbc decode`: a clear error
(exit 2, one line naming the file) or a counted rejection, never a traceback, a hang, unbounded
memory or a frame silently read from garbage."""

from __future__ import annotations

import gzip
import logging
import sqlite3

import can
import pytest

from firmware_py import logs
from firmware_py.candump import MAX_TIMESTAMP_S, parse_line
from firmware_py.cli import main
from firmware_py.config import Config
from firmware_py.errors import LogFormatError
from firmware_py.logs import LogStats, read_frames
from firmware_py.replay import run_replay
from tests.conftest import spy_block_sizes


def _lines(n: int, t0: float = 1700000000.0) -> list[str]:
    """`n` valid candump lines 10 ms apart (an unmapped ID: only the schedule matters)."""
    return [f"({t0 + 0.01 * i:.6f}) vcan0 7FF#0011223344556677" for i in range(n)]


def _write_can(path, n: int = 20) -> None:
    with can.Logger(str(path)) as logger:
        for i in range(n):
            logger.on_message_received(
                can.Message(
                    timestamp=1.0 + 0.01 * i, arbitration_id=0x123, is_extended_id=False, data=bytes(8)
                )
            )


# --- timestamps ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "stamp",
    [
        "1" + "0" * 30 + ".000001",
        "99999999999.5",
        "1e300",
        "-1e300",
        "1e18",
        "1_700_000_000.5",
        " 1.5",
        "1.5 ",
    ],
)
def test_a_timestamp_no_clock_writes_is_a_malformed_line(tmp_path, stamp: str) -> None:
    """Beyond `MAX_TIMESTAMP_S` a 10 ms step is lost in the double's spacing (from ~1e14 s the
    replay's grid stops advancing: a hang); `float` also takes underscores and spaces."""
    line = f"({stamp}) vcan0 100#00"
    assert parse_line(line) is None
    path = tmp_path / "x.log"
    path.write_text("\n".join([*_lines(2), line, *_lines(2, 1700000001.0)]) + "\n", encoding="ascii")
    stats = LogStats()
    assert len(list(read_frames(path, stats))) == 4
    assert (stats.malformed, stats.first_malformed_line) == (1, 3)


def test_the_largest_timestamp_is_still_a_frame() -> None:
    assert parse_line(f"({MAX_TIMESTAMP_S:.6f}) vcan0 100#00") == (MAX_TIMESTAMP_S, 0x100, b"\x00")


def test_a_replay_is_not_stretched_by_one_huge_timestamp(tmp_path, shipped_config: Config) -> None:
    """One line at 1e18 s used to step 6400 times on one instant (and at 1e30 s for ever)."""
    path = tmp_path / "x.log"
    path.write_text("\n".join(["(1e18) vcan0 7FF#00", *_lines(100)]) + "\n", encoding="ascii")
    result = run_replay(shipped_config, path)
    assert result.compensator.loop.steps <= 101
    assert result.stats.malformed == 1


@pytest.mark.parametrize("stamp", ["nan", "inf", "-inf", "1e30"])
def test_python_can_records_without_a_usable_timestamp_are_malformed(tmp_path, stamp: str) -> None:
    """A CSV (or DB) row's time goes through `float` too: NaN made the whole replay one step."""
    good = tmp_path / "good.csv"
    _write_can(good)
    head, first, *rest = good.read_text(encoding="ascii").splitlines()
    path = tmp_path / "x.csv"
    path.write_text("\n".join([head, stamp + first[first.index(",") :], *rest]) + "\n", encoding="ascii")
    stats = LogStats()
    frames = list(read_frames(path, stats))
    assert len(frames) == 19 and stats.malformed == 1 and stats.error == ""
    assert all(abs(t) <= MAX_TIMESTAMP_S for t, _, _ in frames)


def test_a_db_row_with_an_infinite_time_is_malformed(tmp_path) -> None:
    """(SQLite stores a NaN as NULL, which python-can's reader cannot take: an error ending the read.)"""
    path = tmp_path / "x.db"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, remote INTEGER,"
               " error INTEGER, dlc INTEGER, data BLOB)")  # fmt: skip
    rows = [(1.0 + 0.01 * i, 0x123, 0, 0, 0, 8, bytes(8)) for i in range(5)]
    rows[2] = (float("inf"), *rows[2][1:])
    db.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
    db.commit()
    db.close()
    stats = LogStats()
    assert len(list(read_frames(path, stats))) == 4 and stats.malformed == 1


# --- candump lines ------------------------------------------------------------------------------


@pytest.mark.parametrize("payload", ["##", "##X00", "##G0011", "## 00"])
def test_a_can_fd_frame_needs_its_flags_digit(payload: str) -> None:
    """candump writes ``##<flags><data>``, the flags one hex digit; without one the line is malformed."""
    assert parse_line(f"(1.000000) vcan0 100{payload}") is None
    assert parse_line("(1.000000) vcan0 100##1") == (1.0, 0x100, b"")
    assert parse_line("(1.000000) vcan0 100##F0011") == (1.0, 0x100, b"\x00\x11")


@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r"])
def test_a_line_longer_than_a_chunk_is_one_malformed_line_in_bounded_memory(
    tmp_path, monkeypatch, eol: str
) -> None:
    """A file without line ends (binary garbage, or a gzip bomb of one) used to be gathered whole
    before parsing: 100 MB of it took 550 MB."""
    sizes = spy_block_sizes(monkeypatch, 256)
    before, after = _lines(3), _lines(3, 1700000001.0)
    for name in ("x.log", "x.log.gz"):
        for long_line in ("(1.000000) vcan0 100#" + "00" * 5000, "A" * 10_001 + "\r"):
            raw = eol.join([*before, long_line, *after]).encode("ascii")
            path = tmp_path / name
            path.write_bytes(gzip.compress(raw) if name.endswith(".gz") else raw)
            stats = LogStats()
            sizes.clear()
            frames = list(read_frames(path, stats))
            assert [f"({t:.6f}) vcan0 7FF#{d.hex().upper()}" for t, _, d in frames] == before + after
            assert (stats.malformed, stats.first_malformed_line) == (1, 4)
            assert stats.error == "" and max(sizes) < 3 * 256
    raw = ("A" * 10_000).encode("ascii")  # the file ends inside it
    (tmp_path / "y.log").write_bytes(raw)
    stats = LogStats()
    assert list(read_frames(tmp_path / "y.log", stats)) == [] and stats.malformed == 1


# --- text formats through python-can ------------------------------------------------------------


@pytest.mark.parametrize("name", ["x.asc", "x.asc.gz", "x.csv", "x.trc"])
def test_a_byte_that_is_not_ascii_costs_at_most_its_line(tmp_path, name: str) -> None:
    """python-can decoded text logs in the locale's encoding: one Latin-1 byte (a CANoe comment,
    a German month name) ended the read and lost the frames decoded before it."""
    plain = tmp_path / name.removesuffix(".gz")
    _write_can(plain)
    lines = plain.read_bytes().splitlines(keepends=True)
    if plain.suffix == ".csv":  # a CSV has no comments: a last row with the byte in its data
        lines.append(b"1.5,0x123,0,0,0,8,AAAAAAAAAAA\xe4\n")
    else:  # a comment line amid the frames
        lines.insert(len(lines) // 2, b"; m\xe4rz\n" if plain.suffix == ".trc" else b"// M\xe4rz\n")
    raw = b"".join(lines)
    path = tmp_path / name
    path.write_bytes(gzip.compress(raw) if name.endswith(".gz") else raw)
    stats = LogStats()
    frames = list(read_frames(path, stats))
    assert len(frames) == 20 == stats.frames
    assert ("read stopped" in stats.error) == (plain.suffix == ".csv")


def test_a_trc_line_python_can_cannot_parse_is_counted_not_printed(tmp_path, caplog) -> None:
    path = tmp_path / "x.trc"
    _write_can(path)
    path.write_bytes(path.read_bytes() + b"     21      1300.000 DT  1     01\r\n")  # cut mid-record
    stats = LogStats()
    with caplog.at_level(logging.WARNING):
        frames = list(read_frames(path, stats))
    assert len(frames) == 20 and stats.malformed == 1 and stats.error == ""
    assert not [r for r in caplog.records if r.name.startswith("can.")]


# --- the files themselves -----------------------------------------------------------------------


def test_a_directory_or_a_device_is_named_as_such(tmp_path) -> None:
    (tmp_path / "d.log").mkdir()
    with pytest.raises(LogFormatError, match=r"d\.log: a directory, not a log file"):
        read_frames(tmp_path / "d.log", LogStats())
    with pytest.raises(LogFormatError, match="not a regular file"):
        read_frames("/dev/null", LogStats())  # suffix-less, but refused before the suffix counts


@pytest.mark.parametrize("name", ["x.log", "x.log.gz", "x.asc"])
def test_an_unreadable_log_is_an_error_not_a_traceback(tmp_path, monkeypatch, capsys, name: str) -> None:
    """chmod 000 does not stop root, so the open is made to fail as it does for anyone else."""
    path = tmp_path / name
    path.write_bytes(b"")
    real_path_open, real_gzip_open = logs.Path.open, logs.gzip.open

    def refused(real):  # `real`, except on `path`
        def open_(file, *args, **kwargs):
            if file == path:
                raise PermissionError(13, "Permission denied", str(path))
            return real(file, *args, **kwargs)

        return open_

    monkeypatch.setattr(logs.Path, "open", refused(real_path_open))
    monkeypatch.setattr(logs.gzip, "open", refused(real_gzip_open))
    for argv in (["replay", str(path)], ["dbc", "decode", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and str(path) in err[0] and "Permission denied" in err[0], err


def _not_gzip(tmp_path):
    path = tmp_path / "x.log.gz"
    path.write_text("\n".join(_lines(5)) + "\n", encoding="ascii")
    return path


def _garbage_db(tmp_path):
    path = tmp_path / "x.db"
    path.write_bytes(b"\x07not sqlite at all\n" * 100)
    return path


def _text_as_csv_gz(tmp_path):
    path = tmp_path / "x.csv.gz"
    path.write_bytes(b"timestamp,arbitration_id\n1.0,0x100\n")
    return path


@pytest.mark.parametrize("make", [_not_gzip, _garbage_db, _text_as_csv_gz])
def test_a_log_nothing_of_which_can_be_read_exits_2(tmp_path, capsys, make) -> None:
    """A read that fails before its first frame: the file is not the format it claims, and a
    replay of nothing with a warning and status 0 is no result."""
    path = make(tmp_path)
    for argv in (["replay", str(path)], ["dbc", "decode", str(path)]):
        assert main(argv) == 2
        captured = capsys.readouterr()
        err = captured.err.splitlines()
        assert captured.out == "" and len(err) == 1 and str(path) in err[0] and "error:" in err[0], err


def test_a_log_broken_after_some_frames_still_replays_with_a_warning(tmp_path, capsys) -> None:
    path = tmp_path / "x.log.gz"
    path.write_bytes(gzip.compress(("\n".join(_lines(20000)) + "\n").encode("ascii"))[:-2000])
    assert main(["replay", str(path)]) == 0
    captured = capsys.readouterr()
    assert "warning:" in captured.err and "read stopped after" in captured.err


def test_an_out_dir_that_cannot_be_written_exits_2(tmp_path, capsys) -> None:
    log = tmp_path / "x.log"
    log.write_text("\n".join(_lines(5)) + "\n", encoding="ascii")
    taken = tmp_path / "taken"
    taken.write_text("", encoding="ascii")
    for out in (taken, taken / "sub"):
        assert main(["replay", str(log), "--out", str(out)]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and str(out) in err[0] and "cannot write" in err[0], err


# --- Ctrl-C -------------------------------------------------------------------------------------


def test_ctrl_c_during_a_replay_says_so_and_ends_the_progress_line(tmp_path, monkeypatch, capsys) -> None:
    import firmware_py.replay as replay

    closed: list[bool] = []

    class Bar:
        def __init__(self, total: int, label: str) -> None:
            pass

        def update(self, done: int) -> None:
            pass

        def close(self) -> None:
            closed.append(True)

    def interrupted(loop: object, frames) -> int:
        for n, _ in enumerate(frames):
            if n == 20:  # a few blocks in: the bar is up
                raise KeyboardInterrupt
        return 0

    monkeypatch.setattr(replay, "Progress", Bar)
    monkeypatch.setattr(replay, "PROGRESS_AFTER_FRAMES", 0)
    monkeypatch.setattr(logs, "CHUNK_BYTES", 256)
    monkeypatch.setattr(replay, "replay_frames", interrupted)
    log = tmp_path / "x.log"
    log.write_text("\n".join(_lines(50)) + "\n", encoding="ascii")
    assert main(["replay", str(log), "--out", str(tmp_path / "out")]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and str(log) in err and "partial output.log" in err
    assert closed == [True]


def test_ctrl_c_during_a_decode_says_so(tmp_path, monkeypatch, capsys) -> None:
    import firmware_py.commands.dbc as dbc

    def interrupted(path: object, stats: LogStats, *options: object):
        raise KeyboardInterrupt

    monkeypatch.setattr(dbc, "read_frames", interrupted)
    assert main(["dbc", "decode", str(tmp_path / "x.log")]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "x.log" in err
    # and the signal-by-signal view
    assert main(["dbc", "decode", str(tmp_path / "y.log"), "--signals", "EngSpeed"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "y.log" in err
