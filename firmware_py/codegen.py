"""Per-message decoders generated at start-up: the codec's hot path as straight-line Python.

`compile_decoder` turns one compiled `RxMessage` (its fields' shifts, masks, signs, ranges
and affine conversions to SI, its integrity rule) into a function ``decode(data, t_s) ->
bool`` whose constants are literals, as cantools compiles its codecs when a database
loads. The function runs the checks of `firmware_py.codec` in the same order, counts a
rejection in ``rx.rejected`` and returns False before any value is written, or writes
every value and returns True. Its source is kept in ``rx.source`` for inspection.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from .integrity import IntegrityProfile
from .measurement import Measurement

if TYPE_CHECKING:
    from .codec import RxMessage

#: Rejection reasons, in the order they are checked (index = the counter slot in ``rx.rejected``).
REJECTION_REASONS = ("length", "checksum", "counter", "nan", "range")
_LENGTH, _CHECKSUM, _COUNTER, _NAN, _RANGE = range(len(REJECTION_REASONS))

Decoder = Callable[[bytes | bytearray, float], bool]


def _word(big_endian: bool) -> str:
    return "be" if big_endian else "le"


def compile_decoder(rx: RxMessage, m: Measurement, combine_net: bool) -> Decoder:
    """The decoder of `rx`, writing into `m`; `combine_net` recomputes T'_e_net from its parts."""
    lines = ["def decode(data, t_s):"]
    emit = lines.append
    emit(f"    if len(data) != {rx.length}:")
    emit(f"        rejected[{_LENGTH}] += 1")
    emit("        return False")
    emit('    le = int.from_bytes(data, "little")')
    if rx.needs_be:
        emit('    be = int.from_bytes(data, "big")')
    if rx.check_checksum:
        cf = rx.checksum_field
        assert cf is not None
        emit(f"    if ({_word(cf.big_endian)} >> {cf.shift}) & {cf.mask} != check(data):")
        emit(f"        rejected[{_CHECKSUM}] += 1")
        emit("        return False")
    if rx.check_counter:
        kf = rx.counter_field
        assert kf is not None
        inline = type(rx.profile).next_counter is IntegrityProfile.next_counter
        successor = (
            f"(last + {rx.profile.counter_step}) % {rx.counter_modulus}"
            if inline
            else f"next_counter(last, {rx.counter_modulus})"
        )
        limit = rx.counter_limit
        emit(f"    counter = ({_word(kf.big_endian)} >> {kf.shift}) & {kf.mask}")
        emit("    last = rx.last_counter")
        emit("    rx.last_counter = counter")
        emit("    if last >= 0:")
        emit("        if counter == last:")
        emit(f"            rx.counter_fail = min(rx.counter_fail + 1, {limit})")
        emit(f"            rejected[{_COUNTER}] += 1")
        emit("            return False")
        emit(f"        if counter != {successor}:")
        emit(f"            rx.counter_fail = min(rx.counter_fail + 1, {limit})")
        emit("            rx.counter_skips += 1")
        emit("        elif rx.counter_fail:")
        emit("            rx.counter_fail -= 1")
        emit(f"    if rx.counter_fail >= {limit}:")
        emit(f"        rejected[{_COUNTER}] += 1")
        emit("        return False")
    constants: dict[str, Any] = {
        "rx": rx,
        "rejected": rx.rejected,
        "m": m,
        "check": rx.check,
        "next_counter": rx.profile.next_counter,
    }
    for i, f in enumerate(rx.fields):
        raw, value = f"r{i}", f"v{i}"
        emit(f"    {raw} = ({_word(f.big_endian)} >> {f.shift}) & {f.mask}")
        if f.is_float:
            constants[f"unpack{i}"] = f.float_struct.unpack
            constants[f"pack{i}"] = f.int_struct.pack
            emit(f"    {raw} = unpack{i}(pack{i}({raw}))[0]")
            emit(f"    if {raw} != {raw}:")
            emit(f"        rejected[{_NAN}] += 1")
            emit("        return False")
        elif f.sign_bit:
            emit(f"    if {raw} & {f.sign_bit}:")
            emit(f"        {raw} -= {f.modulus}")
        conditions = []
        natural_lo = -(f.modulus // 2) if f.sign_bit else 0
        natural_hi = (f.modulus // 2 - 1) if f.sign_bit else f.mask
        if f.is_float or f.raw_min > natural_lo:
            conditions.append(f"{raw} < {f.raw_min!r}")
        if f.is_float or f.raw_max < natural_hi:
            conditions.append(f"{raw} > {f.raw_max!r}")
        if f.lookup:
            constants[f"lookup{i}"] = f.lookup
            conditions += [f"{raw} < 0", f"{raw} >= {len(f.lookup)}"]
        if conditions:
            emit(f"    if {' or '.join(conditions)}:")
            emit(f"        rejected[{_RANGE}] += 1")
            emit("        return False")
        source = f"lookup{i}[{raw}]" if f.lookup else raw
        emit(f"    {value} = {source} * {f.gain!r} + {f.bias!r}")
        limits = []
        if math.isfinite(f.si_min):
            limits.append(f"{value} < {f.si_min!r}")
        if math.isfinite(f.si_max):
            limits.append(f"{value} > {f.si_max!r}")
        if limits:
            emit(f"    if {' or '.join(limits)}:")
            emit(f"        rejected[{_RANGE}] += 1")
            emit("        return False")
    for i, f in enumerate(rx.fields):
        emit(f"    m.{f.quantity} = {f'int(v{i})' if f.is_int else f'v{i}'}")
    if combine_net and rx.has_net_parts:
        emit(
            "    m.engine_torque_nominal_nm = m.engine_torque_indicated_nm + m.isg_torque_nm"
            " - m.engine_torque_friction_nm"
        )
    emit("    m.t_s = t_s")
    emit("    rx.accepted += 1")
    emit("    rx.last_rx_s = t_s")
    emit("    rx.fresh = True")
    emit("    return True")
    source = "\n".join(lines) + "\n"
    namespace = dict(constants)
    exec(compile(source, f"<torquecomp decoder {rx.name}>", "exec"), namespace)
    rx.source = source
    decoder: Decoder = namespace["decode"]
    return decoder
