"""The gateway's log: one line per event on stderr, with syslog priorities for journald.

The loop's thread only puts a record on a queue; a thread of the logging module's own writes
it to stderr, so a slow reader of the stream (a busy journald, a full pipe) never delays a step.
The queue holds at most `QUEUE_RECORDS` records: beyond that a record is dropped and counted
(`dropped_records`), never waited for. `flush()` waits until what is queued is written (the
daemon calls it before it tells systemd it is ready, so its lines keep their order with
systemd's); the queue is also emptied when the process exits normally (atexit) or when logging
is configured again. What a SIGKILL catches in the queue is lost, as in any buffered stream.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import os
import queue
from typing import ClassVar, TextIO

#: Most records waiting to be written; more are dropped (counted), so memory stays bounded.
QUEUE_RECORDS = 10_000

#: The writer of the running configuration, stopped (and drained) by the next one or at exit.
_listener: logging.handlers.QueueListener | None = None
_records: queue.Queue[logging.LogRecord] | None = None
#: Records dropped because the queue was full (a stream that does not take them).
dropped_records = 0


class _DroppingQueueHandler(logging.handlers.QueueHandler):
    """Puts a record on the queue without waiting; a full queue drops it and counts it."""

    def enqueue(self, record: logging.LogRecord) -> None:
        global dropped_records
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            dropped_records += 1


class _Formatter(logging.Formatter):
    """One line; a syslog priority prefix for journald, else an ISO time and the level."""

    PRIORITY: ClassVar[dict[int, int]] = {
        logging.DEBUG: 7,
        logging.INFO: 6,
        logging.WARNING: 4,
        logging.ERROR: 3,
        logging.CRITICAL: 2,
    }

    def __init__(self, journald: bool) -> None:
        super().__init__()
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage().replace("\n", " ")
        if self.journald:
            return f"<{self.PRIORITY.get(record.levelno, 6)}>{text}"
        return f"{self.formatTime(record, '%Y-%m-%dT%H:%M:%S')} {record.levelname.lower()} {text}"


class _Listener(logging.handlers.QueueListener):
    """The writer thread; its end marker waits for room (the writer is emptying the queue)."""

    def enqueue_sentinel(self) -> None:
        self.queue.put(self._sentinel)  # type: ignore[attr-defined]


def configure_logging(level: str = "INFO", stream: TextIO | None = None) -> logging.handlers.QueueListener:
    """The `torquecomp` logger to `stream` (default stderr) through a queue; returns the writer."""
    global _listener, _records
    stop_logging()
    writer = logging.StreamHandler(stream)
    writer.setFormatter(_Formatter(journald=bool(os.environ.get("JOURNAL_STREAM"))))
    _records = queue.Queue(QUEUE_RECORDS)
    _listener = _Listener(_records, writer)
    _listener.start()
    root = logging.getLogger("torquecomp")
    root.handlers[:] = [_DroppingQueueHandler(_records)]
    root.setLevel(level)
    root.propagate = False
    return _listener


def flush() -> None:
    """Wait until every queued record is written (a no-op when logging is not configured here)."""
    if _records is not None and _listener is not None:
        _records.join()


def stop_logging() -> None:
    """Write what is queued and stop the writer thread (a no-op when none runs)."""
    global _listener, _records
    if _listener is not None:
        _listener.stop()
        _listener = None
        _records = None


atexit.register(stop_logging)
