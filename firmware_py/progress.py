"""A progress bar on a terminal (stderr), silence otherwise."""

from __future__ import annotations

import sys
import time


class Progress:
    """`advance()` per finished unit (or `update(done)`); draws only when stderr is a terminal,
    at most 10 times a second. With a `unit` (e.g. "drives"), the rate since the start is shown too,
    in that unit per second; `done` may start above 0 (work found done already, not in the rate)."""

    def __init__(self, total: int, label: str, unit: str = "", done: int = 0) -> None:
        self.total = max(total, 1)
        self.label = label
        self.unit = unit
        self.done = done
        self._first = done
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
            run = self.done - self._first
            took = now - self._start
            eta = took / run * (self.total - self.done) if run > 0 else 0.0
            rate = f"{run / took:.2f} {self.unit}/s " if self.unit and took > 0.0 else ""
            share = (
                f"{self.done}/{self.total}"
                if self.total < 100_000
                else f"{100 * self.done / self.total:3.0f} %"
            )
            sys.stderr.write(
                f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {share} {rate}eta {eta:4.0f} s "
            )
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
