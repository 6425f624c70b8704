"""The gateway daemon: the compensator loop on a live python-can bus, under systemd.

Threads: a reader thread receives frames (kernel-filtered to the mapped IDs where
the interface supports it) into a bounded queue, stamped with the monotonic clock
(by the interface's own receive time where it has one, `BusConfig.frame_timestamps`);
the main thread runs the loop on an absolute 10 ms grid of the same clock, drains
the queue, steps, and sends the output frames; a saver thread writes the learned
state to disk so that fsync never delays a step.

Faults the daemon survives without exiting, logging each episode once:
- a full transmit queue (ENOBUFS), bus errors and bus-off: sending backs off
  exponentially (10 ms to 1 s) and the estimator reports DEGRADED meanwhile;
- the interface going down or disappearing: the reader reopens the bus with back-off;
- a full receive queue: frames are dropped and counted, memory stays bounded.

SIGTERM and SIGINT stop it within one period plus the final save; SIGHUP reloads
the configuration (a file that does not load is refused, the old one kept).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

from .codec import EXTENDED_FLAG
from .config import Config, load_config, replace_bus
from .errors import TorquecompError
from .loop import CompensatorLoop, NullSink, Schedule
from .notify import Notifier
from .persistence import load_state, remove_stale_temporaries, save_state
from .states import EstState
from .wiring import Compensator, build_compensator

log = logging.getLogger("torquecomp")

#: GIL switch interval while the daemon runs, s (CPython's default is 0.005).
SWITCH_INTERVAL_S = 0.0005
#: A refused state file is kept beside the new one under its name with this suffix.
REJECTED_SUFFIX = ".rejected"
#: Interfaces whose frame timestamps are wall-clock receive (or send) times (`time.time()`).
WALL_CLOCK_STAMPS = frozenset({"socketcan", "virtual"})
#: A frame's own stamp is used if it lies this far behind the dequeue time at most, s.
MAX_STAMP_AGE_S = 2.0
#: ... and at most this far ahead of it (the two clocks read a few µs apart), s.
MAX_STAMP_LEAD_S = 0.001
#: Send back-off after a failed transmission, s: first and longest wait.
BACKOFF_MIN_S = 0.01
BACKOFF_MAX_S = 1.0


def open_bus(config: Config, keys: tuple[int, ...]) -> Any:
    """A python-can bus from the configuration alone, with kernel filters for `keys`."""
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
    return can.Bus(**kwargs)


class BusLink:
    """The bus shared by the reader thread and the sender: reopening, back-off, counters.

    `send` is the loop's `FrameSink`. It never raises: a refused frame returns False,
    and further sends are skipped until the back-off has passed.
    """

    def __init__(
        self,
        config: Config,
        keys: tuple[int, ...],
        bus: Any | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] | None = None,
    ) -> None:
        """`wall_clock` relates frames' wall-clock stamps to `clock`: `time.time` by default with
        the monotonic clock, none (frames timed at dequeue) with any other `clock`."""
        import can

        self._can = can
        self.config = config
        self.keys = keys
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
            bus = open_bus(self.config, self.keys)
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
            "bus %s/%s open, kernel filters for %d IDs",
            self.config.bus.interface,
            self.config.bus.channel,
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
                msg = bus.recv(timeout=0.05) if bus is not None else None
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
        """A frame's receive time on the monotonic clock, s: its own wall-clock `stamp` converted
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
            msg = self._can.Message(
                arbitration_id=arbitration_id, is_extended_id=is_extended, data=bytes(data)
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


class StateSaver:
    """Writes the learned state on its own thread; the loop only hands over a snapshot."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending: tuple[str, list[float]] | None = None
        self._cond = threading.Condition()
        self._stop = False
        self.saves = 0
        self.failures = 0
        self._thread = threading.Thread(target=self._run, name="torquecomp-saver", daemon=True)
        self._thread.start()

    def submit(self, law: str, values: list[float]) -> None:
        with self._cond:
            self._pending = (law, values)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                job, self._pending = self._pending, None
                stop = self._stop
            if job is not None:
                self._write(*job)
            if stop and job is None:
                return

    def _write(self, law: str, values: list[float]) -> bool:
        try:
            save_state(self.path, law, values)
            self.saves += 1
        except OSError as exc:
            self.failures += 1
            log.error("saving state to %s failed: %s", self.path, exc)
            return False
        return True

    def close(self, law: str, values: list[float]) -> bool:
        """Save a last snapshot synchronously and stop the thread; False (logged) if that save failed."""
        with self._cond:
            self._stop = True
            self._pending = None
            self._cond.notify()
        self._thread.join(timeout=5.0)
        return self._write(law, values)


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


class Daemon:
    """The compensator on a live bus. `run()` blocks until `stop` is set or a signal arrives."""

    def __init__(
        self,
        config: Config,
        config_path: Path | None = None,
        bus: Any | None = None,
        notifier: Notifier | None = None,
        persist: bool | None = None,
        on_step: Callable[[Compensator, float], None] | None = None,
        bus_overrides: dict[str, Any] | None = None,
        loop_class: type[CompensatorLoop] | None = None,
    ) -> None:
        self.config = config
        self.loop_class = loop_class
        #: Receive time (monotonic, s) of the last frame decoded before the latest step.
        self.last_rx_s = -1.0
        self.bus_overrides = bus_overrides or {}
        self.config_path = config_path
        self.notifier = notifier or Notifier()
        self.stop_event = threading.Event()
        self.reload_requested = threading.Event()
        self._persist_arg = persist
        self.persist = config.persistence.enabled if persist is None else persist
        self.on_step = on_step
        self._external_bus = bus
        self.comp = self._build(config)
        self.link = BusLink(config, self.comp.codec.mapped_keys(), bus=bus)
        self.comp.loop.sink = self.link
        self.timing = Timing([0.0] * 65536)
        self.saver: StateSaver | None = None
        #: The loop thread's SCHED_FIFO priority in force, 0 for normal scheduling
        #: (`LoopConfig.realtime_priority` is only what was asked for).
        self.realtime_priority = 0

    def _build(self, config: Config) -> Compensator:
        return build_compensator(config, NullSink(), loop_class=self.loop_class)

    # -- state ----------------------------------------------------------------------------------------

    def restore(self) -> None:
        """Load the saved state, or start from c0 with a logged reason."""
        est = self.comp.estimator
        cfg = self.config.estimator
        if not self.persist:
            log.info("persistence disabled; starting from C^ = %.4f", est.c_hat)
            return
        path = self.config.persistence.path
        state, why = load_state(path, est.law.name, cfg.c_min, cfg.c_max)
        if state is None:
            log.warning("%s; starting from the configured C^0 = %.4f", why, cfg.c0)
            self._keep_rejected(path)
            return
        try:
            est.import_state(state.values)
        except ValueError as exc:
            est.reset(cfg.c0)
            log.warning("%s: saved state refused (%s); starting from C^0 = %.4f", path, exc, cfg.c0)
            self._keep_rejected(path)
            return
        log.info("restored C^ = %.4f from %s", est.c_hat, path)

    @staticmethod
    def _keep_rejected(path: Path) -> None:
        """Move a state file that was refused to `NAME.rejected` (replacing an older one), so that the
        first save does not destroy what may be a learned Ĉ of another law or version."""
        if not os.path.lexists(path):
            return
        aside = path.with_name(path.name + REJECTED_SUFFIX)
        try:
            os.replace(path, aside)
        except OSError as exc:
            log.warning("cannot keep the refused %s as %s (%s): the next save replaces it", path, aside, exc)
            return
        log.warning("the refused state is kept as %s", aside)

    def _snapshot(self) -> tuple[str, list[float]]:
        est = self.comp.estimator
        return est.law.name, list(est.export_state())

    def _move_state(self, config: Config) -> None:
        """Follow a reloaded [persistence]: the old file gets a last save, the new one is saved to
        from now on."""
        persist = config.persistence.enabled if self._persist_arg is None else self._persist_arg
        path = config.persistence.path
        if persist == self.persist and (not persist or path == self.config.persistence.path):
            return
        if self.saver is not None:
            self.saver.close(*self._snapshot())
            self.saver = None
        self.persist = persist
        if persist:
            remove_stale_temporaries(path)
            self.saver = StateSaver(path)
        log.info("state now %s", f"saved to {path}" if persist else "not persisted")

    # -- reload ----------------------------------------------------------------------------------------

    def reload(self) -> None:
        """Re-read the configuration file; keep the old one if the new one is refused."""
        if self.config_path is None:
            log.warning("reload requested, but no configuration file to reload")
            return
        self.notifier.reloading()
        try:
            config = replace_bus(load_config(self.config_path), **self.bus_overrides)
            comp = self._build(config)
            self._move_state(config)
        except TorquecompError as exc:
            log.error("reload refused, keeping the running configuration: %s", exc)
            self.notifier.ready(self.status_line())
            return
        old_law, old_state = self._snapshot()
        if comp.estimator.law.name == old_law:
            try:
                comp.estimator.import_state(old_state)
            except ValueError:
                log.warning("reload: law state could not be carried over; C^ from C^0")
        # frame_timestamps is read by the reader as it goes: no reason to reopen the bus
        bus_changed = dataclasses.replace(config.bus, frame_timestamps=False) != dataclasses.replace(
            self.config.bus, frame_timestamps=False
        )
        priority = config.loop.realtime_priority
        if priority != self.config.loop.realtime_priority:  # reload runs on the loop's thread
            self._set_priority(priority)
        comp.loop.sink = self.link
        comp.loop.overruns = self.comp.loop.overruns
        self.comp = comp
        self.config = config
        self.link.config = config
        if bus_changed and self._external_bus is None:
            self.link.keys = comp.codec.mapped_keys()
            self.link.drop_bus("configuration reloaded with new bus settings")
        log.info(
            "configuration reloaded from %s (law %s, C^ %.4f)",
            self.config_path,
            comp.estimator.law.name,
            comp.estimator.c_hat,
        )
        self.notifier.ready(self.status_line())

    def _set_priority(self, priority: int) -> None:
        """Move the calling (loop) thread to `priority`; a refusal keeps what it had."""
        if priority == 0:
            if self.realtime:
                try:
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                except OSError as exc:
                    log.warning("could not return the loop thread to normal scheduling: %s", exc)
                    return
                log.info("loop thread back to normal scheduling")
            self.realtime_priority = 0
        elif enter_realtime(priority, self.realtime_priority):
            self.realtime_priority = priority

    @property
    def realtime(self) -> bool:
        """True while the loop's thread runs under SCHED_FIFO."""
        return self.realtime_priority > 0

    # -- status ----------------------------------------------------------------------------------------

    def status_line(self) -> str:
        est = self.comp.estimator
        codec = self.comp.codec
        fresh = sum(1 for rx in codec.rx.values() if rx.fresh)
        return (
            f"C^={est.c_hat:.4f} state={EstState(est.state).name} reason={est.reason.name} "
            f"frames fresh={fresh}/{len(codec.rx)} rejected={codec.rejected_total()} "
            f"rx_dropped={self.link.rx_dropped} overruns={self.comp.loop.overruns}"
        )

    # -- the loop ------------------------------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT stop, SIGHUP reloads (main thread only)."""

        def stop(signum: int, _frame: object) -> None:
            self.stop_event.set()

        def hup(signum: int, _frame: object) -> None:
            self.reload_requested.set()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGHUP, hup)

    def run(self, duration_s: float = math.inf) -> int:
        """Run until stopped (or for `duration_s`); returns the exit status."""
        # The loop shares the interpreter with the reader (and, on a bench, the simulator): with
        # CPython's default 5 ms GIL switch interval a step could wait half a period for the lock.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        if self.persist:
            remove_stale_temporaries(self.config.persistence.path)
        self.restore()
        if self.persist:
            self.saver = StateSaver(self.config.persistence.path)
        self.link.ensure_open()
        reader = threading.Thread(
            target=self.link.reader, args=(self.stop_event,), name="torquecomp-rx", daemon=True
        )
        reader.start()
        # after the reader starts: a thread inherits its creator's scheduling
        self._set_priority(self.config.loop.realtime_priority)
        clock = time.monotonic
        t0 = clock()
        schedule = Schedule(t0, self.config.loop.period_s)
        wd_interval = self.notifier.watchdog_interval_s
        next_watchdog = t0
        next_status = t0
        next_save = t0 + self.config.persistence.interval_s
        queue = self.link.rx_queue
        log.info(
            "running: law %s, period %.0f ms, bus %s/%s, state %s",
            self.comp.estimator.law.name,
            1000 * self.config.loop.period_s,
            self.config.bus.interface,
            self.config.bus.channel,
            self.config.persistence.path if self.persist else "not persisted",
        )
        self.notifier.ready(self.status_line())
        last_state = -1
        try:
            while not self.stop_event.is_set():
                wait = schedule.next_s - clock()
                if wait > 0:
                    time.sleep(wait)
                t_s = schedule.next_s
                now = clock()
                self.timing.add(now - t_s)
                if now - t0 > duration_s:
                    break
                loop = self.comp.loop
                decode = loop.codec.decode
                while queue:
                    t_rx, key, data = queue.popleft()
                    decode(key, data, t_rx)
                    self.last_rx_s = t_rx
                loop.bus_error = not self.link.healthy or self.link.bus is None
                loop.step(t_s)
                if self.on_step is not None:
                    self.on_step(self.comp, t_s)
                schedule.advance(clock())
                loop.overruns = schedule.overruns
                state = self.comp.estimator.state
                if state != last_state:
                    log.info(
                        "state %s (%s), C^ = %.4f",
                        EstState(state).name,
                        self.comp.estimator.reason.name,
                        self.comp.estimator.c_hat,
                    )
                    last_state = state
                if wd_interval and now >= next_watchdog:
                    self.notifier.watchdog()
                    next_watchdog = now + wd_interval
                if now >= next_status:
                    self.notifier.status(self.status_line())
                    next_status = now + 1.0
                if self.saver is not None and now >= next_save:
                    self.saver.submit(*self._snapshot())
                    next_save = now + self.config.persistence.interval_s
                if self.reload_requested.is_set():
                    self.reload_requested.clear()
                    self.reload()
        finally:
            self.stop_event.set()
            self.notifier.stopping()
            if self.saver is not None and self.saver.close(*self._snapshot()):
                log.info("state saved to %s (C^ = %.4f)", self.saver.path, self.comp.estimator.c_hat)
            reader.join(timeout=1.0)
            self.link.close()
            log.info("stopped: %s", self.status_line())
        return 0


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
