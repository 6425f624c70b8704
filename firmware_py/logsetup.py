"""The gateway's log: one line per event on stderr, with syslog priorities for journald.

The loop's thread only puts a record on a queue; a thread of the logging module's own writes
it to stderr, so a slow reader of the stream (a busy journald, a full pipe) never delays a step.
The queue is emptied when the process exits normally (atexit) or when logging is configured
again; what a SIGKILL catches in the queue is lost, as in any buffered stream.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import os
import queue
from typing import ClassVar, TextIO

#: The writer of the running configuration, stopped (and drained) by the next one or at exit.
_listener: logging.handlers.QueueListener | None = None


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


def configure_logging(level: str = "INFO", stream: TextIO | None = None) -> logging.handlers.QueueListener:
    """The `torquecomp` logger to `stream` (default stderr) through a queue; returns the writer."""
    global _listener
    stop_logging()
    writer = logging.StreamHandler(stream)
    writer.setFormatter(_Formatter(journald=bool(os.environ.get("JOURNAL_STREAM"))))
    records: queue.SimpleQueue[logging.LogRecord] = queue.SimpleQueue()
    _listener = logging.handlers.QueueListener(records, writer)
    _listener.start()
    root = logging.getLogger("torquecomp")
    root.handlers[:] = [logging.handlers.QueueHandler(records)]
    root.setLevel(level)
    root.propagate = False
    return _listener


def stop_logging() -> None:
    """Write what is queued and stop the writer thread (a no-op when none runs)."""
    global _listener
    if _listener is not None:
        _listener.stop()
        _listener = None


atexit.register(stop_logging)
