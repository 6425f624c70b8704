"""A clock for the daemon's tests: time moves only when the daemon sleeps."""

from __future__ import annotations

import time
from collections.abc import Callable

#: The longest a test waits for a real thread (the reader) to catch up, s: a deadline, not a measure.
THREAD_DEADLINE_S = 30.0


class FakeClock:
    """Monotonic seconds that advance by exactly what is slept: `Daemon(clock=c.now, sleep=c.sleep)`.

    `on_sleep` hooks run after each sleep with the new time, s (a scripted bus, a fault at a given time).
    """

    def __init__(self, start_s: float = 1000.0) -> None:
        self.start_s = start_s
        self.now_s = start_s
        self.sleeps = 0
        self.on_sleep: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self.now_s

    def sleep(self, dt_s: float) -> None:
        assert dt_s >= 0.0, dt_s
        self.now_s += dt_s
        self.sleeps += 1
        for hook in self.on_sleep:
            hook(self.now_s)

    def advance(self, dt_s: float) -> None:
        """Time passing without a sleep (a step that takes `dt_s`, s)."""
        self.now_s += dt_s


def wait_until(predicate: Callable[[], bool], timeout_s: float = THREAD_DEADLINE_S) -> bool:
    """Wait for a real thread to make `predicate` true; False if it has not by the (generous) deadline."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True
