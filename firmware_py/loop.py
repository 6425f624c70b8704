"""The fixed-step compensator loop: frames in, one estimator step per period, output frames out.

`CompensatorLoop` has no clock and no bus: callers hand it frames with their
receive times and call `step(t_s)` once per period, so one loop serves live
operation (`firmware_py.daemon`, monotonic clock), replay (`replay_frames`, the
log's own timestamps) and the bench. `Schedule` keeps the absolute period grid.

`CompensatorLoop.step` does not include decoding (frames are decoded as they
arrive, by `receive`); it checks timeouts, aligns the estimator's inputs to one
instant one cycle back by their frames' receive times (`align`: ECUs sample at
their own phases, and a frame next to a step boundary is otherwise sometimes
in, sometimes out), runs the estimator, fills the output record (the
compensated torque from the latest T', not the aligned one) and encodes the
output frames that are due into their preallocated buffers. In steady state
neither `receive` nor `step` allocates memory that outlives the call
(tests/test_loop.py asserts it for `step` with tracemalloc and gc, and
tests/test_estimator_alloc.py for the aligner and the estimator).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from typing import Protocol

from .align import ALIGNED, SampleAligner, StateDelay
from .candump import MAX_TIMESTAMP_S
from .codec import FrameCodec
from .estimator import Estimator
from .layout import AUTH as _REJ_AUTH
from .layout import CONFLICT as _REJ_CONFLICT
from .layout import RxMessage
from .measurement import Measurement
from .monitor import AUTH_FRESHNESS as _AUTH_FRESHNESS
from .states import CmdAck, EstReason, TrustFault

_CMD_SET_C_HAT = int(CmdAck.SET_C_HAT)
_CMD_FREEZE = int(CmdAck.FREEZE)
_CMD_UNFREEZE = int(CmdAck.UNFREEZE)
_CMD_REFUSED_AUTH = int(CmdAck.REFUSED_AUTH)
_CMD_REFUSED_STALE = int(CmdAck.REFUSED_STALE)
_CMD_REFUSED_VALUE = int(CmdAck.REFUSED_VALUE)

_IMPLAUSIBLE = int(EstReason.IMPLAUSIBLE)
_R_ENGINE_OFF = EstReason.ENGINE_OFF
_R_CLUTCH_NOT_LOCKED = EstReason.CLUTCH_NOT_LOCKED
_R_GBX_CLUTCH_OPEN = EstReason.GBX_CLUTCH_OPEN
_R_NO_GEAR = EstReason.NO_GEAR
_OUTLIER = int(TrustFault.OUTLIER)
_TIME_BACKWARDS = int(TrustFault.TIME_BACKWARDS)


class FrameSink(Protocol):
    """Where output frames go. `send` returns False when the frame could not be sent."""

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool: ...


class PlausibilityCheck(Protocol):
    """What the loop needs of the plausibility checks (`firmware_py.plausibility`)."""

    events: int
    fault: int

    def check(self, m: Measurement, t_s: float) -> int: ...

    def restart(self) -> None: ...


class NullSink:
    """A sink that drops every frame (for benchmarks and tests of the step alone)."""

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool:
        return True


class Schedule:
    """An absolute period grid: deadlines at t0 + k·period, lateness never accumulated.

    `advance(now_s)` moves to the next deadline after a step; if `now_s` is already
    past it (the step overran), the missed deadlines are skipped, counted in
    `overruns`, and the grid is kept (no drift).
    """

    __slots__ = ("k", "next_s", "overruns", "period_s", "t0_s")

    def __init__(self, t0_s: float, period_s: float) -> None:
        self.t0_s = t0_s
        self.period_s = period_s
        self.k = 1
        self.next_s = t0_s + period_s
        self.overruns = 0

    def advance(self, now_s: float) -> None:
        """Set the next deadline after the one just served, skipping those already missed."""
        self.k += 1
        deadline = self.t0_s + self.k * self.period_s
        if now_s > deadline:
            missed = math.floor((now_s - deadline) / self.period_s) + 1
            self.overruns += missed
            self.k += missed
            deadline = self.t0_s + self.k * self.period_s
        self.next_s = deadline


class CompensatorLoop:
    """decode -> step -> encode; see the module docstring.

    Attributes:
        steps: estimator steps run.
        overruns: periods missed (set by the driver that owns the clock).
        send_failures: output frames the sink refused.
        bus_ok: False while the sink refuses frames (the estimator reports DEGRADED).
        time_jumps: receive times that went backwards (`time_jump`).
        trust_events: trust-boundary episodes of every kind so far (distrusted messages,
            implausible values, outlier holds, time jumps); trust_fault: the `TrustFault` code of
            the latest; trust_source: the message or the check it came from (for the log).
    """

    def __init__(
        self,
        codec: FrameCodec,
        estimator: Estimator,
        period_s: float,
        sink: FrameSink,
        plausibility: PlausibilityCheck | None = None,
        align_delay_s: float = 0.0,
        align_cubic: bool = False,
    ) -> None:
        self.codec = codec
        self.plausibility = plausibility
        self.estimator = estimator
        self.period_s = period_s
        self.sink = sink
        self.tx = codec.tx
        self.tx_every = tuple(max(1, round(tx.cycle_s / period_s)) for tx in codec.tx)
        # (cadence in steps, encoder, identifier, extended) per output message, for the step
        plan = []
        for tx, every in zip(self.tx, self.tx_every, strict=True):
            assert tx.encode is not None  # compiled by the codec
            plan.append((every, tx.encode, tx.arbitration_id, tx.is_extended))
        self._tx_plan = tuple(plan)
        diagnostic = {
            "rejected_frames",
            "timeout_events",
            "overruns",
            "adapt_periods",
            "conflict_events",
            "implausible_events",
            "outlier_refusals",
            "auth_failures",
            "time_jumps",
            "trust_fault",
        }
        carrying = [
            n for tx, n in zip(self.tx, self.tx_every, strict=True) if diagnostic & {f[0] for f in tx.fields}
        ]
        # Fresh on every step where any of them is due: the gcd of their cadences.
        self._diag_every = math.gcd(*carrying) if carrying else 1
        # the estimator's inputs, all at one instant: `align_delay_s` behind, or by default one
        # cycle of the slowest message
        aligned = {q for q, _ in ALIGNED}
        cycles = [rx.cycle_s for rx in codec.rx.values() if any(f.quantity in aligned for f in rx.fields)]
        slowest = max(cycles, default=0.0)
        delay = align_delay_s if align_delay_s > 0.0 else slowest
        self._align_delay_s = delay
        self.aligner = SampleAligner(
            delay,
            max_span_s=max(0.1, 3.0 * delay),
            depth=SampleAligner.depth_for(delay, slowest, align_cubic),
            cubic=align_cubic,
        )
        self.state_delay = StateDelay(StateDelay.steps_for(delay, period_s))
        self.aligned = Measurement()
        self.steps = 0
        self.overruns = 0
        self.send_failures = 0
        self.bus_ok = True
        self.bus_error = False
        self.time_jumps = 0
        self.trust_events = 0
        self.trust_fault = 0
        self.trust_source = ""
        #: The latest command's outcome (a `CmdAck` value) and the commands handled so far.
        self.cmd_ack = 0
        self.cmd_events = 0
        self._cmd_rx = codec.command_rx
        self._cmd_seen = (0, 0)
        self._cmd_stale = 0
        self._cmd_auth = 0
        self._trust_seen = (0, 0, 0, 0)
        self._plausibility_idle = False

    def receive(self, key: int, data: bytes | bytearray, t_s: float) -> bool:
        """Decode one received frame (see `FrameCodec.decode`). True if accepted."""
        return self.codec.decode(key, data, t_s)

    def step(self, t_s: float) -> None:
        """Run one period at time `t_s`, s: timeouts, estimator step, due output frames."""
        codec = self.codec
        est = self.estimator
        codec.timeout_check(t_s)  # `check_timeouts` without its call layer
        m = codec.measurement
        distrust = codec.distrust
        plausibility = self.plausibility
        if plausibility is not None:
            # only while the estimator could adapt soon: with the engine off, the engine clutch
            # not locked, the gearbox clutch open or no gear, Ĉ is held whatever the inputs say
            r = est.reason
            if r is _R_ENGINE_OFF or r is _R_CLUTCH_NOT_LOCKED or r is _R_GBX_CLUTCH_OPEN or r is _R_NO_GEAR:
                self._plausibility_idle = True
            else:
                if self._plausibility_idle:
                    plausibility.restart()
                    self._plausibility_idle = False
                if plausibility.check(m, t_s) and distrust < _IMPLAUSIBLE:
                    distrust = _IMPLAUSIBLE
        cmd_rx = self._cmd_rx
        if cmd_rx is not None and (cmd_rx.accepted, sum(cmd_rx.rejected)) != self._cmd_seen:
            self._command(cmd_rx)
        self.aligner.align(m, t_s, self.aligned)
        if self.state_delay.steps:  # only with a delay beyond the default: no call otherwise
            self.state_delay.apply(self.aligned)
        est.step(
            self.aligned,
            self.period_s,
            codec.all_valid,
            codec.all_fresh,
            self.bus_ok and not self.bus_error,
            codec.all_current,
            distrust,
        )
        out = codec.outputs
        out.c_hat = est.c_hat
        out.compensated_torque_nm = est.c_hat * m.engine_torque_nominal_nm  # latest T', not aligned
        out.state = est.state
        out.reason = est.reason
        out.excitation = est.excitation
        steps = self.steps
        if steps % self._diag_every == 0:  # the diagnostic counters only when a frame carries them
            # a new trust episode (TQC_3, and the daemon's log line): looked for at the diagnostic
            # frames' cadence, never more than their period late
            events = codec.monitor.episodes + est.law.outlier_events + self.time_jumps
            if plausibility is not None:
                events += plausibility.events
            if events != self.trust_events:
                self._trust_event(events)
            out.rejected_frames = codec.rejected_total()
            out.timeout_events = codec.timeout_events
            out.overruns = self.overruns
            out.adapt_periods = est.adapt_periods
            monitor = codec.monitor
            out.conflict_events = monitor.conflict_events
            out.auth_failures = monitor.auth_failures
            out.implausible_events = plausibility.events if plausibility is not None else 0
            out.outlier_refusals = est.law.outlier_events
            out.time_jumps = self.time_jumps
            out.trust_fault = self.trust_fault
        out.frozen = est.frozen
        out.cmd_ack = self.cmd_ack
        sent_ok = True
        send = self.sink.send
        for every, encode, arbitration_id, is_extended in self._tx_plan:
            if steps % every == 0 and not send(arbitration_id, is_extended, encode(), t_s):
                self.send_failures += 1
                sent_ok = False
        self.bus_ok = sent_ok
        self.steps = steps + 1

    def _trust_event(self, events: int) -> None:
        """A new trust-boundary episode (or several) since the last step: which one, for TQC_3
        and the daemon's log. Runs only when the sum of the episode counters changed."""
        self.trust_events = events
        seen = self._trust_seen
        monitor = self.codec.monitor
        law = self.estimator.law
        plausibility = self.plausibility
        now = (
            monitor.episodes,
            plausibility.events if plausibility is not None else 0,
            law.outlier_events,
            self.time_jumps,
        )
        self._trust_seen = now
        if now[0] != seen[0]:
            self.trust_fault, self.trust_source = monitor.last_code, monitor.last_message
        elif now[1] != seen[1] and plausibility is not None:
            self.trust_fault, self.trust_source = plausibility.fault, "plausibility"
        elif now[2] != seen[2]:
            self.trust_fault, self.trust_source = _OUTLIER, "law"
        elif now[3] != seen[3]:
            self.trust_fault, self.trust_source = _TIME_BACKWARDS, "receive times"

    def _command(self, rx: RxMessage) -> None:
        """Act on the command frame accepted since the last step (`FrameCodec.command`), or
        acknowledge the refusal of one that was not; runs only when the command message's counts
        changed. A frame refused for its MAC, or while its message is distrusted after one, is
        REFUSED_AUTH; a good MAC with an old freshness value REFUSED_STALE; any other refusal (or
        a value outside [c_min, c_max], an unknown command) REFUSED_VALUE."""
        accepted = self._cmd_seen[0]
        now = (rx.accepted, sum(rx.rejected))
        stale_before = self._cmd_stale
        self._cmd_stale = rx.evidence[_AUTH_FRESHNESS]
        auth_before = self._cmd_auth
        self._cmd_auth = rx.rejected[_REJ_AUTH] + rx.rejected[_REJ_CONFLICT]
        self._cmd_seen = now
        self.cmd_events += 1
        if now[0] != accepted:
            cmd = self.codec.command
            code = int(cmd.command)
            est = self.estimator
            if code == _CMD_SET_C_HAT:
                try:
                    est.set_c_hat(cmd.value)
                    self.cmd_ack = _CMD_SET_C_HAT
                except ValueError:
                    self.cmd_ack = _CMD_REFUSED_VALUE
            elif code in (_CMD_FREEZE, _CMD_UNFREEZE):
                est.freeze(code == _CMD_FREEZE)
                self.cmd_ack = code
            else:
                self.cmd_ack = _CMD_REFUSED_VALUE
        elif self._cmd_stale != stale_before:
            self.cmd_ack = _CMD_REFUSED_STALE
        elif self._cmd_auth != auth_before:
            self.cmd_ack = _CMD_REFUSED_AUTH
        else:
            self.cmd_ack = _CMD_REFUSED_VALUE

    def time_jump(self, t_s: float) -> None:
        """The receive times went backwards to `t_s` (s): count it, forget every message's timing
        (`FrameCodec.restart_inputs`) and the aligner's history, and end the adaptation stretch.
        Ĉ and what was learned are kept."""
        self.time_jumps += 1
        self.codec.restart_inputs()
        a = self.aligner
        self.aligner = SampleAligner(
            self._align_delay_s, max_span_s=a.max_span_s, depth=a.depth, cubic=a.cubic
        )
        self.state_delay = StateDelay(self.state_delay.steps)
        self.estimator.interrupt()


#: A gap in a log longer than this, s, jumps the schedule instead of stepping through it.
MAX_LOG_GAP_S = 5.0
#: A frame this much earlier than the latest step, s, means the log's time went backwards.
BACKWARDS_TOLERANCE_S = 0.001


def replay_frames(loop: CompensatorLoop, frames: Iterable[tuple[float, int, bytes]]) -> int:
    """Run `loop` over `frames` on their own timestamps, as fast as possible. Returns schedule jumps.

    Steps fall on the grid t0 + k·period, t0 the first frame's time; each step runs
    before the first frame at or after its time is decoded. A gap longer than
    `MAX_LOG_GAP_S` steps once past the timeouts and restarts the grid at the next frame,
    rather than stepping through hours. A frame more than `BACKWARDS_TOLERANCE_S` before the
    latest step means time went backwards: `CompensatorLoop.time_jump` counts it and restarts
    the inputs and the adaptation stretch, and the grid restarts at that frame.

    Raises ValueError for a grid started at a time beyond `MAX_TIMESTAMP_S` (or not finite), where
    adding a period would no longer advance it; the log readers count such frames as malformed.
    """
    period = loop.period_s
    step = loop.step
    # `FrameCodec.decode` without its call layer (a replay's hot loop); the schedule in locals
    decoder_of = loop.codec.decoders.get
    unknown = loop.codec.unknown_frame
    it = iter(frames)
    first = next(it, None)
    if first is None:
        return 0
    jumps = 0
    t0_s = _grid_start(first[0])
    k = 1
    next_s = t0_s + period
    early_s = next_s - period - BACKWARDS_TOLERANCE_S
    for t_s, key, data in itertools.chain((first,), it):
        if t_s >= next_s:
            if t_s - next_s > MAX_LOG_GAP_S:
                step(next_s)
                step(t_s - period)  # every message is stale by now: timeouts registered
                t0_s = _grid_start(t_s)
                k = 1
                next_s = t0_s + period
                jumps += 1
            else:
                while t_s >= next_s:
                    step(next_s)
                    k += 1
                    next_s = t0_s + k * period
            early_s = next_s - period - BACKWARDS_TOLERANCE_S
        elif t_s < early_s:
            loop.time_jump(t_s)
            t0_s = _grid_start(t_s)
            k = 1
            next_s = t0_s + period
            early_s = next_s - period - BACKWARDS_TOLERANCE_S
            jumps += 1
        decoder_of(key, unknown)(data, t_s)
    step(next_s)
    return jumps


def _grid_start(t_s: float) -> float:
    """`t_s` as the start of a replay grid, checked: a grid must advance by each period."""
    if not abs(t_s) <= MAX_TIMESTAMP_S:
        raise ValueError(f"a frame at {t_s!r} s: a replay grid starts at most {MAX_TIMESTAMP_S:g} s from 0")
    return t_s
