"""The simulator's frames in another configured contract: a car's own DBC and its mapping.

`Recoder` decodes each frame the ECUs send in the simulator's contract (the shipped one of its
topology, through the compensator's own codec) and re-encodes what it carries into the messages a
target configuration maps (`[contract.inputs]`), so that a log of a simulated drive reads as that
car's would: its IDs, bit positions, scales, multiplexing and integrity profile.

- A target message is sent at the time of the source frame that supplies most of its inputs (its
  *primary* source; the others' latest values ride with it), 0.13 ms apart when one frame makes
  several, keeping the source's timing; a message configured more than twice as slow as its
  source's mean gap goes out with the first source frame after it is due, on its own cycle time
  (a display message's gear every 100 ms, not with every turbine-speed frame). Its counter
  advances per frame by its profile's rule; its checksum is its profile's.
- An input read as a threshold (`above`) is a reading of a signal another input supplies: nothing
  of its own is sent. A signal only a threshold reads is sent at the value that gives the state.
- A quantity sent as a percentage of a reference (`times`) is sent as its value over
  `reference_torque_nm`, and the reference's message, multiplexed or not, goes out with the
  frames that need it, cycling through its multiplexer values (the reference in its own).
- Signals the target maps to nothing are sent as 0 (raw). A quantity sent as a sum of two
  signals (`plus`) is refused: how to split it is the car's, not the mapping's.

Pure apart from loading the two contracts: the recoding is a function of the frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from firmware_py.codec import FrameCodec
from firmware_py.config import Config
from firmware_py.dbcload import load_dbc
from firmware_py.layout import key_of, unit_to_si
from firmware_py.topology import slot
from vcan_sim.attacks import SimFrame

#: Between two target frames that one source frame makes, s.
FRAME_GAP_S = 0.00013
#: A target message configured this many times slower than its source's mean gap goes out on its
#: own cycle time; the others with every source frame, keeping the source's timing.
_SLOWER = 2.0
#: Weight of a new gap in a source's running mean gap.
_GAP_WEIGHT = 0.05
#: The reference torque a percentage is sent against (`SignalRef.times`), N·m.
DEFAULT_REFERENCE_TORQUE_NM = 300.0


class RecodeError(ValueError):
    """The target mapping asks for what the simulator does not send, or cannot be encoded."""


@dataclass(slots=True)
class _Signal:
    """One target signal and where its value comes from."""

    name: str
    quantity: str  # the `Measurement` attribute of the source's value ("" : a constant)
    per_si: float  # DBC physical value per SI unit (1 / (unit factor × scale))
    offset_si: float  # the mapping's SI offset
    lookup: tuple[float, ...] = ()
    of_reference: bool = False  # `times`: sent as a fraction of the reference torque
    constant: float | None = None  # a fixed physical value (the reference torque)
    above: float | None = None  # a threshold: the state decides above or below it


@dataclass(slots=True)
class _Target:
    """One target message: its signals, integrity and multiplexing."""

    message: Any
    signals: list[_Signal] = field(default_factory=list)
    counter: str = ""
    checksum: str = ""
    rx: Any = None  # the target codec's RxMessage (profile, checksum keep mask)
    sequence: int = -1
    mux_values: tuple[int, ...] = ()
    mux_index: int = 0
    cycle_us: int = 0  # its configured cycle time, µs
    due_us: int = 0  # the earliest time of its next frame, µs
    followers: list[_Target] = field(default_factory=list)  # reference messages sent with it


class Recoder:
    """Re-encodes the simulator's frames (`source`: the configuration of its own contract) into
    `target`'s contract; see the module docstring. RecodeError for a mapping the simulator
    cannot fill."""

    def __init__(
        self,
        source: Config,
        target: Config,
        reference_torque_nm: float = DEFAULT_REFERENCE_TORQUE_NM,
    ) -> None:
        if source.vehicle.topology != target.vehicle.topology:
            raise RecodeError(
                f"{target.source}: a {target.vehicle.topology} car's mapping; the simulator plays a "
                f"{source.vehicle.topology} car here"
            )
        self._decoder = FrameCodec.from_contract(source.contract, source.vehicle)
        self._target_codec = FrameCodec.from_contract(target.contract, target.vehicle)
        self._db = load_dbc(target.contract.dbc, strict=target.contract.dbc_strict)
        self._reference_nm = reference_torque_nm
        #: which source message (codec key) supplies each quantity (`Measurement` attribute)
        self._supplier: dict[str, int] = {}
        for rx in self._decoder.rx.values():
            for f in rx.fields:
                self._supplier.setdefault(f.quantity, rx.key)
        targets = self._targets(target)
        self._by_source = self._schedule(targets, target)

    def _targets(self, config: Config) -> dict[str, _Target]:
        """The target messages and the source of each of their signals."""
        topology = config.vehicle.topology
        vehicle = config.vehicle
        targets: dict[str, _Target] = {}
        supplied: set[tuple[str, str]] = set()
        inputs = config.contract.inputs
        for name, ref in inputs.items():
            message = self._db.get_message_by_name(ref.message)
            if message.name not in targets:
                targets[message.name] = self._target(message, config)
            if ref.above is not None:
                continue  # a reading of a signal another input supplies (or, alone, below)
            if ref.plus:
                raise RecodeError(
                    f"{config.source}: contract.inputs.{name}: a sum (plus) the simulator cannot split"
                )
            supplied.add((message.name, ref.signal))
            quantity = slot(topology, name)
            s = _Signal(
                ref.signal,
                quantity,
                1.0 / (unit_to_si(ref.unit, vehicle) * ref.scale),
                ref.offset,
                tuple(ref.lookup),
                bool(ref.times),
            )
            if name == "engine_torque_reference_nm":
                s.quantity, s.constant = "", self._reference_nm
            elif quantity not in self._supplier:
                raise RecodeError(
                    f"{config.source}: contract.inputs.{name}: the simulator sends no {quantity}"
                )
            elif message.get_signal_by_name(ref.signal).multiplexer_ids:
                raise RecodeError(
                    f"{config.source}: contract.inputs.{name}: a multiplexed signal the simulator would fill"
                )
            targets[message.name].signals.append(s)
        for name, ref in inputs.items():  # thresholds whose signal no other input supplies
            if ref.above is not None and (ref.message, ref.signal) not in supplied:
                per_si = 1.0 / (unit_to_si(ref.unit, vehicle) * ref.scale)
                quantity = slot(topology, name)
                targets[ref.message].signals.append(
                    _Signal(ref.signal, quantity, per_si, ref.offset, above=ref.above)
                )
        return targets

    def _schedule(self, targets: dict[str, _Target], config: Config) -> dict[int, list[_Target]]:
        """Each target message under its primary source; the reference's message as a follower of
        those that need it."""
        by_source: dict[int, list[_Target]] = {}
        host = next((t for t in targets.values() if any(s.constant is not None for s in t.signals)), None)
        for t in targets.values():
            sources = [self._supplier[s.quantity] for s in t.signals if s.quantity]
            if not sources:
                if t is not host:
                    raise RecodeError(
                        f"{config.source}: message {t.message.name}: nothing the simulator sends feeds it"
                    )
                continue
            primary = max(set(sources), key=lambda k: (sources.count(k), -sources.index(k)))
            by_source.setdefault(primary, []).append(t)
            if host is not None and host is not t and any(s.of_reference for s in t.signals):
                t.followers.append(host)
        return by_source

    def _target(self, message: Any, config: Config) -> _Target:
        rule = config.contract.messages.get(message.name)
        t = _Target(message)
        t.rx = self._target_codec.rx.get(key_of(message.frame_id, bool(message.is_extended_frame)))
        if t.rx is not None and t.rx.check_counter:
            t.counter = (rule.counter_signal if rule else "") or config.contract.counter_signal
        if t.rx is not None and t.rx.check_checksum:
            t.checksum = (rule.checksum_signal if rule else "") or config.contract.checksum_signal
        if t.rx is not None:
            t.cycle_us = round(t.rx.cycle_s * 1e6)
        selector = next((s for s in message.signals if s.is_multiplexer), None)
        if selector is not None:
            ids = sorted({i for s in message.signals for i in (s.multiplexer_ids or ())})
            t.mux_values = tuple(ids)
        return t

    def recode(self, frames: Iterable[SimFrame]) -> Iterator[SimFrame]:
        """The target contract's frames for the simulator's `frames` (µs, ID, payload), in time order."""
        decoder = self._decoder
        m = decoder.measurement
        by_source = self._by_source
        last_us: dict[int, int] = {}  # each source's latest frame, µs
        gap_us: dict[int, float] = {}  # and the running mean of its gaps, µs
        for t_us, can_id, data in frames:
            key = key_of(can_id & 0x1FFFFFFF, can_id > 0x7FF)
            if not decoder.decode(key, data, t_us * 1e-6):
                continue
            if key in last_us:
                gap = t_us - last_us[key]
                gap_us[key] = gap_us.get(key, gap) + _GAP_WEIGHT * (gap - gap_us.get(key, gap))
            last_us[key] = t_us
            source_gap = gap_us.get(key, 0.0)
            k = 0
            for target in by_source.get(key, ()):
                for t in (target, *target.followers):
                    slower = t.cycle_us > _SLOWER * source_gap
                    if slower and t_us < t.due_us:
                        continue  # a message slower than its source: at its own cycle time
                    # due a cycle later, on a clock of its own (no burst after a slow stretch)
                    t.due_us = max(t.due_us + t.cycle_us, t_us - t.cycle_us)
                    yield t_us + round(k * FRAME_GAP_S * 1e6), self._id(t), self._encode(t, m)
                    k += 1

    @staticmethod
    def _id(t: _Target) -> int:
        return int(t.message.frame_id) | (0x80000000 if t.message.is_extended_frame else 0)

    def _encode(self, t: _Target, m: Any) -> bytes:
        message = t.message
        raw: dict[str, float] = {s.name: 0 for s in message.signals}
        physical: dict[str, float] = {}
        selected = None
        if t.mux_values:
            selected = t.mux_values[t.mux_index % len(t.mux_values)]
            t.mux_index += 1
            selector = next(s for s in message.signals if s.is_multiplexer)
            raw[selector.name] = selected
        for s in t.signals:
            signal = message.get_signal_by_name(s.name)
            if signal.multiplexer_ids and selected not in signal.multiplexer_ids:
                continue
            if s.constant is not None:
                physical[s.name] = s.constant
                continue
            si = float(getattr(m, s.quantity))
            if s.above is not None:
                si = s.above + 1.0 if si else s.above - 1.0
            if s.lookup:
                raw[s.name] = s.lookup.index(si) if si in s.lookup else 0
                continue
            if s.of_reference:
                si = si / self._reference_nm  # the reference this recoder sends
            physical[s.name] = (si - s.offset_si) * s.per_si
        for name, value in physical.items():
            signal = message.get_signal_by_name(name)
            raw[name] = _raw(signal, value)
        if t.counter:
            t.sequence = 0 if t.sequence < 0 else t.rx.profile.next_counter(t.sequence, t.rx.counter_modulus)
            raw[t.counter] = t.sequence
        data = bytearray(message.encode(raw, scaling=False, strict=False, padding=False))
        if t.checksum:
            raw[t.checksum] = t.rx.profile.checksum(t.rx.arbitration_id, t.rx.is_extended, data, t.rx.keep)
            data = bytearray(message.encode(raw, scaling=False, strict=False, padding=False))
        return bytes(data)


def _raw(signal: Any, physical: float) -> int:
    """The raw value of `physical` (DBC units) for `signal`, rounded and saturated to its bits."""
    value = round((physical - signal.offset) / signal.scale)
    if signal.is_signed:
        lo, hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        lo, hi = 0, (1 << signal.length) - 1
    return int(lo if value < lo else hi if value > hi else value)
