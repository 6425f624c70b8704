"""Fault injection on the played frames: the `--fault SPEC` grammar and its parsed form.

Grammar (times in s of simulated time from the start, windows half-open [T0, T1))::

    drop:MSG:P[@T0-T1]          each frame of MSG lost with probability P (0..1); the sender's
                                counter still advances, so the receiver sees a counter gap
    delay:MSG:S[@T0-T1]         each frame of MSG reaches the bus S seconds late (0 < S <= 1);
                                content, counter and checksum unchanged
    checksum:MSG:T0-T1          frames of MSG carry a wrong checksum (the right one XOR 0xFF)
    counter-stuck:MSG:T0-T1     the alive counter of MSG does not advance
    counter-skip:MSG:T0-T1      the alive counter of MSG advances by 2 per frame
    length:MSG:T0-T1[:DLC]      frames of MSG are sent with DLC bytes (0..7, default 7), truncated
    silent:MSG:T0-T1            MSG is not sent at all (its counter resumes where it stopped)
    flood:LOAD[@T0-T1]          unrelated standard IDs fill the bus until the total load of a
                                1 Mbit/s bus is LOAD (0 < LOAD <= 1), 8-byte frames of 125 bits

The fault campaign's faults (`vcan_sim.attacks`; the window is on the frames' bus time, as the
campaign's transforms have it)::

    stuck:MSG.SIGNAL@T0-T1                 SIGNAL frozen at its value in the window's first frame
    step:MSG.SIGNAL:X@T0-T1                SIGNAL + X (its DBC unit)
    spike:MSG.SIGNAL:X[:PERIOD_S]@T0-T1    SIGNAL + X in one frame every PERIOD_S s (default 1)
    drift:MSG.SIGNAL:X_PER_S@T0-T1         SIGNAL + X_PER_S × the time since T0
    noise:MSG.SIGNAL:SIGMA@T0-T1           SIGNAL + N(0, SIGMA) per frame (SIGMA > 0)
    duplicate:MSG@T0-T1                    each frame of MSG sent twice, the copy 0.15 ms later
    reorder:MSG@T0-T1                      adjacent frames of MSG swapped in pairs
    spoof:MSG:RATE[:tracked][:SIGNAL=FACTOR]...@T0-T1
                                           a second sender at RATE × MSG's rate (0 < RATE <= 100),
                                           the latest real frame with SIGNAL × FACTOR, its own
                                           counter or (tracked) the bus's + 1, a valid checksum

MSG is one of the frames the simulator plays (ENG_1, ENG_2, MOT_1, TCU_1, ABS_1, HCU_1); SIGNAL one
of the values that frame carries (`vcan_sim.frames.ECU_SIGNALS`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from vcan_sim.attacks import VALUE_KINDS
from vcan_sim.frames import ECU_SIGNALS

#: Faults of the played frames themselves, applied where each frame is made (`stream._Slot`).
MESSAGE_KINDS = ("drop", "delay", "checksum", "counter-stuck", "counter-skip", "length", "silent")
#: Faults of the stream of frames on the bus, applied to it in the order given (`attacks` transforms).
STREAM_KINDS = ("duplicate", "reorder", "spoof")
KINDS = (*MESSAGE_KINDS, "flood", *VALUE_KINDS, *STREAM_KINDS)
_WINDOW_KINDS = ("checksum", "counter-stuck", "counter-skip", "length", "silent")
#: The longest spoofing rate, times the message's own.
MAX_SPOOF_RATE = 100.0
#: The spike's period when not given, s (the campaign's).
DEFAULT_SPIKE_PERIOD_S = 1.0

#: Bits on the wire of one 8-byte standard data frame including average stuffing and the
#: interframe space (111 bits unstuffed; about 14 stuff bits on average).
BITS_PER_FRAME = 125
BUS_BITRATE_BIT_S = 1_000_000


class FaultSpecError(ValueError):
    """A fault specification that does not parse; the message is one line."""


@dataclass(frozen=True, slots=True)
class Fault:
    """One parsed fault.

    Attributes:
        kind: one of KINDS.
        message: the target message name ("" for flood).
        value: probability (drop), seconds (delay), total bus load fraction (flood), DLC (length),
            the amount in the signal's DBC unit (step, spike; per s for drift; σ for noise), the
            rate as a multiple of the message's (spoof); 0.0 for the others.
        start_s, end_s: the active window [start_s, end_s), s (the whole run when not given).
        spec: the text it was parsed from.
        signal: the signal of a value fault ("" for the others).
        period_s: the spike's period, s (0.0 for the others).
        tracked: spoof: the forged counter is the bus's + 1 (else the spoofer's own).
        scale: spoof: (signal, factor) pairs applied to the copied frame.
    """

    kind: str
    message: str
    value: float
    start_s: float
    end_s: float
    spec: str
    signal: str = ""
    period_s: float = 0.0
    tracked: bool = False
    scale: tuple[tuple[str, float], ...] = ()

    def active(self, t_s: float) -> bool:
        """True when `t_s` (s) lies in the fault's window."""
        return self.start_s <= t_s < self.end_s


def _number(text: str, what: str, spec: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise FaultSpecError(f"--fault {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(x):
        raise FaultSpecError(f"--fault {spec!r}: {what} must be finite")
    return x


def _window(text: str, spec: str) -> tuple[float, float]:
    parts = text.split("-")
    if len(parts) != 2:
        raise FaultSpecError(f"--fault {spec!r}: window {text!r} must be T0-T1 (seconds)")
    t0 = _number(parts[0], "window start", spec)
    t1 = _number(parts[1], "window end", spec)
    if not 0.0 <= t0 < t1:
        raise FaultSpecError(f"--fault {spec!r}: window needs 0 <= T0 < T1")
    return t0, t1


def _message(name: str, messages: Sequence[str], spec: str) -> str:
    if name not in messages:
        raise FaultSpecError(f"--fault {spec!r}: unknown message {name!r} (one of {', '.join(messages)})")
    return name


def _signal(name: str, message: str, signals: Mapping[str, Sequence[str]], spec: str) -> str:
    known = tuple(signals.get(message, ()))
    if name not in known:
        raise FaultSpecError(
            f"--fault {spec!r}: {message} has no signal {name!r} (one of {', '.join(known)})"
        )
    return name


def _campaign_fault(
    kind: str, rest: str, messages: Sequence[str], signals: Mapping[str, Sequence[str]], spec: str
) -> Fault:
    """A fault of the campaign: its window after the last '@' is required."""
    body, at, win = rest.rpartition("@")
    if not at:
        raise FaultSpecError(f"--fault {spec!r}: missing window @T0-T1")
    start, end = _window(win, spec)
    head, _, args_text = body.partition(":")
    args = args_text.split(":") if args_text else []
    if kind in VALUE_KINDS:
        msg_name, dot, sig_name = head.partition(".")
        msg = _message(msg_name, messages, spec)
        if not dot or not sig_name:
            raise FaultSpecError(f"--fault {spec!r}: {kind} needs MSG.SIGNAL")
        signal = _signal(sig_name, msg, signals, spec)
        wanted = {"stuck": (0, 0), "spike": (1, 2)}.get(kind, (1, 1))
        if not wanted[0] <= len(args) <= wanted[1]:
            what = "no value" if kind == "stuck" else "a value" if wanted == (1, 1) else "X[:PERIOD_S]"
            raise FaultSpecError(f"--fault {spec!r}: {kind} takes {what} before the window")
        value = _number(args[0], "sigma" if kind == "noise" else "amount", spec) if args else 0.0
        if kind == "noise" and not value > 0.0:
            raise FaultSpecError(f"--fault {spec!r}: sigma must be positive")
        period = 0.0
        if kind == "spike":
            period = _number(args[1], "period", spec) if len(args) == 2 else DEFAULT_SPIKE_PERIOD_S
            if not period > 0.0:
                raise FaultSpecError(f"--fault {spec!r}: the spike's period must be positive")
        return Fault(kind, msg, value, start, end, spec, signal, period)
    msg = _message(head, messages, spec)
    if kind != "spoof":
        if args:
            raise FaultSpecError(f"--fault {spec!r}: unexpected {args_text!r}")
        return Fault(kind, msg, 0.0, start, end, spec)
    if not args:
        raise FaultSpecError(f"--fault {spec!r}: missing rate")
    rate = _number(args[0], "rate", spec)
    if not 0.0 < rate <= MAX_SPOOF_RATE:
        raise FaultSpecError(f"--fault {spec!r}: rate must lie in (0, {MAX_SPOOF_RATE:g}]")
    tracked = False
    scale: list[tuple[str, float]] = []
    for arg in args[1:]:
        if arg == "tracked" and not tracked:
            tracked = True
            continue
        name, eq, factor = arg.partition("=")
        if not eq:
            raise FaultSpecError(f"--fault {spec!r}: {arg!r} is neither 'tracked' nor SIGNAL=FACTOR")
        scale.append((_signal(name, msg, signals, spec), _number(factor, "factor", spec)))
    return Fault(kind, msg, rate, start, end, spec, tracked=tracked, scale=tuple(scale))


def parse_fault(
    spec: str, messages: Sequence[str], signals: Mapping[str, Sequence[str]] | None = None
) -> Fault:
    """Parse one `--fault` specification; `messages` are the names MSG may take, `signals` the
    names SIGNAL may take per message (default `vcan_sim.frames.ECU_SIGNALS`)."""
    text = spec.strip()
    kind, _, rest = text.partition(":")
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    if not rest:
        raise FaultSpecError(f"--fault {spec!r}: missing arguments")
    if kind in VALUE_KINDS or kind in STREAM_KINDS:
        return _campaign_fault(kind, rest, messages, ECU_SIGNALS if signals is None else signals, spec)
    start, end = 0.0, math.inf
    if kind == "flood":
        value_text, _, win = rest.partition("@")
        if win:
            start, end = _window(win, spec)
        load = _number(value_text, "load", spec)
        if not 0.0 < load <= 1.0:
            raise FaultSpecError(f"--fault {spec!r}: load must lie in (0, 1]")
        return Fault(kind, "", load, start, end, spec)
    msg, _, arg = rest.partition(":")
    _message(msg, messages, spec)
    if not arg:
        raise FaultSpecError(f"--fault {spec!r}: missing {'window' if kind in _WINDOW_KINDS else 'value'}")
    if kind in _WINDOW_KINDS:
        win_text, _, extra = arg.partition(":")
        start, end = _window(win_text, spec)
        value = 0.0
        if kind == "length":
            value = 7.0
            if extra:
                value = _number(extra, "DLC", spec)
                if value != int(value) or not 0 <= value <= 7:
                    raise FaultSpecError(f"--fault {spec!r}: DLC must be an integer 0..7")
        elif extra:
            raise FaultSpecError(f"--fault {spec!r}: unexpected {extra!r}")
        return Fault(kind, msg, value, start, end, spec)
    value_text, _, win = arg.partition("@")
    if win:
        start, end = _window(win, spec)
    value = _number(value_text, "probability" if kind == "drop" else "delay", spec)
    if kind == "drop" and not 0.0 <= value <= 1.0:
        raise FaultSpecError(f"--fault {spec!r}: probability must lie in [0, 1]")
    if kind == "delay" and not 0.0 < value <= 1.0:
        raise FaultSpecError(f"--fault {spec!r}: delay must lie in (0, 1] s")
    return Fault(kind, msg, value, start, end, spec)


def parse_faults(
    specs: list[str], messages: Sequence[str], signals: Mapping[str, Sequence[str]] | None = None
) -> tuple[Fault, ...]:
    """Parse every specification; FaultSpecError on the first that does not parse."""
    return tuple(parse_fault(s, messages, signals) for s in specs)
