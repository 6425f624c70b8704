"""Time limits for the real-SocketCAN tests that hold inside a vcan-vm guest on a busy host.

The guest runs on a virtual clock (``vcan-vm.sh --icount``): each instruction advances it by 1 ns and,
whenever every guest process waits, it jumps at once to the guest's next timer. That keeps the daemon's
10 ms schedule independent of the host's load, but a process waiting for the host (a file read over the
9p export, an ``exec`` of a binary not read yet) lets the clock race through every timer due meanwhile:
measured, ``import firmware_py.cli`` took 6 s of host time and 46 to 223 s of guest time. A limit
measured on that clock fails whenever the host is slow to answer.

So a limit here is measured on the host's wall clock, which a guest reads through its writable export
(the host's 9p server stamps a touched file with its own time); elsewhere on ``time.monotonic``. What the
product is timed by (its schedule, the simulator's play, a scenario's pauses) stays on the guest's own
clock. Every limit is multiplied by ``$TORQUECOMP_VM_LIMIT_SCALE`` (default 1) for a slower machine.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

#: Multiplies every limit (environment variable; the guest gets every TORQUECOMP_* of the host).
ENV_SCALE = "TORQUECOMP_VM_LIMIT_SCALE"
#: How often a wait reads the host's clock at most, s of guest time (each read: two 9p round trips).
CLOCK_READ_EVERY_S = 0.5


def scale() -> float:
    """The factor of ``$TORQUECOMP_VM_LIMIT_SCALE`` (1 when unset)."""
    value = float(os.environ.get(ENV_SCALE) or "1")
    if not value > 0:
        raise ValueError(f"{ENV_SCALE} must be a positive number, got {value}")
    return value


def _host_clock_file() -> Path | None:
    out = os.environ.get("TORQUECOMP_VM_OUT") if os.environ.get("TORQUECOMP_VM") == "1" else None
    return Path(out) / ".host-clock" if out else None


def clock() -> float:
    """Seconds on the clock limits are measured on: the host's wall clock in a guest, else monotonic."""
    path = _host_clock_file()
    if path is None:
        return time.monotonic()
    path.touch()  # utimensat(NULL) or a create: the host's 9p server stamps it with its own "now"
    return path.stat().st_mtime


class Limit:
    """A time limit of `timeout_s` (scaled) from now, on :func:`clock`."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s * scale()
        self.t0 = clock()
        self.guest_t0 = time.monotonic()
        self._checked_at = self.guest_t0
        self._expired = False

    def expired(self) -> bool:
        """True once the limit has passed (the host's clock is read at most every 0.5 guest s)."""
        if not self._expired:
            now = time.monotonic()
            if now - self._checked_at >= CLOCK_READ_EVERY_S or _host_clock_file() is None:
                self._checked_at = now
                self._expired = clock() - self.t0 > self.timeout_s
        return self._expired

    def message(self, what: str) -> str:
        """Why it failed: the limit, the clock it was measured on, and how far the local clock went."""
        guest_s = time.monotonic() - self.guest_t0
        if _host_clock_file() is None:
            return f"timed out after {self.timeout_s:g} s waiting for {what}"
        return (
            f"timed out after {self.timeout_s:g} s of host time waiting for {what} (the guest's own clock "
            f"advanced {guest_s:.0f} s meanwhile; {ENV_SCALE}={scale():g} scales every limit)"
        )


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.1) -> float:
    """Poll `pred` until true; returns when (``time.monotonic``). AssertionError naming `what` on timeout."""
    limit = Limit(timeout_s)
    while True:
        if pred():
            return time.monotonic()
        if limit.expired():
            raise AssertionError(limit.message(what))
        time.sleep(poll_s)


def wait(proc: subprocess.Popen[bytes] | subprocess.Popen[str], timeout_s: float, what: str) -> int:
    """`proc`'s exit status; AssertionError naming `what` if it still runs after `timeout_s`."""
    wait_for(lambda: proc.poll() is not None, timeout_s, what, poll_s=0.05)
    assert proc.returncode is not None
    return proc.returncode


def run(args: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    """`subprocess.run(args, capture_output=True, text=True)` within a limit (then killed, AssertionError)."""
    with subprocess.Popen(
        list(args), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as proc:
        result: list[tuple[str, str]] = []

        def done() -> bool:
            try:
                result.append(proc.communicate(timeout=0.05))
            except subprocess.TimeoutExpired:
                return False
            return True

        try:
            wait_for(done, timeout_s, f"{' '.join(args)} to end", poll_s=0.0)
        except AssertionError:
            proc.kill()
            proc.communicate()
            raise
        out, err = result[0]
        return subprocess.CompletedProcess(list(args), proc.returncode, out, err)
