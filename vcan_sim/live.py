"""Live run: play the ECU frames in real time on a python-can bus, receive and log all traffic.

`LiveRunner` owns no bus and no signal handling, so a bench can run it in a thread next to the
compensator on one `virtual` bus: give it the bus and a `threading.Event`, call `run()`, set the
event to stop it. The schedule is absolute (frame k is due at start + its timestamp), so lateness
does not accumulate; it is measured and reported instead. A CAN FD message of the contract is sent
as an FD frame (`is_fd`, bit rate switch as `frames.FD_BITRATE_SWITCH`); the bus must be opened for FD
(python-can's ``fd=True``) for a SocketCAN link to take it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

import can

from vcan_sim.attacks import Contract
from vcan_sim.candump import DEFAULT_EPOCH_S, format_line
from vcan_sim.frames import FD_BITRATE_SWITCH, FD_FLAGS, FramePacker
from vcan_sim.ideal import TRUTH_COLUMNS, truth_row
from vcan_sim.offline import format_fd_line
from vcan_sim.simulation import Simulation
from vcan_sim.stream import EcuBehaviour, FrameStream

#: Longest single wait on the bus, s (bounds the reaction time to the stop event).
MAX_WAIT_S = 0.02


@dataclass(slots=True)
class LiveStats:
    """What a live run did.

    Attributes:
        sent: frames sent. send_errors: sends the bus refused. recv_errors: receive errors (link down).
        received: frames received, by id.
        max_lag_s: the latest a frame was sent after its due time, s. late_frames: frames sent more
        than 1 ms late. simulated_s: simulated time reached, s. stopped: True if the stop event ended it.
    """

    sent: int = 0
    send_errors: int = 0
    recv_errors: int = 0
    received: dict[int, int] = field(default_factory=dict)
    max_lag_s: float = 0.0
    late_frames: int = 0
    simulated_s: float = 0.0
    stopped: bool = False


class LiveRunner:
    """Plays `sim`'s ECU frames on `bus` in real time for `duration_s` (s) or until `stop` is set.

    `log` receives every frame, sent and received, as candump -L lines (time of sending or
    receiving, from `epoch_s`); `truth` receives the truth CSV; `on_receive` is called with every
    received `can.Message`. The runner never sleeps: it waits in the bus's receive timeout until the
    next frame is due on `clock` (monotonic seconds). `contract`: the coders of the DBC the packers
    were built from, for the campaign's faults (`FrameStream`; default the installed contract); the
    frames are those of an offline run with the same arguments, spoofed and duplicated ones included.
    """

    def __init__(
        self,
        bus: Any,
        sim: Simulation,
        packers: dict[str, FramePacker],
        config: EcuBehaviour,
        duration_s: float,
        stop: threading.Event,
        log: TextIO | None = None,
        truth: TextIO | None = None,
        channel: str = "vcan0",
        epoch_s: int = DEFAULT_EPOCH_S,
        on_receive: Callable[[Any], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        contract: Contract | None = None,
    ) -> None:
        self.bus = bus
        self.sim = sim
        self.stream = FrameStream(sim, packers, config, contract)
        self.duration_s = duration_s
        self.stop = stop
        self.log = log
        self.truth = truth
        self.channel = channel
        self.epoch_us = epoch_s * 1_000_000
        self.on_receive = on_receive
        self.clock = clock
        self.stats = LiveStats()
        self.fd_ids = frozenset(p.frame_id for p in packers.values() if p.is_fd)

    def _log(
        self, t_s: float, can_id: int, data: bytes, extended: bool = False, fd_flags: int | None = None
    ) -> None:
        """One candump -L line; `fd_flags` (BRS 1, ESI 2) makes it a CAN FD frame's."""
        if self.log is None:
            return
        t_us = round(t_s * 1e6)
        if fd_flags is None:
            self.log.write(format_line(self.epoch_us, t_us, self.channel, can_id, data, extended))
        else:
            self.log.write(
                format_fd_line(self.epoch_us, t_us, self.channel, can_id, data, fd_flags, extended)
            )

    def _receive_until(self, t0: float, due: float) -> bool:
        """Receive and log frames until `due` (clock time); False if stopped."""
        clock = self.clock
        while True:
            if self.stop.is_set():
                self.stats.stopped = True
                return False
            remaining = due - clock()
            if remaining <= 0.0:
                return True
            wait = remaining if remaining < MAX_WAIT_S else MAX_WAIT_S
            try:
                msg = self.bus.recv(timeout=wait)
            except can.CanError:  # the link went down (ENETDOWN): keep the schedule, retry
                self.stats.recv_errors += 1
                self.stop.wait(wait)
                continue
            if msg is not None and not msg.is_error_frame:
                cid = msg.arbitration_id
                self.stats.received[cid] = self.stats.received.get(cid, 0) + 1
                flags = None
                if msg.is_fd:
                    flags = (0x1 if msg.bitrate_switch else 0) | (0x2 if msg.error_state_indicator else 0)
                self._log(clock() - t0, cid, bytes(msg.data), msg.is_extended_id, flags)
                if self.on_receive is not None:
                    self.on_receive(msg)

    def run(self) -> LiveStats:
        """Play until the duration or the stop event; returns the statistics."""
        stats = self.stats
        on_tick = None
        if self.truth is not None:
            truth = self.truth
            truth.write(",".join(TRUTH_COLUMNS) + "\n")

            def on_tick(s: Simulation) -> None:
                truth.write(truth_row(s))

        clock = self.clock
        fd_ids = self.fd_ids
        t0 = clock()
        last_flush = t0
        for t_us, can_id, data in self.stream.frames(self.duration_s, on_tick):
            due = t0 + t_us * 1e-6
            if not self._receive_until(t0, due):
                break
            now = clock()
            lag = now - due
            if lag > stats.max_lag_s:
                stats.max_lag_s = lag
            if lag > 0.001:
                stats.late_frames += 1
            fd = can_id in fd_ids
            try:
                self.bus.send(
                    can.Message(
                        arbitration_id=can_id,
                        data=data,
                        is_extended_id=False,
                        is_fd=fd,
                        bitrate_switch=fd and FD_BITRATE_SWITCH,
                    )
                )
            except can.CanError:
                stats.send_errors += 1
                continue
            stats.sent += 1
            self._log(now - t0, can_id, data, False, FD_FLAGS if fd else None)
            if self.log is not None and now - last_flush >= 1.0:
                self.log.flush()  # a log that is at most a second behind if the process dies
                last_flush = now
        else:
            self._receive_until(t0, t0 + self.duration_s)
        stats.simulated_s = self.sim.t_s
        if self.log is not None:
            self.log.flush()
        if self.truth is not None:
            self.truth.flush()
        return stats
