"""The one place where CAN frames become measurements, and outputs become frames.

`FrameCodec` is built once at start-up from a DBC and the configuration's signal
mapping. Building compiles every mapped signal to a shift, a mask and an affine
conversion straight to SI, so the hot path does integer arithmetic on the frame's
own bytes: no cantools call, no per-frame dict or list. Another vehicle's DBC
plugs in through the mapping alone, whatever its byte order, scaling or layout.

Validity, per received frame, in this order (the first failure rejects the frame
whole and changes no value):

1. ``length``: the payload length differs from the DBC's.
2. ``checksum``: the integrity profile's checksum does not match.
3. ``counter``: the alive counter repeats the previous value (a stuck sender), or
   the counter hysteresis has reached its limit. Hysteresis as opendbc does it:
   +1 per counter that is not the expected successor (capped at the limit), -1 per
   good one; a single skip (one lost frame) is counted in `counter_skips` but the
   frame is used while the count stays below the limit.
4. ``nan``: a floating-point signal is NaN.
5. ``range``: a value lies outside its DBC [min, max], or outside the mapping's
   own SI plausibility limits, or outside a lookup table.

Timeouts are per message: `check_timeouts(now_s)` marks a message stale when no
frame was accepted for `timeout_multiple` cycle times, counts the event and
re-synchronises its counter; after `late_multiple` cycle times it is only late (`all_current`
False: the estimator holds, the message still counts as fresh). Each rejection is counted by
reason and message.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .codegen import REJECTION_REASONS as REJECTION_REASONS  # re-exported: the reasons, in order
from .codegen import Decoder, TimeoutCheck, compile_decoder, compile_encoder, compile_timeout_check
from .config import OUTPUT_QUANTITIES, ContractConfig, MessageRule, SignalRef
from .errors import ConfigError
from .integrity import IntegrityProfile, get_profile, profile_names
from .measurement import INTEGER_QUANTITIES, Measurement
from .vehicle import VehicleParams

#: Flag added to a 29-bit identifier to key it apart from an 11-bit one.
EXTENDED_FLAG = 0x8000_0000

_NET_TORQUE_PARTS = ("engine_torque_indicated_nm", "engine_torque_friction_nm", "isg_torque_nm")

#: Quantities a mapping must supply. The nominal net torque may instead come from its three parts.
REQUIRED_INPUTS = (
    "engine_speed_rad_s",
    "engine_running",
    "motor_speed_rad_s",
    "motor_torque_nm",
    "gear",
    "shift_in_progress",
    "gearbox_clutch_engaged",
    "engine_clutch_state",
)


def unit_to_si(unit: str, vehicle: VehicleParams) -> float:
    """Factor from a DBC unit to SI (tyre speeds become wheel angular speed, rad/s)."""
    factors = {
        "rpm": 2.0 * math.pi / 60.0,
        "rad/s": 1.0,
        "km/h": 1.0 / (3.6 * vehicle.wheel_radius_m),
        "m/s": 1.0 / vehicle.wheel_radius_m,
        "Nm": 1.0,
        "1": 1.0,
        "%": 0.01,
    }
    return factors[unit]


def key_of(arbitration_id: int, is_extended: bool) -> int:
    """Dictionary key of a frame identifier (29-bit IDs carry `EXTENDED_FLAG`)."""
    return arbitration_id | EXTENDED_FLAG if is_extended else arbitration_id


@dataclass(frozen=True, slots=True)
class BitField:
    """Where a signal's raw bits are: shift into the little- or big-endian payload integer, mask."""

    big_endian: bool
    shift: int
    length: int
    signed: bool
    is_float: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @staticmethod
    def of(signal: Any, payload_bytes: int) -> BitField:
        """The bit field of a cantools signal in a payload of `payload_bytes` bytes."""
        if signal.byte_order == "little_endian":
            shift = signal.start
        else:
            msb = (signal.start // 8) * 8 + (7 - signal.start % 8)
            shift = payload_bytes * 8 - msb - signal.length
        return BitField(
            signal.byte_order != "little_endian",
            shift,
            signal.length,
            signal.is_signed,
            bool(signal.is_float),
        )

    def extract(self, le: int, be: int) -> int:
        """Raw unsigned bits of this field from the payload read both ways."""
        return ((be if self.big_endian else le) >> self.shift) & self.mask


_FLOAT32 = struct.Struct("<f")
_FLOAT64 = struct.Struct("<d")
_UINT32 = struct.Struct("<I")
_UINT64 = struct.Struct("<Q")


class _Field:
    """One mapped signal of a received message, compiled."""

    __slots__ = (
        "bias",
        "big_endian",
        "float_struct",
        "gain",
        "int_struct",
        "is_float",
        "is_int",
        "lookup",
        "mask",
        "modulus",
        "quantity",
        "raw_max",
        "raw_min",
        "shift",
        "si_max",
        "si_min",
        "sign_bit",
    )  # fmt: skip

    def __init__(
        self, quantity: str, signal: Any, ref: SignalRef, payload_bytes: int, vehicle: VehicleParams
    ):
        bits = BitField.of(signal, payload_bytes)
        self.quantity = quantity
        self.big_endian = bits.big_endian
        self.shift = bits.shift
        self.mask = bits.mask
        self.sign_bit = 1 << (bits.length - 1) if bits.signed else 0
        self.modulus = 1 << bits.length
        self.is_float = bits.is_float
        self.float_struct = _FLOAT32 if bits.length == 32 else _FLOAT64
        self.int_struct = _UINT32 if bits.length == 32 else _UINT64
        unit = unit_to_si(ref.unit, vehicle)
        self.lookup = tuple(float(v) for v in ref.lookup)
        if self.lookup:
            # A lookup maps the raw DBC value to the SI value directly.
            self.gain, self.bias = 1.0, 0.0
        else:
            self.gain = signal.scale * unit * ref.scale
            self.bias = signal.offset * unit * ref.scale + ref.offset
        # DBC range in the raw domain (no range: the raw bits themselves are the limit).
        lo, hi = -math.inf, math.inf
        if signal.minimum is not None and signal.maximum is not None and signal.minimum < signal.maximum:
            a = (signal.minimum - signal.offset) / signal.scale
            b = (signal.maximum - signal.offset) / signal.scale
            lo, hi = (a, b) if a <= b else (b, a)
            lo -= 1e-6
            hi += 1e-6
        self.raw_min, self.raw_max = lo, hi
        self.si_min, self.si_max = ref.minimum, ref.maximum
        self.is_int = quantity in INTEGER_QUANTITIES


class RxMessage:
    """A received message: its compiled fields, integrity rule and validity state."""

    __slots__ = (
        "accepted",
        "arbitration_id",
        "check",
        "check_checksum",
        "check_counter",
        "checksum_field",
        "counter_fail",
        "counter_field",
        "counter_limit",
        "counter_modulus",
        "counter_skips",
        "cycle_s",
        "decode",
        "fields",
        "fresh",
        "has_net_parts",
        "is_extended",
        "keep",
        "key",
        "last_counter",
        "last_rx_s",
        "late_s",
        "length",
        "linear",
        "name",
        "needs_be",
        "profile",
        "rejected",
        "source",
        "timeout_s",
        "timeouts",
    )  # fmt: skip

    def __init__(
        self,
        message: Any,
        rule: MessageRule,
        contract: ContractConfig,
        profile: IntegrityProfile,
        fields: list[_Field],
        cycle_s: float,
    ) -> None:
        self.name: str = message.name
        self.arbitration_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.key = key_of(self.arbitration_id, self.is_extended)
        self.length: int = message.length
        self.cycle_s = cycle_s
        multiple = rule.timeout_multiple or contract.timeout_multiple
        self.timeout_s = multiple * cycle_s + 1e-6  # exactly `multiple` cycles is still fresh
        self.late_s = min(contract.late_multiple * cycle_s + 1e-6, self.timeout_s)
        self.profile = profile
        checksum_name = rule.checksum_signal or contract.checksum_signal
        counter_name = rule.counter_signal or contract.counter_signal
        checksum = _find_signal(message, checksum_name)
        counter = _find_signal(message, counter_name)
        self.check_checksum = profile.checks_checksum and checksum is not None
        self.check_counter = profile.checks_counter and counter is not None
        self.checksum_field = BitField.of(checksum, self.length) if checksum is not None else None
        self.counter_field = BitField.of(counter, self.length) if counter is not None else None
        self.counter_modulus = 1 << counter.length if counter is not None else 0
        self.keep = _keep_mask(self.length, self.checksum_field)
        self.check = profile.checker(self.arbitration_id, self.is_extended, self.keep)
        self.linear = profile.linear_form(self.arbitration_id, self.is_extended, self.keep)
        self.fields = tuple(fields)
        self.counter_limit = contract.counter_fail_limit
        self.has_net_parts = any(f.quantity in _NET_TORQUE_PARTS for f in fields)
        integrity = [f for f in (self.checksum_field, self.counter_field) if f is not None]
        self.needs_be = any(f.big_endian for f in fields) or any(f.big_endian for f in integrity)
        self.rejected = [0] * len(REJECTION_REASONS)
        self.accepted = 0
        self.timeouts = 0
        self.counter_skips = 0
        self.last_counter = -1
        self.counter_fail = 0
        self.last_rx_s = -math.inf
        self.fresh = False
        #: The generated decoder (set by FrameCodec) and its source.
        self.decode: Decoder | None = None
        self.source = ""


class TxMessage:
    """A transmitted message: its compiled fields and the preallocated payload buffer."""

    __slots__ = (
        "arbitration_id",
        "buffer",
        "check",
        "checksum_byte",
        "checksum_field",
        "compiled",
        "counter",
        "counter_field",
        "counter_modulus",
        "cycle_s",
        "encode",
        "fields",
        "is_extended",
        "keep",
        "length",
        "linear",
        "name",
        "profile",
        "source",
    )  # fmt: skip

    def __init__(
        self,
        message: Any,
        profile: IntegrityProfile,
        fields: list[tuple[str, BitField, float, float, float, float]],
        checksum: Any,
        counter: Any,
        cycle_s: float,
    ) -> None:
        self.name: str = message.name
        self.arbitration_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.cycle_s = cycle_s
        self.profile = profile
        self.buffer = bytearray(self.length)
        # (output quantity, bit field, raw per SI unit, raw offset, raw min, raw max)
        self.fields = tuple(fields)
        self.checksum_field = BitField.of(checksum, self.length) if checksum is not None else None
        self.counter_field = BitField.of(counter, self.length) if counter is not None else None
        self.counter_modulus = 1 << counter.length if counter is not None else 0
        self.counter = 0
        self.keep = _keep_mask(self.length, self.checksum_field)
        self.check = profile.checker(self.arbitration_id, self.is_extended, self.keep)
        self.linear = profile.linear_form(self.arbitration_id, self.is_extended, self.keep)
        #: The generated encoder (set by FrameCodec) and its source.
        self.encode: Callable[[], bytearray] | None = None
        self.source = ""
        # (quantity, big endian, shift, mask, raw per SI unit, raw offset, raw min, raw max)
        self.compiled = tuple(
            (q, b.big_endian, b.shift, b.mask, g, o, lo, hi) for q, b, g, o, lo, hi in fields
        )
        cf = self.checksum_field
        self.checksum_byte = -1
        if cf is not None and cf.length == 8 and cf.shift % 8 == 0:
            self.checksum_byte = (self.length - 1 - cf.shift // 8) if cf.big_endian else cf.shift // 8


class OutputRecord:
    """Values the compensator transmits, SI (c_hat and excitation dimensionless, torque in N·m)."""

    __slots__ = tuple(OUTPUT_QUANTITIES)

    def __init__(self) -> None:
        for name in OUTPUT_QUANTITIES:
            setattr(self, name, 0.0)

    c_hat: float
    compensated_torque_nm: float
    state: float
    reason: float
    excitation: float
    rejected_frames: float
    timeout_events: float
    overruns: float
    adapt_periods: float


def _find_signal(message: Any, name: str) -> Any:
    for signal in message.signals:
        if signal.name == name:
            return signal
    return None


def _keep_mask(length: int, field: BitField | None) -> bytes:
    """Per-byte AND mask that zeroes the checksum field's bits."""
    keep = bytearray(b"\xff" * length)
    if field is not None:
        total = length * 8
        for bit in range(field.shift, field.shift + field.length):
            if field.big_endian:
                byte = (total - 1 - bit) // 8
                keep[byte] &= ~(1 << (bit % 8)) & 0xFF
            else:
                keep[bit // 8] &= ~(1 << (bit % 8)) & 0xFF
    return bytes(keep)


def load_dbc(path: Path) -> Any:
    """Load a DBC with cantools in strict mode; any failure becomes a `ConfigError`."""
    import cantools

    if path.exists() and not path.is_file():  # a FIFO would block the load, a device never end it
        raise ConfigError(str(path), "", "not a regular file", "a DBC file")
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except FileNotFoundError:
        raise ConfigError(str(path), "", "no such file", "a DBC file") from None
    except Exception as exc:  # cantools raises many unrelated types for bad input
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(
            str(path), "", f"a DBC that does not load ({text})", "a DBC that cantools loads with strict=True"
        ) from None


class FrameCodec:
    """Decodes received frames into `measurement` and encodes the output frames.

    Attributes:
        measurement: the record the decoded values land in (preallocated).
        outputs: the record the encoder reads (preallocated).
        rx: received messages by frame key (`key_of`); tx: transmitted messages.
        unknown_frames: frames whose identifier is not mapped (ignored, counted).
        all_fresh: every mapped message has had an accepted frame within its timeout.
        all_valid: every mapped message is fresh and below its counter hysteresis limit.
        all_current: every mapped message has had an accepted frame within `late_multiple` cycle
            times (so the measurement holds no sample that a step has already used twice).
    """

    def __init__(
        self, dbc: Any, contract: ContractConfig, vehicle: VehicleParams, dbc_file: str = ""
    ) -> None:
        self.dbc = dbc
        self.measurement = Measurement()
        self.outputs = OutputRecord()
        self.unknown_frames = 0
        self.all_fresh = False
        self.all_current = False
        self.all_valid = False
        self.timeout_events = 0
        cfg = str(dbc_file or contract.dbc)
        self.rx: dict[int, RxMessage] = {}
        self.tx: tuple[TxMessage, ...] = ()
        self._combine_net = "engine_torque_nominal_nm" not in contract.inputs
        self._build_rx(dbc, contract, vehicle, cfg)
        self._build_tx(dbc, contract, cfg)
        self._rx_list = tuple(self.rx.values())
        #: Frame key -> the message's generated decoder (what `decode` dispatches to; a replay
        #: loop may call it directly and fall back on `unknown_frame` for a missing key).
        self.decoders: dict[int, Decoder] = {}
        for key, rx in self.rx.items():
            decoder = compile_decoder(rx, self.measurement, self._combine_net)
            rx.decode = decoder
            self.decoders[key] = decoder
        #: `check_timeouts` without its call layer (the loop calls it every step).
        self.timeout_check: TimeoutCheck = compile_timeout_check(self)

    @classmethod
    def from_contract(cls, contract: ContractConfig, vehicle: VehicleParams) -> FrameCodec:
        """Load the contract's DBC and compile the mapping against it."""
        return cls(load_dbc(contract.dbc), contract, vehicle, str(contract.dbc))

    # -- building ---------------------------------------------------------------------------------------

    @staticmethod
    def _message(dbc: Any, name: str, cfg: str, key: str) -> Any:
        try:
            return dbc.get_message_by_name(name)
        except KeyError:
            raise ConfigError(
                cfg, key, f"message {name!r}, which the DBC lacks", "a message defined in the DBC"
            ) from None

    @staticmethod
    def _signal(message: Any, name: str, cfg: str, key: str) -> Any:
        signal = _find_signal(message, name)
        if signal is None:
            raise ConfigError(
                cfg,
                key,
                f"signal {name!r}, which message {message.name} lacks",
                f"one of: {', '.join(s.name for s in message.signals)}",
            )
        if signal.multiplexer_ids:
            raise ConfigError(cfg, key, f"multiplexed signal {name!r}", "a signal outside any multiplexer")
        return signal

    @staticmethod
    def _profile(name: str, cfg: str, key: str) -> IntegrityProfile:
        try:
            return get_profile(name)
        except KeyError:
            raise ConfigError(cfg, key, repr(name), f"one of: {', '.join(profile_names())}") from None

    @staticmethod
    def _cycle_s(message: Any, rule: MessageRule, cfg: str, key: str) -> float:
        if rule.cycle_time_s > 0:
            return rule.cycle_time_s
        if not message.cycle_time:
            raise ConfigError(
                cfg,
                key,
                f"message {message.name} without GenMsgCycleTime",
                "a cycle time in the DBC or contract.messages.NAME.cycle_time_s",
            )
        return float(message.cycle_time) / 1000.0

    def _build_rx(self, dbc: Any, contract: ContractConfig, vehicle: VehicleParams, cfg: str) -> None:
        inputs = contract.inputs
        missing = [q for q in REQUIRED_INPUTS if q not in inputs]
        if "engine_torque_nominal_nm" not in inputs:
            missing += [q for q in _NET_TORQUE_PARTS if q not in inputs]
        missing += [
            f"wheel_speed_{w}_rad_s" for w in vehicle.driven_wheels if f"wheel_speed_{w}_rad_s" not in inputs
        ]
        if missing:
            raise ConfigError(
                cfg,
                f"contract.inputs.{missing[0]}",
                "nothing (quantity not mapped)",
                "a mapping {message, signal, unit} (the nominal net torque may instead "
                "come from its three parts)",
            )
        by_message: dict[str, list[_Field]] = {}
        for quantity, ref in inputs.items():
            key = f"contract.inputs.{quantity}"
            message = self._message(dbc, ref.message, cfg, key)
            signal = self._signal(message, ref.signal, cfg, key)
            rule = contract.messages.get(message.name, MessageRule())
            if signal.name in (
                rule.checksum_signal or contract.checksum_signal,
                rule.counter_signal or contract.counter_signal,
            ):
                raise ConfigError(cfg, key, f"the integrity signal {signal.name!r}", "a data signal")
            if ref.lookup and (signal.scale != 1 or signal.offset != 0 or signal.is_float):
                raise ConfigError(
                    cfg,
                    f"{key}.lookup",
                    "a lookup on a scaled signal",
                    "a lookup only on an integer signal with scale 1, offset 0",
                )
            by_message.setdefault(message.name, []).append(
                _Field(quantity, signal, ref, message.length, vehicle)
            )
        for name, rule_key in ((n, f"contract.messages.{n}") for n in contract.messages):
            self._message(dbc, name, cfg, rule_key)
        for name, fields in by_message.items():
            message = dbc.get_message_by_name(name)
            rule = contract.messages.get(name, MessageRule())
            profile_name = rule.profile or contract.profile
            key = f"contract.messages.{name}.profile" if rule.profile else "contract.profile"
            profile = self._profile(profile_name, cfg, key)
            rx = RxMessage(
                message,
                rule,
                contract,
                profile,
                fields,
                self._cycle_s(message, rule, cfg, f"contract.messages.{name}"),
            )
            self.rx[rx.key] = rx

    def _build_tx(self, dbc: Any, contract: ContractConfig, cfg: str) -> None:
        by_message: dict[str, list[tuple[str, BitField, float, float, float, float]]] = {}
        for quantity, ref in contract.outputs.items():
            key = f"contract.outputs.{quantity}"
            message = self._message(dbc, ref.message, cfg, key)
            signal = self._signal(message, ref.signal, cfg, key)
            if signal.is_float:
                raise ConfigError(cfg, key, f"floating-point signal {signal.name!r}", "an integer signal")
            unit = {"%": 0.01, "1": 1.0, "Nm": 1.0}.get(ref.unit)
            if unit is None:
                raise ConfigError(cfg, f"{key}.unit", repr(ref.unit), 'one of "1", "%", "Nm" for an output')
            # raw = (SI - ref.offset) / (ref.scale * unit * dbc_scale) - dbc_offset / dbc_scale
            per_si = 1.0 / (ref.scale * unit * signal.scale)
            raw_offset = -ref.offset * per_si - signal.offset / signal.scale
            bits = BitField.of(signal, message.length)
            lo = 0.0 if not bits.signed else -float(1 << (bits.length - 1))
            hi = float(bits.mask) if not bits.signed else float((1 << (bits.length - 1)) - 1)
            if signal.minimum is not None and signal.maximum is not None and signal.minimum < signal.maximum:
                a = (signal.minimum - signal.offset) / signal.scale
                b = (signal.maximum - signal.offset) / signal.scale
                lo, hi = max(lo, math.ceil(min(a, b) - 1e-9)), min(hi, math.floor(max(a, b) + 1e-9))
            by_message.setdefault(message.name, []).append((quantity, bits, per_si, raw_offset, lo, hi))
        tx = []
        for name, fields in by_message.items():
            message = dbc.get_message_by_name(name)
            rule = contract.messages.get(name, MessageRule())
            profile = self._profile(rule.profile or contract.profile, cfg, "contract.profile")
            checksum = _find_signal(message, rule.checksum_signal or contract.checksum_signal)
            counter = _find_signal(message, rule.counter_signal or contract.counter_signal)
            if not profile.checks_checksum:
                checksum = None
            if not profile.checks_counter:
                counter = None
            tx.append(
                TxMessage(
                    message,
                    profile,
                    fields,
                    checksum,
                    counter,
                    self._cycle_s(message, rule, cfg, f"contract.messages.{name}"),
                )
            )
        self.tx = tuple(tx)
        for message in self.tx:
            message.encode = compile_encoder(message, self.outputs)

    # -- hot path: decoding ---------------------------------------------------------------------------

    def decode(self, key: int, data: bytes | bytearray, t_s: float) -> bool:
        """Validate one frame and, if it passes, update the measurement record. True if accepted.

        `key` is `key_of(arbitration_id, is_extended)`; `t_s` the receive time, s. The work is
        done by the message's generated decoder (`firmware_py.codegen`). Allocates nothing that
        outlives the call.
        """
        decoder = self.decoders.get(key)
        if decoder is None:
            self.unknown_frames += 1
            return False
        return decoder(data, t_s)

    def unknown_frame(self, data: bytes | bytearray, t_s: float) -> bool:
        """The decoder of every unmapped identifier: counts the frame, ignores it, returns False."""
        self.unknown_frames += 1
        return False

    def check_timeouts(self, now_s: float) -> None:
        """Update each message's freshness at time `now_s`, s; count fresh-to-stale events; set
        `all_fresh`, `all_valid` and `all_current`. The work is done by `timeout_check`,
        generated straight-line code (`firmware_py.codegen.compile_timeout_check`)."""
        self.timeout_check(now_s)

    # -- hot path: encoding ---------------------------------------------------------------------------

    def encode(self, tx: TxMessage) -> bytearray:
        """Encode `outputs` into `tx.buffer` with the next counter and the checksum; return the buffer.

        SI values are rounded to the DBC resolution and saturated at the signal's range
        (diagnostic counters saturate rather than wrap); a NaN is sent as the range minimum. The
        work is done by the message's generated encoder (`firmware_py.codegen.compile_encoder`).
        """
        encoder = tx.encode
        assert encoder is not None
        return encoder()

    # -- reporting (not on the hot path) --------------------------------------------------------------

    def rejection_counts(self) -> dict[str, int]:
        """Total rejections by reason, plus ``unknown_id`` frames and ``timeout`` events."""
        totals = {reason: 0 for reason in REJECTION_REASONS}
        for rx in self._rx_list:
            for i, reason in enumerate(REJECTION_REASONS):
                totals[reason] += rx.rejected[i]
        totals["unknown_id"] = self.unknown_frames
        totals["timeout"] = self.timeout_events
        return totals

    def rejected_total(self) -> int:
        """Frames rejected for any reason (unknown identifiers and timeouts excluded)."""
        total = 0
        for rx in self._rx_list:
            for count in rx.rejected:
                total += count
        return total

    def per_message(self) -> Mapping[str, dict[str, int]]:
        """Accepted and rejected counts per received message."""
        table: dict[str, dict[str, int]] = {}
        for rx in self._rx_list:
            row = {"accepted": rx.accepted}
            row.update({reason: rx.rejected[i] for i, reason in enumerate(REJECTION_REASONS)})
            row["counter_skips"] = rx.counter_skips
            row["timeouts"] = rx.timeouts
            table[rx.name] = row
        return table

    def mapped_keys(self) -> tuple[int, ...]:
        """Frame keys of every received message (for kernel filters)."""
        return tuple(self.rx)
