"""A progress bar on a terminal (stderr), silence otherwise."""

from __future__ import annotations

import sys
import time


class Progress:
    """`advance()` per finished unit (or `update(done)`); draws only when stderr is a terminal,
    at most 10 times a second."""

    def __init__(self, total: int, label: str) -> None:
        self.total = max(total, 1)
        self.label = label
        self.done = 0
        self.enabled = sys.stderr.isatty()
        self._start = time.monotonic()
        self._last = 0.0

    def advance(self, n: int = 1) -> None:
        self.update(self.done + n)

    def update(self, done: int) -> None:
        self.done = done
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last >= 0.1 or self.done >= self.total:
            self._last = now
            width = 30
            filled = int(width * self.done / self.total)
            eta = (now - self._start) / self.done * (self.total - self.done) if self.done else 0.0
            share = (
                f"{self.done}/{self.total}"
                if self.total < 100_000
                else f"{100 * self.done / self.total:3.0f} %"
            )
            sys.stderr.write(
                f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {share} eta {eta:4.0f} s "
            )
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
