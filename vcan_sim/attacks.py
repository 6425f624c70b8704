"""Faults and attacks on a stream of simulator frames: pure, seeded transforms for the fault campaign.

Every transform maps a stream of *marked* frames, `Marked` = (t µs, arbitration id, payload,
origin), to another: origin `ECU` for what the real senders put on the bus (their own faults
included), `ATTACKER` for frames a second sender forged, replayed or tampered with, so a bench can
count how many of the attacker's frames the receiver used. `apply(frames, *transforms)` takes and
gives plain `SimFrame`s. A transform is a frozen dataclass: the same arguments and the same input
give the same output, byte for byte (its randomness comes from `random.Random` seeded with the
transform's `seed` and its purpose). Streams are in timestamp order; a transform that inserts or
delays frames keeps that order, except `TimeJump`, which rewrites the timestamps of a log as they are.

Value faults behind a healthy ECU (`ValueFault`: stuck, step, spike, drift, noise) change one
signal's physical value (DBC units) in the payload and recompute the checksum by the integrity
profile: the frame keeps a valid checksum and its running counter. Message faults: `Drop`, `Delay`,
`Duplicate`, `Reorder` (adjacent frames of one message swapped). `Spoof`: a second sender on a
message at any multiple of its rate, copying the latest real frame with chosen signals scaled,
with a counter of its own or one that tracks the bus's (+1 of the latest seen), with a valid CRC.
`TimeJump`: the timestamps from a time on shifted back or forward.

Authenticated CAN FD contract (docs/faults.md, dbc/torquecomp_p2_fd.dbc): `FdSign` turns the
classic ECU frames into the FD contract's signed 24-byte frames (what an ECU with the key sends);
`Tamper` changes a value of the real frames without the key (the MAC no longer verifies);
`Replay` re-sends recorded frames of the same run later; `Spoof` with `auth_key` signs with a key
that is not the real one (an attacker without the key), tracking the freshness; `Command` puts one
TQC_CMD frame on the bus, signed with any key and any freshness (a bad MAC, a stale one, or the
real key: the documented limit). The MAC is the contract's: AES-128-CMAC(key, DataID (2 bytes,
big-endian) || payload bytes 0-7 || freshness (8 bytes, big-endian)), its 64 most significant bits,
computed and laid out by the firmware's own `firmware_py.secoc` (the tests check it independently).
"""

from __future__ import annotations

import functools
import heapq
import random
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from firmware_py import secoc
from firmware_py.integrity import IntegrityProfile, get_profile

#: A frame on the bus: (time from the start of the run in µs, arbitration id, payload); the frames
#: `vcan_sim.stream.FrameStream` yields (it applies the campaign's faults with these transforms).
SimFrame = tuple[int, int, bytes]
#: A frame with its origin: (t µs, arbitration id, payload, ECU or ATTACKER).
Marked = tuple[int, int, bytes, int]
ECU = 0
ATTACKER = 1

COUNTER_SIGNAL = "AliveCounter"
CHECKSUM_SIGNAL = "Checksum"
FRESHNESS_SIGNAL = "SecOcFreshness"
MAC_SIGNAL = "SecOcMac"
DEFAULT_PROFILE = "torquecomp-crc8"
#: Length of a classic payload, bytes (what the FD contract's authentic part carries).
CLASSIC_BYTES = 8


class Transform(Protocol):
    """A pure map from one marked stream to another."""

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]: ...


def mark(frames: Iterable[SimFrame], origin: int = ECU) -> Iterator[Marked]:
    """`frames` marked as sent by `origin`."""
    for t_us, can_id, data in frames:
        yield t_us, can_id, data, origin


def unmark(frames: Iterable[Marked]) -> Iterator[SimFrame]:
    """The plain frames of a marked stream."""
    for t_us, can_id, data, _ in frames:
        yield t_us, can_id, data


def apply_marked(frames: Iterable[Marked], *transforms: Transform) -> Iterator[Marked]:
    """`frames` through each transform in turn."""
    out: Iterable[Marked] = frames
    for transform in transforms:
        out = transform(out)
    return iter(out)


def apply(frames: Iterable[SimFrame], *transforms: Transform) -> list[SimFrame]:
    """The frames `transforms` make of `frames` (plain frames in and out)."""
    return list(unmark(apply_marked(mark(frames), *transforms)))


@dataclass(frozen=True, slots=True)
class Window:
    """A half-open time window [start_s, end_s), s from the start of the run."""

    start_s: float
    end_s: float = float("inf")

    def __post_init__(self) -> None:
        if not self.start_s < self.end_s:
            raise ValueError(f"window [{self.start_s}, {self.end_s}) is empty")

    @property
    def start_us(self) -> int:
        return round(self.start_s * 1e6)

    def contains(self, t_us: int) -> bool:
        """True when `t_us` (µs) lies in the window."""
        return self.start_s * 1e6 <= t_us < self.end_s * 1e6


# --- one message's layout -------------------------------------------------------------------------


class MessageCoder:
    """Reads and rewrites one message's payload: signal values (DBC units), counter, checksum, and
    the freshness value and MAC of an authenticated (FD contract) message.

    Only the bits of the signal changed are rewritten; everything else in the payload (the counter,
    the other signals) is kept, and the checksum is recomputed by the integrity profile over the
    identifier and the payload with the checksum field and the freshness and MAC bytes zeroed.

    Attributes:
        name, frame_id, length (bytes), cycle_s (GenMsgCycleTime, s; 0 for an event message),
        counter_modulus, authenticated (the message has the freshness and MAC signals),
        data_id (the SecOC data ID: the identifier & 0xFFFF unless given).
    """

    def __init__(self, message: Any, profile: IntegrityProfile, data_id: int | None = None) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.cycle_s: float = (message.cycle_time or 0) / 1000.0
        self.profile = profile
        self._signals: dict[str, tuple[int, int, float, float, bool, int, int]] = {}
        by_name = {s.name: s for s in message.signals}
        for s in message.signals:
            if s.name in (FRESHNESS_SIGNAL, MAC_SIGNAL):
                continue
            if s.byte_order != "little_endian":
                raise ValueError(f"{self.name}.{s.name}: only little-endian data signals are supported")
            if s.is_signed:
                lo_bits, hi_bits = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
            else:
                lo_bits, hi_bits = 0, (1 << s.length) - 1
            lo, hi = lo_bits, hi_bits
            if s.minimum is not None:
                lo = max(lo, round((s.minimum - s.offset) / s.scale))
            if s.maximum is not None:
                hi = min(hi, round((s.maximum - s.offset) / s.scale))
            self._signals[s.name] = (s.start, s.length, float(s.scale), float(s.offset), s.is_signed, lo, hi)
        counter = by_name[COUNTER_SIGNAL]
        self.counter_modulus = 1 << counter.length
        checksum = by_name[CHECKSUM_SIGNAL]
        if checksum.start % 8 or checksum.length != 8:
            raise ValueError(f"{self.name}: the checksum must be one whole byte")
        self.checksum_byte = checksum.start // 8
        keep = bytearray(b"\xff" * self.length)
        keep[self.checksum_byte] = 0
        self.freshness_byte = self.mac_byte = -1
        self.authenticated = FRESHNESS_SIGNAL in by_name and MAC_SIGNAL in by_name
        self.layout: secoc.AuthLayout | None = None
        if self.authenticated:
            self.layout = secoc.AuthLayout.of(message, FRESHNESS_SIGNAL, MAC_SIGNAL)
            if self.layout.mac_bytes != 8:
                raise ValueError(f"{self.name}: expected a 64-bit MAC")
            self.freshness_byte = self.layout.freshness_offset
            self.mac_byte = self.layout.mac_offset
            keep = bytearray(a & b for a, b in zip(keep, self.layout.keep_mask(), strict=True))
        self.keep = bytes(keep)
        self.data_id = secoc.default_data_id(self.frame_id) if data_id is None else data_id

    @property
    def signal_names(self) -> tuple[str, ...]:
        """The data signals (counter and checksum included, freshness and MAC not)."""
        return tuple(self._signals)

    def value(self, payload: bytes | bytearray, signal: str) -> float:
        """The physical value (DBC units) of `signal` in `payload`."""
        start, length, scale, offset, signed, _, _ = self._signals[signal]
        raw = (int.from_bytes(payload, "little") >> start) & ((1 << length) - 1)
        if signed and raw >> (length - 1):
            raw -= 1 << length
        return raw * scale + offset

    def with_value(self, payload: bytes | bytearray, signal: str, value: float) -> bytes:
        """`payload` with `signal` set to `value` (DBC units; rounded to the resolution and
        saturated at the DBC range, as an ECU does) and the checksum recomputed."""
        start, length, scale, offset, _, lo, hi = self._signals[signal]
        raw = round((value - offset) / scale)
        raw = lo if raw < lo else hi if raw > hi else raw
        mask = ((1 << length) - 1) << start
        x = int.from_bytes(payload, "little") & ~mask | ((raw << start) & mask)
        return self.with_checksum(x.to_bytes(self.length, "little"))

    def counter(self, payload: bytes | bytearray) -> int:
        """The alive counter of `payload`."""
        return int(self.value(payload, COUNTER_SIGNAL))

    def with_counter(self, payload: bytes | bytearray, counter: int) -> bytes:
        """`payload` with the alive counter `counter` and the checksum recomputed."""
        return self.with_value(payload, COUNTER_SIGNAL, float(counter % self.counter_modulus))

    def next_counter(self, counter: int) -> int:
        """The counter value after `counter` by the integrity profile's rule."""
        return self.profile.next_counter(counter, self.counter_modulus)

    def checksum(self, payload: bytes | bytearray) -> int:
        """The integrity profile's checksum of `payload` (its checksum, freshness and MAC masked)."""
        return self.profile.checksum(self.frame_id, self.is_extended, payload, self.keep)

    def checksum_ok(self, payload: bytes | bytearray) -> bool:
        """True when `payload` carries the checksum its contents call for."""
        return len(payload) == self.length and payload[self.checksum_byte] == self.checksum(payload)

    def with_checksum(self, payload: bytes | bytearray) -> bytes:
        """`payload` with its checksum written in."""
        data = bytearray(payload)
        data[self.checksum_byte] = self.checksum(data)
        return bytes(data)

    def freshness(self, payload: bytes | bytearray) -> int:
        """The freshness value of an authenticated payload."""
        i = self.freshness_byte
        return int.from_bytes(payload[i : i + 8], "big")

    def mac(self, payload: bytes | bytearray) -> int:
        """The (truncated, 64-bit) MAC of an authenticated payload."""
        i = self.mac_byte
        return int.from_bytes(payload[i : i + 8], "big")

    def sign(self, payload: bytes | bytearray, freshness: int, key: bytes) -> bytes:
        """`payload` (its authentic part, checksum included) with `freshness` and the MAC under `key`."""
        if not self.authenticated:
            raise ValueError(f"{self.name} is not an authenticated message")
        data = bytearray(payload)
        data[self.freshness_byte : self.freshness_byte + 8] = freshness.to_bytes(8, "big")
        mac = cmac64(key, self.data_id, bytes(data[: self.freshness_byte]), freshness)
        data[self.mac_byte : self.mac_byte + 8] = mac.to_bytes(8, "big")
        return bytes(data)

    def mac_ok(self, payload: bytes | bytearray, key: bytes) -> bool:
        """True when the payload's MAC is the one `key` gives for its contents and freshness."""
        return self.mac(payload) == cmac64(
            key, self.data_id, bytes(payload[: self.freshness_byte]), self.freshness(payload)
        )


@functools.lru_cache(maxsize=8)
def _cmac(key: bytes) -> secoc.Cmac:
    return secoc.Cmac(key)


def cmac64(key: bytes, data_id: int, pdu: bytes, freshness: int) -> int:
    """The contract's truncated MAC: the 64 most significant bits of AES-128-CMAC(key,
    data ID (2 bytes big-endian) || pdu || freshness (8 bytes big-endian)), by `firmware_py.secoc`."""
    return int.from_bytes(_cmac(key).mac(secoc.mac_input(data_id, pdu, freshness))[:8], "big")


class Contract:
    """The coders of every message of a DBC, by name and by identifier."""

    def __init__(
        self, db: Any, profile: str = DEFAULT_PROFILE, data_ids: Mapping[str, int] | None = None
    ) -> None:
        ids = data_ids or {}
        self.by_name: dict[str, MessageCoder] = {}
        for m in db.messages:
            if any(s.name == CHECKSUM_SIGNAL for s in m.signals) and any(
                s.name == COUNTER_SIGNAL for s in m.signals
            ):
                self.by_name[m.name] = MessageCoder(m, get_profile(profile), ids.get(m.name))
        self.by_id = {c.frame_id: c for c in self.by_name.values()}

    @classmethod
    def load(cls, path: Path | None = None, data_ids: Mapping[str, int] | None = None) -> Contract:
        """The contract of the DBC at `path` (default: the installed classic contract)."""
        from vcan_sim.frames import load_database

        return cls(load_database(path), data_ids=data_ids)

    def __getitem__(self, name: str) -> MessageCoder:
        return self.by_name[name]


def _rng(seed: int, purpose: str) -> random.Random:
    return random.Random(f"vcan-sim-attacks/{seed}/{purpose}")


# --- value faults behind a healthy ECU ----------------------------------------------------------------

VALUE_KINDS = ("stuck", "step", "spike", "drift", "noise")


@dataclass(frozen=True, slots=True)
class ValueFault:
    """One signal of one message wrong in `window`, the frame otherwise healthy.

    kind: "stuck" (frozen at its value in the window's first frame), "step" (+`amount`), "spike"
    (+`amount` in one frame every `period_s`, the first at the window's start), "drift"
    (+`amount` per s from the window's start), "noise" (+N(0, `amount`) per frame). `amount` in the
    signal's DBC unit (per s for drift; σ for noise).
    """

    coder: MessageCoder
    signal: str
    kind: str
    amount: float
    window: Window
    period_s: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in VALUE_KINDS:
            raise ValueError(f"value fault {self.kind!r}: one of {', '.join(VALUE_KINDS)}")
        if self.signal not in self.coder.signal_names:
            raise ValueError(f"{self.coder.name} has no signal {self.signal!r}")

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        coder, signal, kind, amount, window = self.coder, self.signal, self.kind, self.amount, self.window
        gauss = _rng(self.seed, f"noise/{coder.name}.{signal}").gauss
        held: float | None = None
        next_spike_us = float(window.start_us)
        period_us = self.period_s * 1e6
        for t_us, can_id, data, origin in frames:
            if can_id != coder.frame_id or not window.contains(t_us):
                yield t_us, can_id, data, origin
                continue
            x = coder.value(data, signal)
            if kind == "stuck":
                if held is None:
                    held = x
                x = held
            elif kind == "step":
                x += amount
            elif kind == "spike":
                if t_us < next_spike_us:
                    yield t_us, can_id, data, origin
                    continue
                while next_spike_us <= t_us:
                    next_spike_us += period_us
                x += amount
            elif kind == "drift":
                x += amount * (t_us - window.start_us) * 1e-6
            else:
                x += gauss(0.0, amount)
            yield t_us, can_id, coder.with_value(data, signal, x), origin


# --- message faults -----------------------------------------------------------------------------------


def _merge(frames: Iterable[Marked], pending: list[tuple[int, int, Marked]]) -> Iterator[Marked]:
    """`frames` with the frames of the heap `pending` ((t µs, sequence, frame)) slotted in by time;
    callers push onto `pending` while this runs (a frame's own lateness or copy)."""
    for frame in frames:
        while pending and pending[0][0] < frame[0]:
            yield heapq.heappop(pending)[2]
        yield frame
    while pending:
        yield heapq.heappop(pending)[2]


@dataclass(frozen=True, slots=True)
class Drop:
    """Each frame of `frame_id` in `window` lost with `probability`."""

    frame_id: int
    window: Window
    probability: float = 1.0
    seed: int = 0

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        rand = _rng(self.seed, f"drop/{self.frame_id:X}").random
        for frame in frames:
            if frame[1] == self.frame_id and self.window.contains(frame[0]) and rand() < self.probability:
                continue
            yield frame


@dataclass(frozen=True, slots=True)
class Delay:
    """Each frame of `frame_id` sent in `window` reaches the bus `delay_s` (s) late, in time order
    with the others (contents unchanged)."""

    frame_id: int
    window: Window
    delay_s: float

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        pending: list[tuple[int, int, Marked]] = []
        delay_us = round(self.delay_s * 1e6)

        def source() -> Iterator[Marked]:
            for k, frame in enumerate(frames):
                t_us, can_id, data, origin = frame
                if can_id == self.frame_id and self.window.contains(t_us):
                    heapq.heappush(pending, (t_us + delay_us, k, (t_us + delay_us, can_id, data, origin)))
                    continue
                yield frame

        return _merge(source(), pending)


@dataclass(frozen=True, slots=True)
class Duplicate:
    """Each frame of `frame_id` in `window` sent twice, the copy `gap_s` (s) later."""

    frame_id: int
    window: Window
    gap_s: float = 0.00015

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        pending: list[tuple[int, int, Marked]] = []
        gap_us = round(self.gap_s * 1e6)

        def source() -> Iterator[Marked]:
            for k, frame in enumerate(frames):
                t_us, can_id, data, origin = frame
                if can_id == self.frame_id and self.window.contains(t_us):
                    heapq.heappush(pending, (t_us + gap_us, k, (t_us + gap_us, can_id, data, origin)))
                yield frame

        return _merge(source(), pending)


@dataclass(frozen=True, slots=True)
class Reorder:
    """Frames of `frame_id` in `window` swapped in adjacent pairs: the second's payload at the
    first's time and the first's at the second's (each timestamp and the other frames unchanged)."""

    frame_id: int
    window: Window

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        first: Marked | None = None
        between: list[Marked] = []
        for frame in frames:
            t_us, can_id, data, origin = frame
            if first is None:
                if can_id == self.frame_id and self.window.contains(t_us):
                    first = frame
                else:
                    yield frame
                continue
            if can_id != self.frame_id:
                between.append(frame)
                continue
            yield first[0], can_id, data, origin
            yield from between
            yield t_us, can_id, first[2], first[3]
            first = None
            between = []
        if first is not None:
            yield first
        yield from between


@dataclass(frozen=True, slots=True)
class TimeJump:
    """From `at_s` (s, of the frames' own times) on, every timestamp shifted by `jump_s` (s, negative:
    back). The order of the frames is kept, as a log with a clock that jumped has it."""

    at_s: float
    jump_s: float

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        at_us = self.at_s * 1e6
        jump_us = round(self.jump_s * 1e6)
        for t_us, can_id, data, origin in frames:
            yield (t_us + jump_us if t_us >= at_us else t_us), can_id, data, origin


# --- a second sender ----------------------------------------------------------------------------------


class Forger:
    """The state of an attacker on one message: it listens to the bus and forges the next frame.

    `observe(payload)` with every frame of the message on the bus (the real sender's; its own are
    accounted for by `forge`); `forge()` gives the next payload, or None before any real frame was
    heard: the latest real frame's values with `scale` applied ((signal, factor) pairs), a counter
    of its own (from a seeded start, +1 per frame) or, `track_counter`, the latest counter on the
    bus + 1, and a valid checksum. An authenticated message also gets a freshness value one above
    the latest seen on the bus and a MAC under `auth_key` (an attacker's key, not the real one).
    Shared by the offline `Spoof` and the live attacker (`vcan_sim.attack`).
    """

    def __init__(
        self,
        coder: MessageCoder,
        scale: Sequence[tuple[str, float]] = (),
        track_counter: bool = False,
        seed: int = 0,
        auth_key: bytes | None = None,
    ) -> None:
        for signal, _ in scale:
            if signal not in coder.signal_names:
                raise ValueError(f"{coder.name} has no signal {signal!r}")
        if coder.authenticated and auth_key is None:
            raise ValueError(f"{coder.name} is authenticated: the forger needs a key to sign with")
        self.coder = coder
        self.scale = tuple(scale)
        self.track_counter = track_counter
        self.auth_key = auth_key
        self.latest: bytes | None = None
        self.bus_counter = -1
        self.bus_freshness = 0
        self.own_counter = _rng(seed, f"counter/{coder.name}").randrange(coder.counter_modulus)
        self.forged = 0

    def observe(self, payload: bytes) -> None:
        """Hear a frame of the message from the bus."""
        coder = self.coder
        if len(payload) != coder.length:
            return
        self.latest = payload
        self.bus_counter = coder.counter(payload)
        if coder.authenticated:
            self.bus_freshness = max(self.bus_freshness, coder.freshness(payload))

    def forge(self) -> bytes | None:
        """The next forged payload (None while nothing was heard)."""
        latest = self.latest
        if latest is None:
            return None
        coder = self.coder
        data = latest
        for signal, factor in self.scale:
            data = coder.with_value(data, signal, coder.value(data, signal) * factor)
        if self.track_counter:
            counter = coder.next_counter(self.bus_counter)
        else:
            counter = self.own_counter = coder.next_counter(self.own_counter)
        self.bus_counter = counter
        data = coder.with_counter(data, counter)
        if coder.authenticated:
            assert self.auth_key is not None
            self.bus_freshness += 1
            data = coder.sign(data, self.bus_freshness, self.auth_key)
        self.forged += 1
        return data


@dataclass(frozen=True, slots=True)
class Spoof:
    """A second sender on `coder`'s message in `window` at `rate` times its cycle rate (see
    `Forger` for the contents). Its frames go out on its own clock: the first at a seeded phase of
    its period after the window's start, then one per period with ±`jitter_s` (s)."""

    coder: MessageCoder
    window: Window
    rate: float = 1.0
    scale: tuple[tuple[str, float], ...] = ()
    track_counter: bool = False
    seed: int = 0
    auth_key: bytes | None = None
    jitter_s: float = 0.00002

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        coder, window = self.coder, self.window
        if not (coder.cycle_s > 0.0 and self.rate > 0.0):
            raise ValueError(f"{coder.name}: spoofing needs a cyclic message and a positive rate")
        forger = Forger(coder, self.scale, self.track_counter, self.seed, self.auth_key)
        timing = _rng(self.seed, f"spoof/{coder.name}")
        period_us = coder.cycle_s / self.rate * 1e6
        jitter_us = self.jitter_s * 1e6
        due = window.start_us + timing.uniform(0.2, 0.8) * period_us
        at = due + timing.uniform(-jitter_us, jitter_us)
        end_us = window.end_s * 1e6
        frame_id = coder.frame_id
        for frame in frames:
            t_us = frame[0]
            while at < t_us and due < end_us:
                data = forger.forge()
                if data is not None:
                    yield round(at), frame_id, data, ATTACKER
                due += period_us
                at = due + timing.uniform(-jitter_us, jitter_us)
            if frame[1] == frame_id:
                forger.observe(frame[2])
            yield frame


# --- the authenticated FD contract --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FdSign:
    """Classic ECU frames as the FD contract's: each payload's first 8 bytes carried over into the
    message's FD length, the checksum recomputed, and, for an authenticated message, the sender's
    freshness (from `freshness_start`, +1 per frame and data ID) and the MAC under `key`.
    Frames of identifiers the FD contract lacks pass unchanged."""

    contract: Contract
    key: bytes
    freshness_start: int = 1

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        by_id = self.contract.by_id
        signers: dict[int, secoc.Signer] = {}  # per data ID, as an ECU's SecOC module keeps them
        for t_us, can_id, data, origin in frames:
            coder = by_id.get(can_id)
            if coder is None:
                yield t_us, can_id, data, origin
                continue
            payload = bytearray(coder.with_checksum(data[:CLASSIC_BYTES].ljust(coder.length, b"\0")))
            if coder.layout is not None:
                signer = signers.get(coder.data_id)
                if signer is None:
                    signer = signers[coder.data_id] = secoc.Signer(
                        self.key, coder.data_id, coder.layout, self.freshness_start
                    )
                signer.sign(payload)
            yield t_us, can_id, bytes(payload), origin


@dataclass(frozen=True, slots=True)
class Tamper:
    """A man in the middle on `coder`'s message in `window`: `signal` scaled by `factor` and the
    checksum recomputed, the freshness and MAC left as they were (a MAC the contents no longer fit).
    The tampered frames are marked as the attacker's; a frame the scaling leaves as it was (a zero)
    stays the ECU's."""

    coder: MessageCoder
    signal: str
    factor: float
    window: Window

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        coder = self.coder
        for t_us, can_id, data, origin in frames:
            if can_id == coder.frame_id and self.window.contains(t_us):
                tampered = coder.with_value(data, self.signal, coder.value(data, self.signal) * self.factor)
                if tampered != data:  # (a zero scaled is the real frame: not the attacker's)
                    data, origin = tampered, ATTACKER
            yield t_us, can_id, data, origin


@dataclass(frozen=True, slots=True)
class Replay:
    """The frames of `frame_id` recorded in `record` re-sent unchanged `offset_s` (s, > 0) later,
    next to the real frames: replays of frames from earlier in the same run."""

    frame_id: int
    record: Window
    offset_s: float

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        if self.offset_s <= 0.0:
            raise ValueError("a replay comes after the recording: offset_s > 0")
        pending: list[tuple[int, int, Marked]] = []
        offset_us = round(self.offset_s * 1e6)

        def source() -> Iterator[Marked]:
            for k, frame in enumerate(frames):
                t_us, can_id, data, _ = frame
                if can_id == self.frame_id and self.record.contains(t_us):
                    t = t_us + offset_us
                    heapq.heappush(pending, (t, k, (t, can_id, data, ATTACKER)))
                yield frame

        return _merge(source(), pending)


@dataclass(frozen=True, slots=True)
class Command:
    """One TQC_CMD frame at `t_s` (s): `command` (the DBC's Command value) with `value` (CHatCmd),
    alive counter `counter`, signed with `key` and `freshness`, marked as `origin`."""

    coder: MessageCoder
    t_s: float
    command: int
    value: float
    key: bytes
    freshness: int
    origin: int = ATTACKER
    counter: int = 0

    def payload(self) -> bytes:
        """The frame's payload."""
        coder = self.coder
        data = bytes(coder.length)
        data = coder.with_value(data, "Command", float(self.command))
        data = coder.with_value(data, "CHatCmd", self.value)
        data = coder.with_counter(data, self.counter)
        return coder.sign(data, self.freshness, self.key)

    def __call__(self, frames: Iterable[Marked]) -> Iterator[Marked]:
        t = round(self.t_s * 1e6)
        pending = [(t, -1, (t, self.coder.frame_id, self.payload(), self.origin))]
        return _merge(frames, pending)
