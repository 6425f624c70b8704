"""The daemon's log: formatted as journald or a terminal wants it, and written off the loop's thread."""

from __future__ import annotations

import io
import logging
import re
import threading
from collections.abc import Iterator

import pytest

from firmware_py import logsetup
from firmware_py.logsetup import configure_logging, stop_logging


class _Stream(io.StringIO):
    """stderr that records which thread wrote, and can be made to block."""

    def __init__(self) -> None:
        super().__init__()
        self.writers: set[str] = set()
        self.release = threading.Event()
        self.release.set()

    def write(self, text: str) -> int:
        self.writers.add(threading.current_thread().name)
        self.release.wait()
        return super().write(text)


@pytest.fixture
def stderr() -> Iterator[_Stream]:
    yield _Stream()
    stop_logging()
    logging.getLogger("torquecomp").handlers[:] = []


def test_a_line_per_event_with_time_and_level(stderr: _Stream, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    configure_logging("INFO", stderr)
    log = logging.getLogger("torquecomp")
    log.info("state %s, C^ = %.4f", "ADAPTING", 0.77)
    log.debug("not at INFO")
    log.warning("two\nlines")
    stop_logging()
    lines = stderr.getvalue().splitlines()
    assert len(lines) == 2
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d info state ADAPTING, C\^ = 0\.7700", lines[0])
    assert lines[1].endswith(" warning two lines")


def test_journald_gets_syslog_priorities(stderr: _Stream, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    configure_logging("DEBUG", stderr)
    log = logging.getLogger("torquecomp")
    log.debug("d")
    log.info("i")
    log.error("e")
    stop_logging()
    assert stderr.getvalue().splitlines() == ["<7>d", "<6>i", "<3>e"]


def test_the_logging_thread_never_writes_and_a_stuck_stream_does_not_hold_it(stderr: _Stream) -> None:
    configure_logging("INFO", stderr)
    stderr.release.clear()  # the reader of stderr stops reading
    done = threading.Event()

    def loop_thread() -> None:
        for k in range(100):
            logging.getLogger("torquecomp").info("step %d", k)
        done.set()

    threading.Thread(target=loop_thread, name="loop", daemon=True).start()
    try:
        # a synchronous handler would block in write() at the first line and never set `done`
        assert done.wait(timeout=30.0)
    finally:
        stderr.release.set()
    stop_logging()
    assert len(stderr.getvalue().splitlines()) == 100
    assert "loop" not in stderr.writers and stderr.writers


def test_configuring_again_drains_the_first_writer(stderr: _Stream) -> None:
    configure_logging("INFO", stderr)
    logging.getLogger("torquecomp").info("first")
    configure_logging("INFO", stderr)
    logging.getLogger("torquecomp").info("second")
    stop_logging()
    assert [line.split()[-1] for line in stderr.getvalue().splitlines()] == ["first", "second"]


def test_flush_waits_until_the_queued_lines_are_written(stderr: _Stream) -> None:
    configure_logging("INFO", stderr)
    stderr.release.clear()
    for k in range(3):
        logging.getLogger("torquecomp").info("line %d", k)
    flushing = threading.Event()
    seen: list[int] = []

    def ready_notifier() -> None:
        flushing.set()
        logsetup.flush()
        seen.append(len(stderr.getvalue().splitlines()))

    thread = threading.Thread(target=ready_notifier, daemon=True)
    thread.start()
    assert flushing.wait(timeout=30.0)
    stderr.release.set()  # nothing was written before this: a flush that did not wait sees 0 lines
    thread.join(timeout=30.0)
    assert seen == [3]


def test_a_full_queue_drops_and_counts_instead_of_waiting(
    stderr: _Stream, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(logsetup, "QUEUE_RECORDS", 5)
    monkeypatch.setattr(logsetup, "dropped_records", 0)
    configure_logging("INFO", stderr)
    stderr.release.clear()
    for k in range(20):
        logging.getLogger("torquecomp").info("line %d", k)  # returns although nothing is written
    dropped = logsetup.dropped_records
    assert 20 - 5 - 1 <= dropped <= 20 - 5  # the writer may hold one record in write()
    stderr.release.set()
    stop_logging()
    assert len(stderr.getvalue().splitlines()) == 20 - dropped
