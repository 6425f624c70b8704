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

MSG is one of the frames the simulator plays (ENG_1, ENG_2, MOT_1, TCU_1, ABS_1, HCU_1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

KINDS = ("drop", "delay", "checksum", "counter-stuck", "counter-skip", "length", "silent", "flood")
_WINDOW_KINDS = ("checksum", "counter-stuck", "counter-skip", "length", "silent")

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
        value: probability (drop), seconds (delay), total bus load fraction (flood), DLC (length);
            0.0 for the others.
        start_s, end_s: the active window [start_s, end_s), s (the whole run when not given).
        spec: the text it was parsed from.
    """

    kind: str
    message: str
    value: float
    start_s: float
    end_s: float
    spec: str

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


def parse_fault(spec: str, messages: tuple[str, ...]) -> Fault:
    """Parse one `--fault` specification; `messages` are the names MSG may take."""
    text = spec.strip()
    kind, _, rest = text.partition(":")
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    if not rest:
        raise FaultSpecError(f"--fault {spec!r}: missing arguments")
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
    if msg not in messages:
        raise FaultSpecError(f"--fault {spec!r}: unknown message {msg!r} (one of {', '.join(messages)})")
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


def parse_faults(specs: list[str], messages: tuple[str, ...]) -> tuple[Fault, ...]:
    """Parse every specification; FaultSpecError on the first that does not parse."""
    return tuple(parse_fault(s, messages) for s in specs)
