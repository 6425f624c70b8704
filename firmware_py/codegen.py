"""Per-message decoders and encoders generated at start-up: the codec's hot path as straight-line Python.

`compile_decoder` turns one compiled `RxMessage` (its fields' shifts, masks, signs, ranges
and affine conversions to SI, its integrity rule) into a function ``decode(data, t_s) ->
bool`` whose constants are literals, as cantools compiles its codecs when a database
loads. The function runs the checks in the order `firmware_py.layout.REJECTION_REASONS`
gives, counts a rejection in ``rx.rejected`` and returns False before any value is written,
or writes every value and returns True. Its source is kept in ``rx.source`` and registered
by `firmware_py.generated` (tracebacks show its lines; ``torquecomp dbc show-code`` prints it).

An integer field of up to `TABLE_MAX_BITS` bits is decoded by one subscript into a table of
every bit pattern's value (`value_table`; None where the range rejects it), which replaces the
sign, range, conversion and limit arithmetic: with the shipped mapping 9 tables, 336k entries,
about 10 MB held for the process, for 5 % of a replay's instructions. Wider fields and floats
use the arithmetic. The encoders, the timeout check and (in `firmware_py.align`) the sample
aligner are generated the same way. What each costs is measured in instructions with
cachegrind (docs/perf.md), since wall-clock time on a shared machine varies by ±20 %.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .generated import compile_source
from .integrity import IntegrityProfile, LinearChecksum
from .layout import AUTH as _AUTH
from .layout import CHECKSUM as _CHECKSUM
from .layout import CONFLICT as _CONFLICT
from .layout import COUNTER as _COUNTER
from .layout import LENGTH as _LENGTH
from .layout import NAN as _NAN
from .layout import NET_TORQUE_PARTS, BitField, OutputRecord, RxField, RxMessage, TimeoutFlags, TxMessage
from .layout import RANGE as _RANGE
from .layout import Decoder as Decoder  # re-exported: the generated functions' types
from .layout import Encoder as Encoder
from .layout import TimeoutCheck as TimeoutCheck
from .measurement import SAMPLE_TIMES, Measurement
from .monitor import AUTH_FRESHNESS, AUTH_MAC, COUNTER_INTERLEAVED, COUNTER_TWO_SENDERS, RATE, InputMonitor


def _word(big_endian: bool) -> str:
    return "be" if big_endian else "le"


def _bits(word: str, shift: int, mask: int) -> str:
    """Source of the field at `shift` with `mask` in the integer named `word`."""
    return f"{word} & {mask}" if shift == 0 else f"({word} >> {shift}) & {mask}"


def _table_names(linear: LinearChecksum) -> list[str]:
    return [f"crc_t{j}" for j in range(len(linear.tables))]


def _affine(value: str, gain: float, offset: float) -> str:
    """Source of value·gain + offset, without a factor of 1 or a zero offset."""
    text = value if gain == 1.0 else f"{value} * {gain!r}"
    return text if offset == 0.0 else f"{text} + {offset!r}"


#: Integer fields up to this many bits are decoded through a table of all their values.
TABLE_MAX_BITS = 16

FieldValue = float | int | None

#: Value tables by what makes two fields decode alike (a handful per vehicle, kept for the process).
_TABLES: dict[tuple[Any, ...], tuple[FieldValue, ...]] = {}


def value_table(f: RxField) -> tuple[FieldValue, ...]:
    """The decoded value of every bit pattern of integer field `f` (index: the pattern), as the
    generated arithmetic computes it: SI (an int for an integer quantity, or where the conversion
    is the identity), None where the DBC range, the lookup or the mapping's SI limits reject it.
    Shared by the fields that decode alike; built with numpy (the same IEEE operations, one
    rounding each, as the Python expressions: tests/test_codec.py compares the two)."""
    key = (
        f.sign_bit,
        f.modulus,
        f.mask,
        f.raw_min,
        f.raw_max,
        f.lookup,
        f.gain,
        f.bias,
        f.si_min,
        f.si_max,
        f.above,
        f.is_int,
    )
    table = _TABLES.get(key)
    if table is not None:
        return table
    bits = np.arange(f.mask + 1, dtype=np.int64)
    r = np.where(bits & f.sign_bit, bits - f.modulus, bits) if f.sign_bit else bits
    ok = (r >= f.raw_min) & (r <= f.raw_max)
    source: Any = r
    if f.lookup:
        ok &= (r >= 0) & (r < len(f.lookup))
        source = np.asarray(f.lookup, dtype=np.float64)[np.clip(r, 0, len(f.lookup) - 1)]
    value = source if f.gain == 1.0 else source * f.gain
    if f.bias != 0.0:
        value = value + f.bias
    ok &= (value >= f.si_min) & (value <= f.si_max)
    if f.above is not None:
        value = (value > f.above).astype(np.int64)
    if f.is_int:
        value = value.astype(np.int64)  # int(): toward zero
    table = tuple(v if good else None for v, good in zip(value.tolist(), ok.tolist(), strict=True))
    _TABLES[key] = table
    return table


_SYNDROMES: dict[tuple[Any, ...], tuple[int, ...]] = {}


def syndrome_tables(linear: LinearChecksum, shift: int, mask: int) -> tuple[tuple[int, ...], ...]:
    """Tables S_j over the whole 16-bit chunks of the payload integer such that
    constant ⊕ S_0[x_0] ⊕ S_1[x_1] ⊕ … is the computed checksum XOR the received one (the field at
    `shift` with `mask`, little-endian): zero exactly for a valid payload. A chunk the field does
    not touch keeps its table (its `keep` bits are all set); the others are built once per
    (table, keep, field)."""
    tables = []
    for j, table in enumerate(linear.tables):
        keep = (linear.keep >> (16 * j)) & 0xFFFF
        if keep == 0xFFFF:
            tables.append(table)
            continue
        key = (table, keep, shift - 16 * j, mask)
        built = _SYNDROMES.get(key)
        if built is None:
            down = shift - 16 * j  # the field's bits of chunk x: (x << 16j) >> shift
            built = tuple(
                table[x & keep] ^ (((x >> down) if down >= 0 else (x << -down)) & mask)
                for x in range(0x10000)
            )
            _SYNDROMES[key] = built
        tables.append(built)
    return tuple(tables)


def compile_decoder(
    rx: RxMessage,
    m: Measurement,
    combine_net: bool,
    monitor: InputMonitor,
    rate_per_s: float,
    burst_frames: float,
    verify: Any = None,
    watch: bool = True,
    rate_limits: Mapping[str, tuple[float, float, int]] | None = None,
    rate_sink: Callable[[int, float], None] | None = None,
) -> Decoder:
    """The decoder of `rx`, writing into `m`; `combine_net` recomputes T'_e_net from its parts.

    Every frame that passes the checksum feeds `monitor` (`firmware_py.monitor`): the rate (at most
    `rate_per_s` frames/s, `burst_frames` at once) and the counter patterns of two senders.
    `verify(data) -> status` (0: authentic and fresh, 1: MAC failed, 2: stale), when given, runs
    right after the length check, before anything of the payload is read. `watch` False leaves
    the rate and the counter patterns unwatched.

    `rate_limits` (quantity -> (largest rate of change, SI/s; step tolerance, SI; TrustFault
    code), from `firmware_py.plausibility.PlausibilityMonitor.rate_limits`): each sample of such
    a quantity is compared with the previous one of its message, |Δ| > rate·Δt + tolerance is
    reported to `rate_sink(code, t_s)` (the frame is still used: the plausibility monitor holds
    the fault, and the estimator does not adapt on it)."""
    lines = ["def decode(data, t_s):"]
    emit = lines.append
    emit(f"    if len(data) != {rx.length}:")
    emit(f"        rejected[{_LENGTH}] += 1")
    emit("        return False")
    if verify is not None:
        emit("    status = verify(data)")
        emit("    if status:")
        emit(f"        rejected[{_AUTH}] += 1")
        emit(f"        auth_failed(rx, t_s, {AUTH_MAC} if status == 1 else {AUTH_FRESHNESS})")
        emit("        return False")
    emit('    le = from_bytes(data, "little")')
    if rx.needs_be:
        emit('    be = from_bytes(data, "big")')
    syndrome: tuple[tuple[int, ...], ...] = ()
    if rx.check_checksum:
        cf = rx.checksum_field
        assert cf is not None
        if rx.linear is not None and not cf.big_endian:
            # the received checksum folded into the tables: the payload is valid iff the sum is 0
            syndrome = syndrome_tables(rx.linear, cf.shift, cf.mask)
            terms = [str(rx.linear.constant)]
            for j in range(len(syndrome)):
                top = 16 * (j + 1) >= 8 * rx.length  # `le` has no bits above this chunk
                chunk = f"le >> {16 * j}" if j else "le"
                terms.append(f"syn{j}[{chunk if top else _bits('le', 16 * j, 0xFFFF)}]")
            emit(f"    if {' ^ '.join(terms)}:")
        else:
            expected = rx.linear.expression("le", _table_names(rx.linear)) if rx.linear else "check(data)"
            emit(f"    if {_bits(_word(cf.big_endian), cf.shift, cf.mask)} != {expected}:")
        emit(f"        rejected[{_CHECKSUM}] += 1")
        emit("        return False")
    distrusted = watch or verify is not None  # a message the monitor may distrust

    def reject_if_distrusted(indent: str) -> None:
        if distrusted:
            emit(f"{indent}if t_s < rx.distrust_until_s:")
            emit(f"{indent}    rejected[{_CONFLICT}] += 1")
            emit(f"{indent}    return False")

    if watch:
        _emit_rate(emit, rate_per_s, burst_frames)
    if not rx.check_counter:
        reject_if_distrusted("    ")
    else:
        kf = rx.counter_field
        assert kf is not None
        inline = type(rx.profile).next_counter is IntegrityProfile.next_counter

        def succ(x: str) -> str:
            return (
                f"({x} + {rx.profile.counter_step}) % {rx.counter_modulus}"
                if inline
                else f"next_counter({x}, {rx.counter_modulus})"
            )

        limit = rx.counter_limit
        emit(f"    counter = {_bits(_word(kf.big_endian), kf.shift, kf.mask)}")
        emit("    last = rx.last_counter")
        emit("    rx.last_counter = counter")
        if watch:
            emit("    prev = rx.prev_counter")
            emit("    rx.prev_counter = last")
        # the expected successor first (the common case, one branch); an inline successor with a
        # step that is not a multiple of the modulus never equals `last`, another might
        repeat_possible = not inline or rx.profile.counter_step % rx.counter_modulus == 0
        not_repeat = " and counter != last" if repeat_possible else ""
        emit(f"    if counter == {succ('last')} and last >= 0{not_repeat}:")
        reject_if_distrusted("        ")
        emit("        fail = rx.counter_fail")
        emit("        if fail:")
        emit("            fail -= 1")
        emit("            rx.counter_fail = fail")
        emit(f"            if fail >= {limit}:")
        emit(f"                rejected[{_COUNTER}] += 1")
        emit("                return False")
        emit("    elif last >= 0:")
        if watch:
            # the counter patterns of two senders, off the common path
            emit("        if prev >= 0:")
            emit("            if counter == last:")
            emit(f"                if last == {succ('prev')}:")
            emit(f"                    evidence(rx, t_s, {COUNTER_TWO_SENDERS})")
            emit(f"            elif counter == {succ('prev')}:")
            emit(f"                evidence(rx, t_s, {COUNTER_INTERLEAVED})")
        reject_if_distrusted("        ")
        emit(f"        fail = min(rx.counter_fail + 1, {limit})")
        emit("        rx.counter_fail = fail")
        emit("        if counter == last:")
        emit(f"            rejected[{_COUNTER}] += 1")
        emit("            return False")
        emit("        rx.counter_skips += 1")
        emit(f"        if fail >= {limit}:")
        emit(f"            rejected[{_COUNTER}] += 1")
        emit("            return False")
        emit("    else:")
        reject_if_distrusted("        ")
        emit(f"        if rx.counter_fail >= {limit}:")
        emit(f"            rejected[{_COUNTER}] += 1")
        emit("            return False")
    constants: dict[str, Any] = {
        "rx": rx,
        "rejected": rx.rejected,
        "m": m,
        "check": rx.check,
        "next_counter": rx.profile.next_counter,
        "from_bytes": int.from_bytes,  # bound once: the attribute lookup is a tenth of a decode
        "evidence": monitor.evidence,
        "auth_failed": monitor.auth_failed,
        "verify": verify,
    }
    if rx.linear is not None:
        constants.update(zip(_table_names(rx.linear), rx.linear.tables, strict=True))
    constants.update((f"syn{j}", table) for j, table in enumerate(syndrome))
    tabled = set()

    def emit_field(i: int, f: RxField) -> None:
        """The checks and SI value `v{i}` of field `i` (four spaces in; may return False)."""
        raw, value = f"r{i}", f"v{i}"
        if not f.is_float and f.mask < 1 << TABLE_MAX_BITS:
            # every bit pattern's value (None: out of range) looked up: one subscript instead of
            # the sign, range, conversion and limit arithmetic
            constants[f"values{i}"] = value_table(f)
            tabled.add(i)
            emit(f"    {value} = values{i}[{_bits(_word(f.big_endian), f.shift, f.mask)}]")
            emit(f"    if {value} is None:")
            emit(f"        rejected[{_RANGE}] += 1")
            emit("        return False")
            return
        emit(f"    {raw} = {_bits(_word(f.big_endian), f.shift, f.mask)}")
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
        # an integer raw value against integer bounds (the same test: r < x ⟺ r < ⌈x⌉, r > x ⟺
        # r > ⌊x⌋ for integer r), which CPython compares without the mixed-type path
        if f.is_float:
            conditions += [f"{raw} < {f.raw_min!r}", f"{raw} > {f.raw_max!r}"]
        else:
            if f.raw_min > natural_lo:
                conditions.append(f"{raw} < {math.ceil(f.raw_min)}")
            if f.raw_max < natural_hi:
                conditions.append(f"{raw} > {math.floor(f.raw_max)}")
        if f.lookup:
            constants[f"lookup{i}"] = f.lookup
            conditions += [f"{raw} < 0", f"{raw} >= {len(f.lookup)}"]
        if conditions:
            emit(f"    if {' or '.join(conditions)}:")
            emit(f"        rejected[{_RANGE}] += 1")
            emit("        return False")
        source = f"lookup{i}[{raw}]" if f.lookup else raw
        emit(f"    {value} = {_affine(source, f.gain, f.bias)}")
        limits = []
        if math.isfinite(f.si_min):
            limits.append(f"{value} < {f.si_min!r}")
        if math.isfinite(f.si_max):
            limits.append(f"{value} > {f.si_max!r}")
        if limits:
            emit(f"    if {' or '.join(limits)}:")
            emit(f"        rejected[{_RANGE}] += 1")
            emit("        return False")
        if f.above is not None:
            emit(f"    {value} = 1 if {value} > {f.above!r} else 0")

    for i, f in enumerate(rx.fields):
        start = len(lines)
        emit_field(i, f)
        if f.mux is not None:
            # a multiplexed signal: only a frame whose selector carries it is a value of it
            selector, ids = f.mux
            chosen = f"sel{i} == {ids[0]}" if len(ids) == 1 else f"sel{i} in {ids!r}"
            body = ["    " + line for line in lines[start:]]
            del lines[start:]
            emit(f"    sel{i} = {_bits(_word(selector.big_endian), selector.shift, selector.mask)}")
            emit(f"    if {chosen}:")
            lines.extend(body)
            emit("    else:")
            # the value as it was: for a combined quantity its own operand, combined below
            emit(f"        v{i} = m.{f.quantity}" if f.own_cell is None else f"        v{i} = cell{i}.own")
    index = {f.quantity: i for i, f in enumerate(rx.fields)}
    for i, f in enumerate(rx.fields):
        if f.own_cell is not None:
            # a quantity computed from two signals: this one's value with the other's (this
            # frame's when it carries both, else the latest accepted)
            constants[f"cell{i}"] = f.own_cell
            at = index.get(f.own_cell.other_quantity)
            other = f"v{at}" if at is not None else f"cell{i}.other"
            emit(f"    own{i} = v{i}")
            emit(f"    v{i} = {f.own_cell.expression(f'own{i}', other)}")
    rated = [
        (i, f, rate_limits[f.quantity])
        for i, f in enumerate(rx.fields)
        if rate_limits and f.quantity in rate_limits
    ]
    if rated and rate_sink is not None:
        constants["rate"] = rate_sink
        emit("    dt = t_s - rx.last_rx_s  # since this message's previous sample (inf: none)")
        bounds: dict[tuple[float, float], str] = {}
        for i, f, (per_s, tolerance, code) in rated:
            name = bounds.get((per_s, tolerance))
            if name is None:
                name = bounds[(per_s, tolerance)] = f"lim{len(bounds)}"
                emit(f"    {name} = dt * {per_s!r} + {tolerance!r}")
            emit(f"    d = v{i} - m.{f.quantity}")
            emit(f"    if d > {name} or d < -{name}:")
            emit(f"        rate({code}, t_s)")
    for i, f in enumerate(rx.fields):
        # an integer quantity: `int()` unless the value is the raw integer itself
        already_int = (
            i in tabled
            or f.above is not None
            or (not f.lookup and not f.is_float and f.gain == 1.0 and f.bias == 0.0)
        )
        if f.own_cell is not None:
            emit(f"    cell{i}.own = own{i}")
        emit(f"    m.{f.quantity} = {f'int(v{i})' if f.is_int and not already_int else f'v{i}'}")
        for k, cell in enumerate(f.other_cells):
            # the second operand of a combined quantity: keep it, and recompute the quantity
            # unless its own signal is in this frame too (computed with this value above)
            constants[f"oc{i}_{k}"] = cell
            emit(f"    oc{i}_{k}.other = v{i}")
            if cell.quantity not in index:
                emit(f"    m.{cell.quantity} = {cell.expression(f'oc{i}_{k}.own', f'v{i}')}")
    # a part of the net torque recomputed from a second operand this frame carries (the reference
    # torque of parts sent as percentages): the net follows, though the frame carries no part
    recomputed_part = any(
        cell.quantity in NET_TORQUE_PARTS and cell.quantity not in index
        for f in rx.fields
        for cell in f.other_cells
    )
    if combine_net and (rx.has_net_parts or recomputed_part):
        emit(
            "    m.engine_torque_nominal_nm = m.engine_torque_indicated_nm + m.isg_torque_nm"
            " - m.engine_torque_friction_nm"
        )
    for attribute, prefix in SAMPLE_TIMES.items():
        combined = combine_net and rx.has_net_parts and attribute == "engine_torque_t_s"
        if combined or any(f.quantity.startswith(prefix) for f in rx.fields):
            emit(f"    m.{attribute} = t_s")
    emit("    m.t_s = t_s")
    emit("    rx.accepted += 1")
    emit("    rx.last_rx_s = t_s")
    emit("    rx.fresh = True")
    emit("    return True")
    source = "\n".join(lines) + "\n"
    namespace = compile_source(source, "decode", rx.name, dict(constants))
    rx.source = source
    decoder: Decoder = namespace["decode"]
    return decoder


def _emit_rate(emit: Callable[[str], None], rate_per_s: float, burst_frames: float) -> None:
    """Emit the input monitor's rate check of a decoder (`firmware_py.monitor`): the generic cell
    rate algorithm (GCRA, the virtual scheduling of ITU-T I.371): a frame conforms unless it comes
    more than `burst_frames` - 1 increments before its theoretical arrival time (`rx.tat`); a
    conforming one moves it on by one increment, 1 / `rate_per_s`."""
    increment = 1.0 / rate_per_s
    emit("    tat = rx.tat")
    emit("    if tat < t_s:")
    emit(f"        rx.tat = t_s + {increment!r}")
    emit(f"    elif tat - t_s > {(burst_frames - 1.0) * increment!r}:")
    emit(f"        evidence(rx, t_s, {RATE})")
    emit("    else:")
    emit(f"        rx.tat = tat + {increment!r}")


def compile_timeout_check(
    messages: Sequence[RxMessage], codec: TimeoutFlags, monitor: InputMonitor
) -> TimeoutCheck:
    """`check(now_s)`: `FrameCodec.check_timeouts` as straight-line code over `messages`, one block
    per message with its late and timeout thresholds (s) and counter limit as literals; it counts
    the events in ``codec.timeout_events`` and sets ``codec.all_fresh``, ``all_valid`` and
    ``all_current``, and ``codec.distrust`` to the gravest `EstReason` value of the messages
    distrusted at `now_s` (0: none; a distrusted message is not valid: `monitor.distrust_at`,
    called only while some message is, `monitor.until_s`)."""
    lines = ["def check(now_s):", "    current = fresh = valid = True"]
    emit = lines.append
    namespace: dict[str, Any] = {"codec": codec, "monitor": monitor, "distrust_at": monitor.distrust_at}
    for i, rx in enumerate(messages):
        r = f"rx{i}"
        namespace[r] = rx
        emit(f"    age = now_s - {r}.last_rx_s  # {rx.name}")
        emit(f"    if age > {rx.late_s!r}:")
        emit("        current = False")
        emit(f"    if not {r}.fresh:")
        emit("        fresh = valid = False")
        emit(f"    elif age > {rx.timeout_s!r}:  # fresh to stale")
        emit(f"        {r}.fresh = False")
        emit(f"        {r}.timeouts += 1")
        emit("        codec.timeout_events += 1")
        emit(f"        {r}.last_counter = -1")
        emit("        fresh = valid = False")
        emit(f"    elif {r}.counter_fail >= {rx.counter_limit}:")
        emit("        valid = False")
    emit("    if now_s < monitor.until_s:  # some message is distrusted")
    emit("        valid = False")
    emit("        codec.distrust = distrust_at(now_s)")
    emit("    else:")
    emit("        codec.distrust = 0")
    emit("    codec.all_fresh = fresh")
    emit("    codec.all_valid = valid")
    emit("    codec.all_current = current and fresh")
    source = "\n".join(lines) + "\n"
    compile_source(source, "timeout-check", "", namespace)
    check: TimeoutCheck = namespace["check"]
    return check


def compile_encoder(tx: TxMessage, out: OutputRecord) -> Encoder:
    """The encoder of `tx`: reads `out`, writes `tx.buffer` (next counter, checksum), returns it.

    Each value: SI times raw-per-SI plus the raw offset, saturated at the field's raw range (a NaN
    becomes the minimum), rounded half to even (Python's `round`), masked and shifted into place.
    A field whose value equals the one it was last encoded from keeps its bits (the bits are a
    function of the value, and equal values give equal bits, ±0 included; a NaN never equals
    itself, so it is always encoded afresh): most fields of a held estimator do not change from
    one period to the next, and the conversion with its `round` is most of an encoder's work.
    """
    fields = list(enumerate(tx.compiled))
    any_be = any(f[1] for f in tx.compiled) or (tx.counter_field is not None and tx.counter_field.big_endian)
    cells = [f"last{i}, bits{i}" for i, _ in fields]
    lines = ["def make():"]
    emit = lines.append
    lines.extend(f"    last{i} = bits{i} = nan" for i, _ in fields)
    emit("    def encode():")
    if cells:
        emit(f"        nonlocal {', '.join(cells)}")
    for i, (quantity, _big_endian, shift, mask, per_si, raw_offset, lo, hi) in enumerate(tx.compiled):
        raw = f"r{i}"
        if per_si != 1.0 or raw_offset != 0.0:  # a float after the conversion: float bounds
            lo, hi = (float(b) if float(b) == b else b for b in (lo, hi))
        emit(f"        v = out.{quantity}")
        emit(f"        if v != last{i}:")
        emit(f"            {raw} = {_affine('v', per_si, raw_offset)}")
        emit(f"            if not {raw} >= {lo!r}:  # also catches NaN")
        emit(f"                {raw} = {lo!r}")
        emit(f"            elif {raw} > {hi!r}:")
        emit(f"                {raw} = {hi!r}")
        emit(f"            bits{i} = (round({raw}) & {mask}) << {shift}")
        emit(f"            last{i} = v")
    for word in ("le", "be") if any_be else ("le",):
        parts = [f"bits{i}" for i, f in fields if _word(f[1]) == word]
        emit(f"        {word} = {' | '.join(parts) if parts else '0'}")
    kf = tx.counter_field
    if kf is not None:
        inline = type(tx.profile).next_counter is IntegrityProfile.next_counter
        successor = (
            f"(counter + {tx.profile.counter_step}) % {tx.counter_modulus}"
            if inline
            else f"next_counter(counter, {tx.counter_modulus})"
        )
        emit("        counter = tx.counter")
        emit(f"        {_word(kf.big_endian)} |= counter << {kf.shift}")
        emit(f"        tx.counter = {successor}")
    if any_be:
        emit(f'        le |= int.from_bytes(be.to_bytes({tx.length}, "big"), "little")')
    cf = tx.checksum_field
    linear = tx.linear if cf is not None and not cf.big_endian else None
    if linear is not None:
        assert cf is not None
        emit(f"        le |= (({linear.expression('le', _table_names(linear))}) & {cf.mask}) << {cf.shift}")
    emit(f'        buf[:] = le.to_bytes({tx.length}, "little")  # same length: not reallocated')
    if cf is not None and linear is None:
        emit("        crc = check(buf)")
        if tx.checksum_byte >= 0:
            emit(f"        buf[{tx.checksum_byte}] = crc")
        else:
            emit("        insert(buf, checksum_field, crc)")
    if tx.signer is not None:
        emit("        sign(buf)  # freshness and MAC, after the checksum (firmware_py.secoc)")
    emit("        return buf")
    emit("    return encode")
    namespace: dict[str, Any] = {
        "out": out,
        "tx": tx,
        "buf": tx.buffer,
        "check": tx.check,
        "next_counter": tx.profile.next_counter,
        "insert": insert_field,
        "checksum_field": cf,
        "nan": math.nan,
        "sign": tx.signer.sign if tx.signer is not None else None,
    }
    if linear is not None:
        namespace.update(zip(_table_names(linear), linear.tables, strict=True))
    source = "\n".join(lines) + "\n"
    compile_source(source, "encode", tx.name, namespace)
    tx.source = source
    encoder: Encoder = namespace["make"]()
    return encoder


def insert_field(buf: bytearray, field: BitField, value: int) -> None:
    """Write `value` into `field` of `buf`, whose bits there are zero."""
    n = len(buf)
    for bit in range(field.length):
        if (value >> bit) & 1:
            pos = field.shift + bit
            if field.big_endian:
                buf[n - 1 - pos // 8] |= 1 << (pos % 8)
            else:
                buf[pos // 8] |= 1 << (pos % 8)
