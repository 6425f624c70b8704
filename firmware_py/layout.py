"""Frame layout: where each mapped signal sits in a payload, and the compiled messages the codec runs.

The types here are what `firmware_py.codec` builds from a DBC and the configuration's mapping
and what `firmware_py.codegen` turns into straight-line decoders and encoders: bit fields
(`BitField`), compiled received fields (`RxField`), received and transmitted messages
(`RxMessage`, `TxMessage`), the output record (`OutputRecord`), frame keys (`key_of`,
`EXTENDED_FLAG`) and the rejection reasons in the order every decoder checks them.

Validity, per received frame, in this order (the first failure rejects the frame whole and
changes no value):

1. ``length``: the payload length differs from the DBC's.
2. ``auth``: an authenticated message's MAC does not verify or its freshness value is not newer
   than the newest accepted (`firmware_py.secoc`); the message is then distrusted (below).
3. ``checksum``: the integrity profile's checksum does not match.
3. ``conflict``: the message is distrusted (`firmware_py.monitor`): it looks sent by two nodes
   (a frame rate above its cycle time's, interleaved counter sequences, a counter repeated just
   after its successor) or it failed authentication, until a quiet time has passed. Every frame
   that passed the checksum is watched, whatever follows.
4. ``counter``: the alive counter repeats the previous value (a stuck sender), or the counter
   hysteresis has reached its limit. Hysteresis as opendbc does it: +1 per counter that is not
   the expected successor (capped at the limit), -1 per good one; a single skip (one lost
   frame) is counted in `counter_skips` but the frame is used while the count stays below the
   limit.
5. ``nan``: a floating-point signal is NaN.
6. ``range``: a value lies outside its DBC [min, max], or outside the mapping's own SI
   plausibility limits, or outside a lookup table.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from . import topology
from .config import OUTPUT_QUANTITIES, ContractConfig, MessageRule, SignalRef
from .integrity import IntegrityProfile
from .measurement import INTEGER_QUANTITIES
from .vehicle import VehicleParams

#: Rejection reasons, in the order they are checked (index = the counter slot in ``rx.rejected``).
REJECTION_REASONS = ("length", "auth", "checksum", "conflict", "counter", "nan", "range")
LENGTH, AUTH, CHECKSUM, CONFLICT, COUNTER, NAN, RANGE = range(len(REJECTION_REASONS))

#: Flag added to a 29-bit identifier to key it apart from an 11-bit one.
EXTENDED_FLAG = 0x8000_0000

#: The parts the nominal net torque is combined from when it is not mapped itself.
NET_TORQUE_PARTS = topology.NET_TORQUE_PARTS[topology.P2_HYBRID]

#: ``decode(data, t_s) -> accepted``: a message's generated decoder (t_s: receive time, s).
Decoder = Callable[[bytes | bytearray, float], bool]
#: ``encode() -> payload``: a message's generated encoder (the buffer it fills and returns).
Encoder = Callable[[], bytearray]
#: ``check(now_s)``: the generated timeout check (now_s: the loop's clock, s).
TimeoutCheck = Callable[[float], None]


def key_of(arbitration_id: int, is_extended: bool) -> int:
    """Dictionary key of a frame identifier (29-bit IDs carry `EXTENDED_FLAG`)."""
    return arbitration_id | EXTENDED_FLAG if is_extended else arbitration_id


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


class Combination:
    """A quantity computed from two signals (`SignalRef.times` / `plus`): its own signal's SI value
    `own` times, or plus, another mapped quantity's `other`. Each operand is the latest accepted
    value of its signal, 0 before its first frame (the estimator reads neither before every
    message is fresh); both messages' decoders recompute the quantity."""

    __slots__ = ("other", "other_quantity", "own", "quantity", "times")

    def __init__(self, quantity: str, other_quantity: str, times: bool) -> None:
        self.quantity = quantity
        self.other_quantity = other_quantity
        self.times = times
        self.own = 0.0
        self.other = 0.0

    def expression(self, own: str, other: str) -> str:
        """Source of the combined value from the two operands' sources."""
        return f"{own} {'*' if self.times else '+'} {other}"


class RxField:
    """One mapped signal of a received message, compiled: its bits, its raw DBC range, its affine
    conversion to SI (``si = raw * gain + bias``, or a lookup) and the mapping's SI limits.

    `mux`: for a multiplexed signal, the selector's bit field and the selector values that carry
    it (a frame with another value leaves the quantity as it was). `own_cell`: the `Combination`
    this signal is the first operand of; `other_cells`: those it is the second operand of."""

    __slots__ = (
        "above",
        "bias",
        "big_endian",
        "float_struct",
        "gain",
        "int_struct",
        "is_float",
        "is_int",
        "label",
        "lookup",
        "mask",
        "modulus",
        "mux",
        "other_cells",
        "own_cell",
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
        #: A state from a continuous signal: 1 above this SI value, else 0 (None: the value).
        self.above = ref.above
        self.is_int = quantity in INTEGER_QUANTITIES
        #: The mapping's name of the input (`quantity` is the `Measurement` attribute it is written
        #: to; they differ for a conventional powertrain's, `firmware_py.topology`).
        self.label = quantity
        self.mux: tuple[BitField, tuple[int, ...]] | None = None
        self.own_cell: Combination | None = None
        self.other_cells: tuple[Combination, ...] = ()


#: One transmitted field: (output quantity, bit field, raw per SI unit, raw offset, raw min, raw max).
TxField = tuple[str, BitField, float, float, float, float]


def find_signal(message: Any, name: str) -> Any:
    """The cantools signal `name` of `message`, or None."""
    for signal in message.signals:
        if signal.name == name:
            return signal
    return None


def keep_mask(length: int, field: BitField | None, auth_keep: bytes | None = None) -> bytes:
    """Per-byte AND mask that zeroes the checksum field's bits (and, with `auth_keep`, the bytes
    of an authenticated frame's freshness value and MAC: `firmware_py.secoc.AuthLayout.keep_mask`)."""
    keep = bytearray(b"\xff" * length)
    if field is not None:
        total = length * 8
        for bit in range(field.shift, field.shift + field.length):
            if field.big_endian:
                byte = (total - 1 - bit) // 8
                keep[byte] &= ~(1 << (bit % 8)) & 0xFF
            else:
                keep[bit // 8] &= ~(1 << (bit % 8)) & 0xFF
    if auth_keep is not None:
        for i, byte in enumerate(auth_keep):
            keep[i] &= byte
    return bytes(keep)


class RxMessage:
    """A received message: its compiled fields, integrity rule and validity state."""

    __slots__ = (
        "accepted",
        "arbitration_id",
        "channel",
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
        "distrust_code",
        "distrust_episodes",
        "distrust_reason",
        "distrust_until_s",
        "evidence",
        "evidence_score",
        "evidence_t_s",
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
        "prev_counter",
        "profile",
        "rejected",
        "source",
        "tat",
        "timeout_s",
        "timeouts",
        "verifier",
    )  # fmt: skip

    def __init__(
        self,
        message: Any,
        rule: MessageRule,
        contract: ContractConfig,
        profile: IntegrityProfile,
        fields: list[RxField],
        cycle_s: float,
        verifier: Any = None,
    ) -> None:
        """`verifier`: a `firmware_py.secoc.Verifier` for an authenticated message (None: not)."""
        self.name: str = message.name
        self.arbitration_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        #: The log channel it is read on ("": any; `MessageRule.channel`).
        self.channel: str = rule.channel
        self.key = key_of(self.arbitration_id, self.is_extended)
        self.length: int = message.length
        self.cycle_s = cycle_s
        multiple = rule.timeout_multiple or contract.timeout_multiple
        self.timeout_s = multiple * cycle_s + 1e-6  # exactly `multiple` cycles is still fresh
        self.late_s = min(contract.late_multiple * cycle_s + 1e-6, self.timeout_s)
        self.profile = profile
        checksum_name = rule.checksum_signal or contract.checksum_signal
        counter_name = rule.counter_signal or contract.counter_signal
        checksum = find_signal(message, checksum_name)
        counter = find_signal(message, counter_name)
        self.check_checksum = profile.checks_checksum and checksum is not None
        self.check_counter = profile.checks_counter and counter is not None
        self.checksum_field = BitField.of(checksum, self.length) if checksum is not None else None
        self.counter_field = BitField.of(counter, self.length) if counter is not None else None
        self.counter_modulus = 1 << counter.length if counter is not None else 0
        self.verifier = verifier
        auth_keep = verifier.layout.keep_mask() if verifier is not None else None
        self.keep = keep_mask(self.length, self.checksum_field, auth_keep)
        self.check = profile.checker(self.arbitration_id, self.is_extended, self.keep)
        self.linear = profile.linear_form(self.arbitration_id, self.is_extended, self.keep)
        self.fields = tuple(fields)
        self.counter_limit = contract.counter_fail_limit
        self.has_net_parts = any(f.quantity in NET_TORQUE_PARTS for f in fields)
        integrity = [f for f in (self.checksum_field, self.counter_field) if f is not None]
        integrity += [f.mux[0] for f in fields if f.mux is not None]
        self.needs_be = any(f.big_endian for f in fields) or any(f.big_endian for f in integrity)
        self.rejected = [0] * len(REJECTION_REASONS)
        self.accepted = 0
        self.timeouts = 0
        self.counter_skips = 0
        self.last_counter = -1
        self.counter_fail = 0
        self.last_rx_s = -math.inf
        self.fresh = False
        self.prev_counter = -1  # the counter before `last_counter`
        # the rate monitor's theoretical arrival time of the next frame (`firmware_py.monitor`), s
        self.tat = -math.inf
        #: Two-sender evidence by kind (`TrustFault` code -> count), its decaying score and time (s).
        self.evidence = [0] * 8
        self.evidence_score = 0.0
        self.evidence_t_s = -math.inf
        #: Distrusted (inputs invalid) until this time, s; why (an `EstReason` value), by which
        #: check (a `TrustFault` value); episodes so far.
        self.distrust_until_s = -math.inf
        self.distrust_reason = 0
        self.distrust_code = 0
        self.distrust_episodes = 0
        #: The generated decoder (set by the codec) and its source.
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
        "signer",
        "source",
    )  # fmt: skip

    def __init__(
        self,
        message: Any,
        profile: IntegrityProfile,
        fields: list[TxField],
        checksum: Any,
        counter: Any,
        cycle_s: float,
        signer: Any = None,
    ) -> None:
        """`signer`: a `firmware_py.secoc.Signer` for a signed message (None: not signed)."""
        self.name: str = message.name
        self.arbitration_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.cycle_s = cycle_s
        self.profile = profile
        self.buffer = bytearray(self.length)
        self.fields = tuple(fields)
        self.checksum_field = BitField.of(checksum, self.length) if checksum is not None else None
        self.counter_field = BitField.of(counter, self.length) if counter is not None else None
        self.counter_modulus = 1 << counter.length if counter is not None else 0
        self.counter = 0
        self.signer = signer
        auth_keep = signer.layout.keep_mask() if signer is not None else None
        self.keep = keep_mask(self.length, self.checksum_field, auth_keep)
        self.check = profile.checker(self.arbitration_id, self.is_extended, self.keep)
        self.linear = profile.linear_form(self.arbitration_id, self.is_extended, self.keep)
        #: The generated encoder (set by the codec) and its source.
        self.encode: Encoder | None = None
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
    frozen: float
    cmd_ack: float
    conflict_events: float
    implausible_events: float
    outlier_refusals: float
    auth_failures: float
    time_jumps: float
    trust_fault: float


class TimeoutFlags(Protocol):
    """What the generated timeout check updates besides the messages (the codec)."""

    timeout_events: int
    distrust: int
    all_fresh: bool
    all_valid: bool
    all_current: bool
