"""The gateway daemon: the compensator loop on a live python-can bus, under systemd.

Threads: a reader thread fills the receive queue (`buslink`); the main thread runs the loop
on an absolute grid of the daemon's clock (10 ms by default), drains the queue, steps, and
sends the output frames; a saver thread writes the learned state to disk (`statesaver`) so
that fsync never delays a step. The loop's thread alone runs at the real-time priority
(`realtime`).

The clock and the sleep are the daemon's: the monotonic clock and `time.sleep` in service,
any pair (a clock in s and a sleep that lets it pass) in a test. Every deadline of the loop
(the grid, the watchdog, the status line, the periodic save, `duration_s`), the bus link's
receive times and its send back-off are read from it; only the reader thread's wait before it
reopens a lost bus is real time (it must end at once when the daemon stops).

The daemon survives bus faults without exiting (`buslink`); the estimator reports DEGRADED
while the link is unhealthy. SIGTERM and SIGINT stop it within one period plus the final
save; SIGHUP reloads the configuration (a file that does not load is refused, the old one
kept).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import logsetup
from .buslink import BusLink
from .config import Config, load_config, replace_bus, replace_dbc
from .errors import ConfigError, TorquecompError
from .loop import CompensatorLoop, NullSink, Schedule
from .notify import Notifier
from .persistence import remove_stale_temporaries
from .realtime import Timing, set_priority, share_the_interpreter
from .states import CmdAck, EstState, TrustFault
from .statesaver import StateSaver, restore_state
from .wiring import Compensator, build_compensator

log = logging.getLogger("torquecomp")

#: Interval of the STATUS= notification, s.
STATUS_INTERVAL_S = 1.0
#: How long the stop waits for the reader thread, s.
READER_JOIN_TIMEOUT_S = 1.0


class Daemon:
    """The compensator on a live bus. `run()` blocks until `stop_event` is set or a signal arrives.

    `clock` (monotonic, s) and `sleep` (s) time the loop and the bus link; see the module docstring.
    """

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
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        dbc_override: tuple[Path | None, bool | None] = (None, None),
    ) -> None:
        self.config = config
        #: `--dbc` and `--no-strict`: the DBC read in place of the file's `contract.dbc`, and how
        #: strictly (None: the file's), at start and on every reload.
        self.dbc_override = dbc_override
        self.loop_class = loop_class
        self.clock = clock
        self.sleep = sleep
        #: Receive time (clock, s) of the last frame decoded before the latest step.
        self.last_rx_s = -1.0
        self.bus_overrides = bus_overrides or {}
        self.config_path = config_path
        self.notifier = notifier or Notifier()
        self.stop_event = threading.Event()
        #: Set once the bus is open, the reader runs and READY=1 is sent (for benches and tests).
        self.running = threading.Event()
        self.reload_requested = threading.Event()
        self._persist_arg = persist
        self.persist = config.persistence.enabled if persist is None else persist
        self.on_step = on_step
        self._external_bus = bus
        self.comp = self._build(config)
        self.link = BusLink(
            config, self.comp.codec.mapped_keys(), bus=bus, clock=clock, fd=self.comp.codec.has_fd
        )
        self.comp.loop.sink = self.link
        self.timing = Timing([0.0] * 65536)
        self.saver: StateSaver | None = None
        #: The loop thread's SCHED_FIFO priority in force, 0 for normal scheduling
        #: (`LoopConfig.realtime_priority` is only what was asked for).
        self.realtime_priority = 0

    def _build(self, config: Config) -> Compensator:
        # the signed outputs' freshness starts at the wall clock in µs: above every value sent
        # before a restart or a reload (one per frame, at most one frame per µs)
        comp = build_compensator(
            config, NullSink(), loop_class=self.loop_class, freshness_start=max(1, time.time_ns() // 1000)
        )
        elsewhere = {
            rx.name: rx.channel for rx in comp.codec.rx.values() if rx.channel not in ("", config.bus.channel)
        }
        if elsewhere:  # one bus is read: those messages would never arrive
            name, channel = next(iter(elsewhere.items()))
            raise ConfigError(
                str(config.source),
                f"contract.messages.{name}.channel",
                f"{channel!r}, not the bus the daemon reads ({config.bus.channel!r})",
                "every input on [bus] channel (a message's channel selects a multi-bus log's frames)",
            )
        return comp

    # -- state ----------------------------------------------------------------------------------------

    def restore(self) -> None:
        """Load the saved state, or start from c0 with a logged reason."""
        if not self.persist:
            log.info("persistence disabled; starting from C^ = %.4f", self.comp.estimator.c_hat)
            return
        restore_state(self.comp.estimator, self.config.persistence.path)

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
            config = replace_dbc(config, *self.dbc_override)
            comp = self._build(config)
            self._move_state(config)
        except TorquecompError as exc:
            log.error("reload refused, keeping the running configuration: %s", exc)
            logsetup.flush()
            self.notifier.ready(self.status_line())
            return
        old_law, old_state = self._snapshot()
        if comp.estimator.law.name == old_law:
            try:
                comp.estimator.import_state(old_state)
            except ValueError:
                log.warning("reload: law state could not be carried over; C^ from C^0")
        # frame_timestamps is read by the reader as it goes: no reason to reopen the bus
        bus_changed = (
            dataclasses.replace(config.bus, frame_timestamps=False)
            != dataclasses.replace(self.config.bus, frame_timestamps=False)
            or comp.codec.has_fd != self.link.fd
        )  # a contract of CAN FD frames needs an FD bus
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
            self.link.fd = comp.codec.has_fd
            self.link.drop_bus("configuration reloaded with new bus settings")
        log.info(
            "configuration reloaded from %s (law %s, C^ %.4f)",
            self.config_path,
            comp.estimator.law.name,
            comp.estimator.c_hat,
        )
        logsetup.flush()  # our lines before systemd's "Started"/"Reloaded"
        self.notifier.ready(self.status_line())

    def _set_priority(self, priority: int) -> None:
        """Move the calling (loop) thread to `priority`; a refusal keeps what it had."""
        self.realtime_priority = set_priority(priority, self.realtime_priority)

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

    def _start(self) -> threading.Thread:
        """Restore the state, start the saver, open the bus, start the reader; the reader thread."""
        share_the_interpreter()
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
        return reader

    def _stop(self, reader: threading.Thread) -> None:
        """Stop the reader, the final save, close the bus."""
        self.stop_event.set()
        self.notifier.stopping()
        if self.saver is not None and self.saver.close(*self._snapshot()):
            log.info("state saved to %s (C^ = %.4f)", self.saver.path, self.comp.estimator.c_hat)
        reader.join(timeout=READER_JOIN_TIMEOUT_S)
        self.link.close()
        log.info("stopped: %s", self.status_line())

    def _step(self, t_s: float) -> None:
        """Decode what the reader queued, then one step of the loop at `t_s` (clock, s)."""
        loop = self.comp.loop
        decode = loop.codec.decode
        queue = self.link.rx_queue
        while queue:
            t_rx, key, data = queue.popleft()
            decode(key, data, t_rx)
            self.last_rx_s = t_rx
        loop.bus_error = not self.link.healthy or self.link.bus is None
        loop.step(t_s)
        if self.on_step is not None:
            self.on_step(self.comp, t_s)

    def run(self, duration_s: float = math.inf) -> int:
        """Run until stopped (or for `duration_s` on the daemon's clock, s); returns the exit status."""
        reader = self._start()
        clock, sleep = self.clock, self.sleep
        t0 = clock()
        schedule = Schedule(t0, self.config.loop.period_s)
        wd_interval = self.notifier.watchdog_interval_s
        next_watchdog = t0
        next_status = t0
        next_save = t0 + self.config.persistence.interval_s
        log.info(
            "running: law %s, period %.0f ms, bus %s/%s, state %s",
            self.comp.estimator.law.name,
            1000 * self.config.loop.period_s,
            self.config.bus.interface,
            self.config.bus.channel,
            self.config.persistence.path if self.persist else "not persisted",
        )
        logsetup.flush()  # our lines before systemd's "Started"/"Reloaded"
        self.notifier.ready(self.status_line())
        self.running.set()
        last_state = -1
        loop = self.comp.loop
        trust_seen = loop.trust_events
        commands_seen = loop.cmd_events
        try:
            while not self.stop_event.is_set():
                wait = schedule.next_s - clock()
                if wait > 0:
                    sleep(wait)
                t_s = schedule.next_s
                now = clock()
                self.timing.add(now - t_s)
                if now - t0 > duration_s:
                    break
                self._step(t_s)
                schedule.advance(clock())
                self.comp.loop.overruns = schedule.overruns
                est = self.comp.estimator
                if est.state != last_state:
                    log.info("state %s (%s), C^ = %.4f", EstState(est.state).name, est.reason.name, est.c_hat)
                    last_state = est.state
                loop = self.comp.loop
                if loop.trust_events != trust_seen:  # once per episode
                    trust_seen = loop.trust_events
                    log.warning(
                        "trust: %s (%s), state %s (%s)",
                        TrustFault(loop.trust_fault).name,
                        loop.trust_source,
                        EstState(est.state).name,
                        est.reason.name,
                    )
                if loop.cmd_events != commands_seen:
                    commands_seen = loop.cmd_events
                    log.info("command: %s, C^ = %.4f", CmdAck(loop.cmd_ack).name, est.c_hat)
                if wd_interval and now >= next_watchdog:
                    self.notifier.watchdog()
                    next_watchdog = now + wd_interval
                if now >= next_status:
                    self.notifier.status(self.status_line())
                    next_status = now + STATUS_INTERVAL_S
                if self.saver is not None and now >= next_save:
                    self.saver.submit(*self._snapshot())
                    next_save = now + self.config.persistence.interval_s
                if self.reload_requested.is_set():
                    self.reload_requested.clear()
                    self.reload()
        finally:
            self._stop(reader)
        return 0
