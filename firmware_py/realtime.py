"""Real-time setup of the loop's thread: SCHED_FIFO priority, the GIL switch interval, and the
record of how late its steps woke.

Only the loop's thread is moved: a thread inherits its creator's scheduling, so the daemon starts
its reader and saver threads before it calls `set_priority`, and a thread the loop's thread
starts later (a reload's new state saver) calls `leave_realtime` first.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys

log = logging.getLogger("torquecomp")

#: GIL switch interval while the daemon runs, s (CPython's default is 0.005).
SWITCH_INTERVAL_S = 0.0005


def share_the_interpreter() -> None:
    """Shorten the GIL switch interval to `SWITCH_INTERVAL_S`.

    The loop shares the interpreter with the reader (and, on a bench, the simulator): with
    CPython's default 5 ms a step could wait half a period for the lock.
    """
    sys.setswitchinterval(SWITCH_INTERVAL_S)


def enter_realtime(priority: int, current: int = 0) -> bool:
    """Put the calling thread under SCHED_FIFO at `priority` (0: leave it). True if it now is.

    The kernel allows it to root, to CAP_SYS_NICE, or up to RLIMIT_RTPRIO (the gateway unit's
    `LimitRTPRIO=`); refused, the thread keeps its `current` priority (0: normal scheduling) and
    the warning says which.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:  # not Linux, or not permitted
        keeps = (
            f"real-time priority {current}"
            if current
            else "normal scheduling, so its steps wake later under load"
        )
        log.warning("real-time priority %d refused (%s): the loop keeps %s", priority, exc, keeps)
        return False
    log.info("loop thread at real-time priority %d (SCHED_FIFO)", priority)
    return True


def set_priority(priority: int, current: int) -> int:
    """Move the calling thread from SCHED_FIFO priority `current` to `priority` (0 for either:
    normal scheduling); the priority in force afterwards (a refusal keeps `current`)."""
    if priority > 0:
        return priority if enter_realtime(priority, current) else current
    if current > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            log.warning("could not return the loop thread to normal scheduling: %s", exc)
            return current
        log.info("loop thread back to normal scheduling")
    return 0


def leave_realtime() -> None:
    """Normal scheduling for the calling thread, whatever its creator ran at (no-op if it has)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as exc:
        log.warning("a helper thread could not leave real-time scheduling: %s", exc)


@dataclasses.dataclass(slots=True)
class Timing:
    """Step timing of the daemon: wake-up lateness against the grid, s (a ring of the last samples)."""

    samples: list[float]
    index: int = 0
    count: int = 0

    def add(self, late_s: float) -> None:
        self.samples[self.index] = late_s
        self.index = (self.index + 1) % len(self.samples)
        self.count += 1
