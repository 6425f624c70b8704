"""Decoding a log's frames with any DBC, signal by signal, as `cantools decode` does.

This is the human's view of a bus (`torquecomp dbc decode LOG --dbc FILE [--signals NAME ...]`),
not the estimator's: it decodes every message the DBC defines through cantools, in the DBC's own
units. Where a configuration is given, the messages its mapping reads are also run through the
codec (`FrameCodec.decode`, the one place of the validity checks), and each such frame carries
the codec's verdict: accepted, or the first check it failed (`REJECTION_REASONS`).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from .codec import REJECTION_REASONS, FrameCodec
from .errors import ConfigError
from .layout import BitField, key_of

#: The verdict of a frame no configured check applies to.
UNCHECKED = "unchecked"
#: The verdict of a frame the codec accepted.
ACCEPTED = "accepted"


@dataclass(slots=True)
class DecodedFrame:
    """One frame decoded: receive time (s, the log's clock), the frame, the message's name, its
    signals' values (chosen signals only; DBC units), and the codec's verdict (`ACCEPTED`, a
    rejection reason, or `UNCHECKED`); `error` is cantools' complaint when it could not decode."""

    t_s: float
    arbitration_id: int
    is_extended: bool
    data: bytes
    message: str
    signals: dict[str, Any]
    units: dict[str, str]
    verdict: str
    error: str = ""


@dataclass(slots=True)
class DecodeCounts:
    """What decoding a log met: frames decoded, with an ID the DBC lacks, that cantools could not
    decode, and the codec's verdicts (by `ACCEPTED` and rejection reason)."""

    decoded: int = 0
    unknown_id: int = 0
    undecodable: int = 0
    verdicts: dict[str, int] = field(default_factory=dict)


class SignalDecoder:
    """Decodes frames with `dbc` (a cantools database), only `signals` when given.

    `signals`: names of signals, ``SIGNAL`` (every message that has one of that name) or
    ``MESSAGE.SIGNAL``; a frame of a message with none of them is not decoded. `codec`: the
    configured codec whose messages get its validity checks (None: no checks), its timeouts
    checked every `period_s` of log time as the loop checks them. `choices`: enumerated values
    as their names (False: as numbers).
    """

    def __init__(
        self,
        dbc: Any,
        signals: Sequence[str] = (),
        codec: FrameCodec | None = None,
        choices: bool = True,
        period_s: float = 0.01,
    ) -> None:
        self.codec = codec
        self.choices = choices
        self.counts = DecodeCounts()
        self.messages: dict[int, Any] = {key_of(m.frame_id, m.is_extended_frame): m for m in dbc.messages}
        self.chosen: dict[int, tuple[str, ...]] = {}
        if signals:
            self.chosen = self._choose(dbc, signals)
        self._period_s = period_s
        self._next_check_s = float("-inf")

    @staticmethod
    def _choose(dbc: Any, names: Sequence[str]) -> dict[int, tuple[str, ...]]:
        chosen: dict[int, list[str]] = {}
        for name in names:
            message_name, _, signal_name = name.rpartition(".")
            found = False
            for message in dbc.messages:
                if message_name and message.name != message_name:
                    continue
                if any(s.name == signal_name for s in message.signals):
                    key = key_of(message.frame_id, message.is_extended_frame)
                    if signal_name not in chosen.setdefault(key, []):
                        chosen[key].append(signal_name)
                    found = True
            if not found:
                raise ConfigError(
                    "--signals", "", repr(name), "a signal the DBC defines (SIGNAL or MESSAGE.SIGNAL)"
                )
        return {key: tuple(names) for key, names in chosen.items()}

    def decode(self, t_s: float, key: int, data: bytes) -> DecodedFrame | None:
        """The frame decoded, or None when the DBC lacks its ID or it holds no chosen signal."""
        message = self.messages.get(key)
        if message is None:
            self.counts.unknown_id += 1
            return None
        if self.chosen and key not in self.chosen:
            return None
        verdict = self._verdict(t_s, key, data)
        self.counts.verdicts[verdict] = self.counts.verdicts.get(verdict, 0) + 1
        frame = DecodedFrame(
            t_s, message.frame_id, bool(message.is_extended_frame), data, message.name, {}, {}, verdict
        )
        try:
            values = message.decode(data, decode_choices=self.choices, allow_truncated=True)
        except Exception as exc:  # cantools raises several types for a payload it cannot decode
            if len(data) < message.length:
                self.counts.undecodable += 1
                frame.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                return frame
            # overlapping signals (a lenient DBC) defeat cantools' message codec: one by one
            values = self._decode_each(message, data)
        names = self.chosen.get(key) or tuple(values)
        frame.signals = {name: values[name] for name in names if name in values}
        frame.units = {s.name: s.unit or "" for s in message.signals if s.name in frame.signals}
        self.counts.decoded += 1
        return frame

    def _decode_each(self, message: Any, data: bytes) -> dict[str, Any]:
        """Every signal of `message` decoded on its own (raw bits, sign, scale, offset, choices)."""
        payload = data[: message.length]
        le, be = int.from_bytes(payload, "little"), int.from_bytes(payload, "big")
        values: dict[str, Any] = {}
        for signal in message.signals:
            bits = BitField.of(signal, len(payload))
            raw = bits.extract(le, be)
            if bits.is_float:
                fmt = "<f" if bits.length == 32 else "<d"
                raw_value: float = struct.unpack(fmt, raw.to_bytes(bits.length // 8, "little"))[0]
            else:
                raw_value = raw - (1 << bits.length) if bits.signed and raw >> (bits.length - 1) else raw
            choices = signal.choices or {}
            if self.choices and raw_value in choices:
                values[signal.name] = choices[raw_value]
            else:
                values[signal.name] = raw_value * signal.scale + signal.offset
        return values

    def _verdict(self, t_s: float, key: int, data: bytes) -> str:
        codec = self.codec
        if codec is None or key not in codec.rx:
            return UNCHECKED
        if t_s >= self._next_check_s:  # timeouts as the loop checks them, once per period
            codec.check_timeouts(t_s)
            self._next_check_s = t_s + self._period_s
        rx = codec.rx[key]
        before = list(rx.rejected)
        if codec.decode(key, data, t_s):
            return ACCEPTED
        for reason, (old, new) in zip(REJECTION_REASONS, zip(before, rx.rejected, strict=True), strict=True):
            if new != old:
                return reason
        return "rejected"
