"""The gateway's log: one line per event on stderr, with syslog priorities for journald."""

from __future__ import annotations

import logging
import os
from typing import ClassVar


def configure_logging(level: str = "INFO") -> None:
    """One line per event on stderr; syslog priority prefixes when journald reads the stream."""
    journald = bool(os.environ.get("JOURNAL_STREAM"))

    class _Formatter(logging.Formatter):
        PRIORITY: ClassVar[dict[int, int]] = {
            logging.DEBUG: 7,
            logging.INFO: 6,
            logging.WARNING: 4,
            logging.ERROR: 3,
            logging.CRITICAL: 2,
        }

        def format(self, record: logging.LogRecord) -> str:
            text = record.getMessage().replace("\n", " ")
            if journald:
                return f"<{self.PRIORITY.get(record.levelno, 6)}>{text}"
            return f"{self.formatTime(record, '%Y-%m-%dT%H:%M:%S')} {record.levelname.lower()} {text}"

    handler = logging.StreamHandler()
    handler.setFormatter(_Formatter())
    root = logging.getLogger("torquecomp")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
