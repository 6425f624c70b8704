"""The codec against cantools, as properties: random payloads of the shipped and the other
vehicle's DBC, and random DBC layouts (start bit, length, byte order, sign, scale, offset, range).

cantools is the reference for where a signal's bits are and what its physical value is; the
codec must agree on every payload it accepts, and accept exactly the payloads whose values lie
in their DBC range. Runs are deterministic (derandomized, no example database).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_py.codec import REQUIRED_INPUTS, FrameCodec, key_of
from firmware_py.config import Config, SignalRef
from firmware_py.measurement import INTEGER_QUANTITIES
from tests.conftest import unwatched

PROPERTY = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _si_factor(unit: str, wheel_radius_m: float) -> float:
    """DBC unit -> SI factor (tyre speeds per wheel radius, m), written out apart from the codec's."""
    return {
        "rpm": 2.0 * math.pi / 60.0,
        "rad/s": 1.0,
        "km/h": 1.0 / (3.6 * wheel_radius_m),
        "m/s": 1.0 / wheel_radius_m,
        "Nm": 1.0,
        "1": 1.0,
        "%": 0.01,
    }[unit]


def _in_dbc_range(signal: Any, physical: float) -> bool:
    """In the DBC's [min, max] (to a millionth of a resolution step, the codec's tolerance)."""
    if signal.minimum is None or signal.maximum is None or not signal.minimum < signal.maximum:
        return True
    slack = 1e-6 * abs(signal.scale)
    return signal.minimum - slack <= physical <= signal.maximum + slack


def _expected_si(ref: SignalRef, signal: Any, raw: float, physical: float, radius_m: float) -> float | None:
    """What the mapping makes of one signal (None: the frame must be rejected)."""
    if isinstance(raw, float) and math.isnan(raw):
        return None
    if not _in_dbc_range(signal, physical):
        return None
    if ref.lookup:
        if not 0 <= raw < len(ref.lookup):
            return None
        si = float(ref.lookup[int(raw)])
    else:
        si = physical * _si_factor(ref.unit, radius_m) * ref.scale + ref.offset
    if not ref.minimum <= si <= ref.maximum:
        return None
    return si


def _check_decode(codec: FrameCodec, config: Config, message: Any, data: bytes) -> bool:
    """Decode `data` with both; assert they agree. True if the codec accepted the frame."""
    rx = codec.rx[key_of(message.frame_id, message.is_extended_frame)]
    rx.last_counter, rx.counter_fail = -1, 0  # the counter is not under test here
    raw = message.decode(data, scaling=False, decode_choices=False)
    physical = message.decode(data, scaling=True, decode_choices=False)
    expected: dict[str, float | None] = {}
    for quantity, ref in config.contract.inputs.items():
        if ref.message == message.name:
            signal = message.get_signal_by_name(ref.signal)
            expected[quantity] = _expected_si(
                ref, signal, raw[ref.signal], physical[ref.signal], config.vehicle.wheel_radius_m
            )
    accepted = codec.decode(rx.key, data, 1.0)
    assert accepted == all(v is not None for v in expected.values()), (message.name, data.hex(), expected)
    if accepted:
        for quantity, value in expected.items():
            got = getattr(codec.measurement, quantity)
            assert value is not None
            if quantity in INTEGER_QUANTITIES:
                assert got == int(value), (quantity, data.hex())
            else:
                assert got == pytest.approx(value, rel=1e-12, abs=1e-12), (quantity, data.hex())
    return accepted


def _with_valid_checksum(codec: FrameCodec, config: Config, message: Any, payload: bytes) -> bytes:
    """`payload` with the integrity profile's checksum put into its field (through cantools)."""
    rx = codec.rx[key_of(message.frame_id, message.is_extended_frame)]
    name = config.contract.checksum_signal
    raw = message.decode(payload, scaling=False, decode_choices=False)
    raw[name] = 0
    data = bytearray(message.encode(raw, scaling=False, strict=False))
    raw[name] = rx.profile.checksum(rx.arbitration_id, rx.is_extended, data, rx.keep)
    return bytes(message.encode(raw, scaling=False, strict=False))


@pytest.mark.parametrize("which", ["shipped", "other"])
def test_random_payloads_decode_as_cantools_decodes_them(which: str, request: pytest.FixtureRequest) -> None:
    config: Config = request.getfixturevalue(f"{which}_config")
    db = cantools.database.load_file(str(config.contract.dbc), strict=True)
    codec = FrameCodec(db, unwatched(config).contract, config.vehicle)  # payloads all at once
    messages = sorted({ref.message for ref in config.contract.inputs.values()})
    counts = {"accepted": 0, "rejected": 0}

    @PROPERTY
    @given(name=st.sampled_from(messages), payload=st.binary(min_size=8, max_size=8))
    def check(name: str, payload: bytes) -> None:
        message = db.get_message_by_name(name)
        data = _with_valid_checksum(codec, config, message, payload[: message.length])
        counts["accepted" if _check_decode(codec, config, message, data) else "rejected"] += 1

    check()
    assert min(counts.values()) > 10, counts  # both outcomes were exercised


# -- random layouts -------------------------------------------------------------------------------

_SCALES = (1, 2, 0.5, 0.25, 0.125, 0.1, 0.01)
_OFFSETS = (0, 0.5, -10, 100, -1000)


@dataclasses.dataclass(frozen=True)
class Sig:
    """A generated signal: bytes [first, end) of the payload are its own."""

    start: int  # the DBC start bit
    length: int
    big_endian: bool
    signed: bool
    scale: float
    offset: float
    raw_range: tuple[int, int] | None

    def line(self, name: str) -> str:
        order = "0" if self.big_endian else "1"
        sign = "-" if self.signed else "+"
        lo, hi = (
            (self.raw_range[0] * self.scale + self.offset, self.raw_range[1] * self.scale + self.offset)
            if self.raw_range
            else (0, 0)
        )
        return (
            f" SG_ {name} : {self.start}|{self.length}@{order}{sign} ({self.scale!r},{self.offset!r})"
            f' [{lo!r}|{hi!r}] "" GW'
        )


@st.composite
def signal_in(draw: st.DrawFn, first: int, end: int, payload_bytes: int = 8) -> Sig:
    """A signal that lies within bytes [first, end) of the payload, any order, length and place."""
    width = 8 * (end - first)
    length = draw(st.integers(1, min(width, 40)))
    lsb = draw(st.integers(0, width - length))  # within the group, counted from its lowest bit
    big_endian = draw(st.booleans())
    if big_endian:
        # bit k of the big-endian payload integer is bit k % 8 of byte n-1-k//8
        msb = 8 * (payload_bytes - end) + lsb + length - 1
        start = (payload_bytes - 1 - msb // 8) * 8 + msb % 8
    else:
        start = 8 * first + lsb
    signed = length > 1 and draw(st.booleans())
    lo_bits, hi_bits = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    raw_range = None
    if length > 1 and draw(st.booleans()):
        a, b = sorted(draw(st.lists(st.integers(lo_bits, hi_bits), min_size=2, max_size=2, unique=True)))
        raw_range = (a, b)
    return Sig(
        start,
        length,
        big_endian,
        signed,
        draw(st.sampled_from(_SCALES)),
        draw(st.sampled_from(_OFFSETS)),
        raw_range,
    )


@st.composite
def layouts(draw: st.DrawFn) -> list[Sig]:
    """One to three signals in disjoint groups of whole bytes of an 8-byte payload."""
    cuts = sorted(draw(st.sets(st.integers(1, 7), max_size=2)))
    groups = list(zip([0, *cuts], [*cuts, 8], strict=True))
    return [draw(signal_in(a, b)) for a, b in groups]


#: Quantities the random received signals map to (unit), and outputs the sent ones map to.
_RX_QUANTITIES = (("engine_speed_rad_s", "rpm"), ("motor_torque_nm", "Nm"), ("gear", "1"))
_TX_QUANTITIES = (("compensated_torque_nm", "Nm"), ("excitation", "%"), ("c_hat", "1"))


def _database(rx: list[Sig], tx: list[Sig], fixed: list[str]) -> str:
    """DBC text: RND (received, the random layout), FIX (the other inputs, 4 bits each), OUT (sent)."""
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: ECU GW", ""]
    lines += ["BO_ 256 RND: 8 ECU", *(s.line(f"R{i}") for i, s in enumerate(rx)), ""]
    lines += ["BO_ 512 FIX: 8 ECU"]
    lines += [f' SG_ {name} : {4 * i}|4@1+ (1,0) [0|15] "" GW' for i, name in enumerate(fixed)]
    lines += ["", "BO_ 768 OUT: 8 GW", *(s.line(f"T{i}") for i, s in enumerate(tx)), ""]
    lines += ['BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;', 'BA_DEF_DEF_ "GenMsgCycleTime" 0;']
    lines += [f'BA_ "GenMsgCycleTime" BO_ {i} 10;' for i in (256, 512, 768)]
    return "\n".join(lines) + "\n"


def _codec_for(config: Config, rx: list[Sig], tx: list[Sig]) -> tuple[FrameCodec, Any, Config]:
    inputs = {q: SignalRef("RND", f"R{i}", unit) for i, (q, unit) in enumerate(_RX_QUANTITIES[: len(rx)])}
    others = [q for q in (*REQUIRED_INPUTS, "engine_torque_nominal_nm") if q not in inputs]
    others += [f"wheel_speed_{w}_rad_s" for w in config.vehicle.driven_wheels]
    inputs |= {q: SignalRef("FIX", f"F{i}", "1") for i, q in enumerate(others)}
    outputs = {q: SignalRef("OUT", f"T{i}", unit) for i, (q, unit) in enumerate(_TX_QUANTITIES[: len(tx)])}
    text = _database(rx, tx, [f"F{i}" for i in range(len(others))])
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    contract = dataclasses.replace(
        config.contract, inputs=inputs, outputs=outputs, profile="none", messages={}
    )
    config = dataclasses.replace(config, contract=contract)
    return FrameCodec(db, contract, config.vehicle), db, config


@PROPERTY
@given(
    rx=layouts(),
    tx=layouts(),
    payloads=st.lists(st.binary(min_size=8, max_size=8), min_size=4, max_size=4),
    values=st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3),
)
def test_random_layouts_decode_and_encode_as_cantools_does(
    shipped_config: Config, rx: list[Sig], tx: list[Sig], payloads: list[bytes], values: list[float]
) -> None:
    """A random DBC: the codec decodes random payloads of its received message as cantools does
    (accepting exactly the in-range ones), and what it encodes for random outputs cantools reads
    back as the value rounded to the signal's resolution and saturated at its range."""
    codec, db, config = _codec_for(shipped_config, rx, tx)
    message = db.get_message_by_name("RND")
    for payload in payloads:
        _check_decode(codec, config, message, payload)
    out_message = db.get_message_by_name("OUT")
    (sent,) = codec.tx
    for value, (quantity, _unit) in zip(values, _TX_QUANTITIES[: len(tx)], strict=False):
        setattr(codec.outputs, quantity, value)
    raw = out_message.decode(bytes(codec.encode(sent)), scaling=False, decode_choices=False)
    for i, ((quantity, unit), sig) in enumerate(zip(_TX_QUANTITIES, tx, strict=False)):
        signal = out_message.get_signal_by_name(f"T{i}")
        exact = (getattr(codec.outputs, quantity) / _si_factor(unit, 1.0) - sig.offset) / sig.scale
        lo, hi = (
            (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
            if sig.signed
            else (0, (1 << sig.length) - 1)
        )
        if sig.raw_range:
            lo, hi = max(lo, sig.raw_range[0]), min(hi, sig.raw_range[1])
        exact = min(max(exact, lo), hi)
        assert abs(raw[signal.name] - exact) <= 0.5 + 1e-9 * max(1.0, abs(exact)), (quantity, sig, raw)
