"""The daemon's side of the CAN bus: opening it, the reader thread, sending with back-off.

The reader thread receives frames (kernel-filtered to the mapped IDs where the interface
supports it) into a bounded queue, stamped with the link's monotonic clock (by the
interface's own receive time where it has one, `BusConfig.frame_timestamps`); the loop
thread drains the queue and sends its output frames through `BusLink.send`.

A contract with CAN FD messages (the authenticated `torquecomp_p2_fd.dbc`) needs the link opened
with `fd=True` (python-can's ``fd=True``: SocketCAN then takes and delivers FD frames); such a
link sends every output frame longer than 8 bytes as a CAN FD frame with bit rate switching.

Faults survived, each episode logged once:
- a full transmit queue (ENOBUFS), bus errors and bus-off: sending backs off
  exponentially (10 ms to 1 s) and the link reports itself unhealthy meanwhile;
- the interface going down or disappearing: the reader reopens the bus with back-off;
- a full receive queue: frames are dropped and counted, memory stays bounded.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from .codec import EXTENDED_FLAG
from .config import Config

log = logging.getLogger("torquecomp")

#: Interfaces whose frame timestamps are wall-clock receive (or send) times (`time.time()`).
WALL_CLOCK_STAMPS = frozenset({"socketcan", "virtual"})
#: A frame's own stamp is used if it lies this far behind the dequeue time at most, s.
MAX_STAMP_AGE_S = 2.0
#: ... and at most this far ahead of it (the two clocks read a few µs apart), s.
MAX_STAMP_LEAD_S = 0.001
#: Back-off after a failed transmission or receive, s: first and longest wait.
BACKOFF_MIN_S = 0.01
BACKOFF_MAX_S = 1.0
#: How long the reader blocks in one receive call, s (the reader notices a stop within it).
RECV_TIMEOUT_S = 0.05
#: The longest payload of a classic CAN frame, bytes; an FD link sends longer frames as CAN FD.
CLASSIC_MAX_BYTES = 8
#: CAN FD frames go out with bit rate switching (the data phase at the data bit rate; the FD
#: contract's CANFD_BRS 1).
FD_BITRATE_SWITCH = True


def open_bus(config: Config, keys: tuple[int, ...], fd: bool = False) -> Any:
    """A python-can bus from the configuration, with kernel filters for `keys`; `fd` opens it for
    CAN FD frames (python-can's ``fd=True``)."""
    import can

    filters = [
        {
            "can_id": key & 0x1FFF_FFFF,
            "can_mask": 0x1FFF_FFFF if key & EXTENDED_FLAG else 0x7FF,
            "extended": bool(key & EXTENDED_FLAG),
        }
        for key in keys
    ]
    kwargs: dict[str, Any] = {
        "interface": config.bus.interface,
        "channel": config.bus.channel,
        "can_filters": filters,
        "receive_own_messages": False,
    }
    if config.bus.interface != "socketcan":
        kwargs["bitrate"] = config.bus.bitrate
    if fd:
        kwargs["fd"] = True
    return can.Bus(**kwargs)


class BusLink:
    """The bus shared by the reader thread and the sender: reopening, back-off, counters.

    `send` is the loop's `FrameSink`. It never raises: a refused frame returns False,
    and further sends are skipped until the back-off has passed. `fd`: the contract has CAN FD
    messages (`Codec.has_fd`): the bus is opened for FD and frames longer than
    `CLASSIC_MAX_BYTES` go out as CAN FD frames (`is_fd`, bit rate switch `FD_BITRATE_SWITCH`).
    """

    def __init__(
        self,
        config: Config,
        keys: tuple[int, ...],
        bus: Any | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] | None = None,
        fd: bool = False,
    ) -> None:
        """`clock`: the monotonic clock (s) of receive times, back-off and outages. `wall_clock`
        relates frames' wall-clock stamps to `clock`: `time.time` by default with the monotonic
        clock, none (frames timed at dequeue) with any other `clock`."""
        import can

        self._can = can
        self.config = config
        self.keys = keys
        self.fd = fd
        self.clock = clock
        self.bus: Any | None = bus
        self.owns_bus = bus is None
        self.lock = threading.Lock()
        self.rx_queue: collections.deque[tuple[float, int, bytes]] = collections.deque()
        self.rx_limit = config.bus.rx_queue_frames
        self.rx_frames = 0
        self.rx_dropped = 0
        #: Frames whose own timestamp was unusable (timed at dequeue instead).
        self.stamp_fallbacks = 0
        if wall_clock is None and clock is time.monotonic:
            wall_clock = time.time
        self.wall_clock = wall_clock
        self.send_errors = 0
        self.bus_errors = 0
        self.reopens = 0
        self._backoff_s = 0.0
        self._retry_at = 0.0
        self._tx_messages: dict[int, Any] = {}
        self.healthy = True
        #: Start of the current receive outage (clock, s), -1 when receiving works; its error count.
        self.outage_since_s = -1.0
        self.outage_errors = 0

    # -- opening ------------------------------------------------------------------------------------

    def ensure_open(self) -> bool:
        """Open the bus if needed; False (logged) if it cannot be opened now."""
        if self.bus is not None:
            return True
        try:
            bus = open_bus(self.config, self.keys, self.fd)
        except (self._can.CanError, OSError, ValueError) as exc:
            self.bus_errors += 1
            self.outage_errors += 1
            first = self.outage_since_s < 0
            if first:
                self.outage_since_s = self.clock()
            (log.warning if first else log.debug)(
                "bus %s/%s cannot be opened: %s%s",
                self.config.bus.interface,
                self.config.bus.channel,
                exc,
                "; retrying with back-off" if first else "",
            )
            return False
        with self.lock:
            self.bus = bus
        (log.info if self.outage_since_s < 0 else log.debug)(
            "bus %s/%s open%s, kernel filters for %d IDs",
            self.config.bus.interface,
            self.config.bus.channel,
            " for CAN FD" if self.fd else "",
            len(self.keys),
        )
        return True

    def drop_bus(self, why: str) -> None:
        """Close the bus after an error so that the reader reopens it."""
        with self.lock:
            bus, self.bus = self.bus, None
        if bus is not None and self.owns_bus:
            with contextlib.suppress(Exception):  # a broken bus may fail to close; it is gone anyway
                bus.shutdown()
            if why == "shutdown":
                log.info("bus %s closed", self.config.bus.channel)
                return
            self.reopens += 1
            log.debug("bus %s dropped (%s); reopening with back-off", self.config.bus.channel, why)

    # -- receiving (reader thread) ------------------------------------------------------------------

    def reader(self, stop: threading.Event) -> None:
        """Receive frames into the bounded queue until `stop` is set; reopen the bus on errors.

        An outage is one episode in the log: its first error is a warning, retries are debug
        lines, and the first frame received after it says that receiving works again.
        """
        delay = BACKOFF_MIN_S
        while not stop.is_set():
            if not self.ensure_open():
                stop.wait(delay)
                delay = min(delay * 2.0, BACKOFF_MAX_S)
                continue
            bus = self.bus
            try:
                msg = bus.recv(timeout=RECV_TIMEOUT_S) if bus is not None else None
            except (self._can.CanError, OSError, ValueError) as exc:
                self.bus_errors += 1
                self.healthy = False
                if self.outage_since_s < 0:
                    self.outage_since_s = self.clock()
                    self.outage_errors = 0
                    log.warning(
                        "bus %s receive failed: %s; retrying with back-off, state DEGRADED meanwhile",
                        self.config.bus.channel,
                        exc,
                    )
                self.outage_errors += 1
                if self.owns_bus:
                    self.drop_bus(f"receive failed: {exc}")
                stop.wait(delay)
                delay = min(delay * 2.0, BACKOFF_MAX_S)
                continue
            if msg is None:
                continue
            delay = BACKOFF_MIN_S
            if self.outage_since_s >= 0:
                log.info(
                    "bus %s receiving works again after %.1f s (%d failed attempts)",
                    self.config.bus.channel,
                    self.clock() - self.outage_since_s,
                    self.outage_errors,
                )
                self.outage_since_s = -1.0
                self.healthy = True
            if msg.is_error_frame:
                self.bus_errors += 1
                continue
            if msg.is_remote_frame:
                continue
            if len(self.rx_queue) >= self.rx_limit:
                self.rx_dropped += 1
                continue
            key = msg.arbitration_id | EXTENDED_FLAG if msg.is_extended_id else msg.arbitration_id
            self.rx_queue.append((self._receive_time(msg.timestamp), key, bytes(msg.data)))
            self.rx_frames += 1

    def _receive_time(self, stamp: float) -> float:
        """A frame's receive time on the link's clock, s: its own wall-clock `stamp` converted
        (where the interface has one), else now."""
        now = self.clock()
        bus = self.config.bus
        wall = self.wall_clock
        if wall is None or not (bus.frame_timestamps and bus.interface in WALL_CLOCK_STAMPS):
            return now
        t = stamp - (wall() - now)
        if now - MAX_STAMP_AGE_S <= t <= now + MAX_STAMP_LEAD_S:
            return t if t < now else now
        self.stamp_fallbacks += 1  # no stamp (0), another clock, or the wall clock stepped
        return now

    # -- sending (loop thread) ----------------------------------------------------------------------

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool:
        """Send one output frame; False if refused or skipped during back-off."""
        now = self.clock()
        if self._backoff_s and now < self._retry_at:
            return False
        bus = self.bus
        if bus is None:
            return False
        msg = self._tx_messages.get(arbitration_id)
        if msg is None:
            fd = self.fd and len(data) > CLASSIC_MAX_BYTES
            msg = self._can.Message(
                arbitration_id=arbitration_id,
                is_extended_id=is_extended,
                data=bytes(data),
                is_fd=fd,
                bitrate_switch=fd and FD_BITRATE_SWITCH,
            )
            self._tx_messages[arbitration_id] = msg
        msg.data[:] = data
        msg.timestamp = t_s
        try:
            bus.send(msg, timeout=0.0)
        except (self._can.CanError, OSError, ValueError) as exc:
            self.send_errors += 1
            first = self._backoff_s == 0.0
            self._backoff_s = BACKOFF_MIN_S if first else min(self._backoff_s * 2.0, BACKOFF_MAX_S)
            self._retry_at = now + self._backoff_s
            if first:
                log.warning("bus send failed (%s); backing off, state DEGRADED while it lasts", exc)
            self.healthy = False
            return False
        if self._backoff_s:
            log.info("bus send works again after %d failed frames", self.send_errors)
            self._backoff_s = 0.0
        self.healthy = True
        return True

    def close(self) -> None:
        if self.owns_bus:
            self.drop_bus("shutdown")
