"""`torquecomp dbc`: list the bus contract, check a DBC plus mapping, decode a log through the codec,
print the code generated for the contract."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from array import array
from collections.abc import Sequence
from typing import Any

from ..candump import ChannelFilter
from ..codec import REJECTION_REASONS, FrameCodec, load_dbc
from ..config import Config
from ..dbcdecode import UNCHECKED, DecodedFrame, SignalDecoder
from ..errors import LogFormatError, TorquecompError
from ..generated import GeneratedSource, source_of
from ..logs import LogStats, read_frames
from ..measurement import QUANTITY_UNITS
from . import add_config_option, add_log_arguments, add_log_channel_option, config_from


def add_parser(sub: Any) -> None:
    """Register `dbc` and its actions."""
    parser = sub.add_parser(
        "dbc", help="list, check, decode a log through the bus contract, or show the code generated from it"
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = actions.add_parser("list", help="list the contract's messages and signals, and what each maps to")
    add_config_option(p)
    p.set_defaults(func=_list)

    p = actions.add_parser("check", help="validate the DBC and the configuration's mapping against it")
    add_config_option(p)
    p.set_defaults(func=_check)

    p = actions.add_parser(
        "decode",
        help="decode a log: through the codec, with rejection counts; or with any DBC, signal by signal",
        description="Without --dbc or --signals: every frame through the configured codec, then a "
        "table of accepted and rejected frames per message and the decoded quantities' ranges. "
        "With --dbc FILE (any DBC) or --signals: every frame of a message the DBC defines, decoded "
        "as cantools decode does, one line each; with --config as well, the messages its mapping "
        "reads also get the codec's validity checks, and each line says the verdict.",
    )
    add_log_arguments(p)
    add_log_channel_option(p)
    add_config_option(p)
    p.add_argument(
        "--signals",
        nargs="+",
        metavar="NAME",
        help="decode only these signals (SIGNAL, or MESSAGE.SIGNAL); implies the signal-by-signal view",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object instead of tables; in the signal-by-signal view one JSON object per "
        "frame (JSON Lines), enumerated values as numbers",
    )
    p.add_argument(
        "--gaps",
        action="store_true",
        help="instead of the frames, each message's gaps between consecutive frames (1st percentile, "
        "median, 99th percentile, ms): the cycle times a DBC without GenMsgCycleTime needs "
        "([contract.messages.NAME] cycle_time_s); implies the signal-by-signal view",
    )
    p.set_defaults(func=_decode)

    p = actions.add_parser(
        "show-code", help="print the decoders, encoders and timeout check generated for the contract"
    )
    add_config_option(p)
    p.add_argument("message", metavar="MESSAGE", nargs="?", help="only this message's decoder or encoder")
    p.set_defaults(func=_show_code)


def _codec(config: Config) -> FrameCodec:
    return FrameCodec.from_contract(config.contract, config.vehicle)


def _mapping_index(config: Config) -> dict[tuple[str, str], str]:
    index = {(r.message, r.signal): f"<- {q}" for q, r in config.contract.inputs.items()}
    index.update({(r.message, r.signal): f"-> {q}" for q, r in config.contract.outputs.items()})
    return index


def _list(args: argparse.Namespace) -> int:
    config = config_from(args)
    if args.dbc is not None and not args.config:
        # any DBC on its own: the shipped mapping is the project's DBC's, not this one's
        dbc = load_dbc(config.contract.dbc, strict=config.contract.dbc_strict)
        mapped: dict[tuple[str, str], str] = {}
        print(f"DBC {config.contract.dbc}  (no mapping: name one with --config)")
    else:
        dbc = _codec(config).dbc
        mapped = _mapping_index(config)
        print(f"DBC {config.contract.dbc}  (profile {config.contract.profile})")
    for message in dbc.messages:
        cycle = f"{message.cycle_time} ms" if message.cycle_time else "no cycle time"
        ident = f"0x{message.frame_id:08X}" if message.is_extended_frame else f"0x{message.frame_id:03X}"
        senders = ",".join(message.senders) or "-"
        print(f"{ident} {message.name:<8} {message.length} B  {cycle:<8} from {senders}")
        for s in message.signals:
            order = "LE" if s.byte_order == "little_endian" else "BE"
            sign = "s" if s.is_signed else "u"
            unit = s.unit or ""
            rng = f"[{s.minimum:g}, {s.maximum:g}]" if s.minimum is not None and s.maximum is not None else ""
            print(
                f"    {s.name:<18} bit {s.start:>2} len {s.length:>2} {order} {sign}  x{s.scale:g}"
                f"{'+' + format(s.offset, 'g') if s.offset else ''} {unit:<5} {rng:<22}"
                f" {mapped.get((message.name, s.name), '')}"
            )
    return 0


def _check(args: argparse.Namespace) -> int:
    config = config_from(args)
    codec = _codec(config)
    print(
        f"OK: {config.source}: DBC {config.contract.dbc}: {len(codec.rx)} messages read, "
        f"{len(codec.tx)} sent, {len(config.contract.inputs)} inputs and "
        f"{len(config.contract.outputs)} outputs mapped"
    )
    return 0


def decode_log(
    config: Config, log: str, fmt: str | None = None, channel: str = ""
) -> tuple[FrameCodec, LogStats, dict[str, list[float]]]:
    """Run every frame of `log` (format `fmt` when its suffix does not say it, or for "-") through a
    fresh codec, checking timeouts at each frame's time.

    Returns the codec (with its counts), the log statistics and, per quantity, [min, max, last].
    Raises `LogFormatError` for a log that could not be read up to a single frame, or of which over
    half the lines are malformed.
    """
    codec = _codec(config)
    stats = LogStats()
    ranges = {q: [math.inf, -math.inf, math.nan] for q in QUANTITY_UNITS}
    m = codec.measurement
    next_check = -math.inf
    period = config.loop.period_s
    for t_s, key, data in read_frames(log, stats, fmt, codec.channel_filter(channel)):
        if t_s >= next_check:
            codec.check_timeouts(t_s)
            next_check = t_s + period
        if codec.decode(key, data, t_s):
            # Only what this frame carried (and the net torque combined from its parts).
            for field in codec.rx[key].fields:
                _track(ranges[field.quantity], float(getattr(m, field.quantity)))
            if codec.rx[key].has_net_parts:
                _track(ranges["engine_torque_nominal_nm"], m.engine_torque_nominal_nm)
    if stats.error and not stats.frames:
        raise LogFormatError(stats.error)
    stats.check_not_mostly_malformed(log)
    return codec, stats, ranges


def _track(row: list[float], value: float) -> None:
    if value < row[0]:
        row[0] = value
    if value > row[1]:
        row[1] = value
    row[2] = value


def _decode(args: argparse.Namespace) -> int:
    if args.dbc is not None or args.signals or args.gaps:
        return _decode_signals(args)
    config = config_from(args)
    try:
        codec, stats, ranges = decode_log(config, args.log, args.format, args.channel)
    except KeyboardInterrupt:
        print(f"torquecomp dbc: interrupted: {args.log} not decoded to its end", file=sys.stderr)
        return 130
    report = {
        "log": args.log,
        "frames": stats.frames,
        "accepted": sum(row["accepted"] for row in codec.per_message().values()),
        "rejected": {k: v for k, v in codec.rejection_counts().items()},
        "malformed_lines": stats.malformed,
        "skipped_frames": stats.skipped,
        "other_channel_frames": stats.other_channel,
        "read_error": stats.error or None,
        "messages": codec.per_message(),
        "quantities": {
            q: {"min": r[0], "max": r[1], "last": r[2]} for q, r in ranges.items() if r[0] <= r[1]
        },
    }
    if args.json:
        json.dump(report, sys.stdout, indent=1, allow_nan=False, default=str)
        print()
        return 0
    print(
        f"{args.log}: {stats.frames} frames, {report['accepted']} accepted, "
        f"{codec.rejected_total()} rejected, {codec.unknown_frames} with unmapped IDs, "
        f"{stats.malformed} malformed lines"
        + (f" (first at line {stats.first_malformed_line})" if stats.malformed else "")
        + f", {stats.skipped} remote/error frames skipped"
        + (f", {stats.other_channel} of other channels" if stats.other_channel else "")
    )
    if stats.error:
        print(f"warning: {stats.error}")
    header = ["message", "frames", "accepted", *REJECTION_REASONS, "counter_skips", "timeouts"]
    print("  ".join(f"{h:>9}" for h in header))
    for name, row in codec.per_message().items():
        never = "  never seen" if not row["frames"] else ""
        print("  ".join([f"{name:>9}", *(f"{row[h]:>9}" for h in header[1:])]) + never)
    print("decoded values (SI): quantity  min  max  last")
    for q, r in report["quantities"].items():
        print(f"  {q:<28} {r['min']:>12.4f} {r['max']:>12.4f} {r['last']:>12.4f}  {QUANTITY_UNITS[q]}")
    return 0


def _decode_signals(args: argparse.Namespace) -> int:
    """`dbc decode --dbc FILE` / `--signals`: every frame of a DBC message, one line each."""
    config = config_from(args)
    # the checks only where a configuration was named: the shipped mapping fits the shipped DBC only
    codec = FrameCodec.from_contract(config.contract, config.vehicle) if args.config else None
    dbc = codec.dbc if codec is not None else load_dbc(config.contract.dbc, strict=config.contract.dbc_strict)
    decoder = SignalDecoder(
        dbc, args.signals or (), codec, choices=not args.json, period_s=config.loop.period_s
    )
    stats = LogStats()
    times: dict[str, array[float]] = {}
    try:
        channels = codec.channel_filter(args.channel) if codec is not None else None
        if channels is None and args.channel:
            channels = ChannelFilter(args.channel)
        for t_s, key, data in read_frames(args.log, stats, args.format, channels):
            frame = decoder.decode(t_s, key, data)
            if frame is None:
                continue
            if args.gaps:
                times.setdefault(frame.message, array("d")).append(frame.t_s)
            else:
                print(_frame_json(frame) if args.json else _frame_line(frame))
    except KeyboardInterrupt:
        print(f"torquecomp dbc: interrupted: {args.log} not decoded to its end", file=sys.stderr)
        return 130
    if stats.error and not stats.frames:
        raise LogFormatError(stats.error)
    stats.check_not_mostly_malformed(args.log)
    counts = decoder.counts
    verdicts = ", ".join(f"{k} {v}" for k, v in sorted(counts.verdicts.items()))
    print(
        f"{args.log}: {stats.frames} frames, {counts.decoded} decoded, {counts.unknown_id} with IDs "
        f"{config.contract.dbc.name} lacks, {counts.undecodable} undecodable, {stats.malformed} "
        f"malformed lines; verdicts: {verdicts or 'none'}",
        file=sys.stderr,
    )
    if stats.error:
        print(f"torquecomp dbc: warning: {stats.error}", file=sys.stderr)
    if args.gaps:
        gaps = {name: frame_gaps(t) for name, t in sorted(times.items())}
        print(json.dumps(gaps, allow_nan=False) if args.json else _gaps_table(gaps))
    return 0


def frame_gaps(times_s: Sequence[float]) -> dict[str, float | int | None]:
    """`frames`, and the gaps between consecutive frames of `times_s` (s, in log order) as
    `p01_ms`, `median_ms`, `p99_ms` (nearest-rank percentiles; None with fewer than two frames)."""
    gaps = sorted(b - a for a, b in itertools.pairwise(times_s))
    n = len(gaps)

    def rank(p: float) -> float | None:
        return None if not n else 1000.0 * gaps[min(n - 1, max(0, math.ceil(p * n) - 1))]

    return {"frames": len(times_s), "p01_ms": rank(0.01), "median_ms": rank(0.5), "p99_ms": rank(0.99)}


def _gaps_table(gaps: dict[str, dict[str, float | int | None]]) -> str:
    lines = ["message           frames   gap p01   median      p99 (ms)"]
    for name, g in gaps.items():
        cells = [
            f"{g[k]:8.2f}" if g[k] is not None else "       -" for k in ("p01_ms", "median_ms", "p99_ms")
        ]
        lines.append(f"{name:<16} {g['frames']:>7}  {'  '.join(cells)}")
    return "\n".join(lines)


def _frame_line(frame: DecodedFrame) -> str:
    ident = f"{frame.arbitration_id:08X}" if frame.is_extended else f"{frame.arbitration_id:03X}"
    head = f"({frame.t_s:.6f}) {ident}#{frame.data.hex().upper()} :: {frame.message}"
    if frame.error:
        return f"{head}: cannot decode: {frame.error}"
    values = ", ".join(
        f"{name}: {value}{' ' + frame.units[name] if frame.units.get(name) else ''}"
        for name, value in frame.signals.items()
    )
    verdict = "" if frame.verdict == UNCHECKED else f" [{frame.verdict}]"
    return f"{head}({values}){verdict}"


def _frame_json(frame: DecodedFrame) -> str:
    return json.dumps(
        {
            "t_s": frame.t_s,
            "id": frame.arbitration_id,
            "extended": frame.is_extended,
            "data": frame.data.hex().upper(),
            "message": frame.message,
            "signals": {k: (v if isinstance(v, int | float) else str(v)) for k, v in frame.signals.items()},
            "verdict": frame.verdict,
            "error": frame.error or None,
        },
        allow_nan=False,
    )


def generated_code(codec: FrameCodec, message: str | None = None) -> list[tuple[GeneratedSource, Any]]:
    """(source, function) of each generated function `codec` runs: every decoder, every encoder,
    then the timeout check; or only the decoder and encoder of `message`. The source is found
    through the function's own code object, so what is listed is what runs."""
    functions: list[Any] = [rx.decode for rx in codec.rx.values() if message in (None, rx.name)]
    functions += [tx.encode for tx in codec.tx if message in (None, tx.name)]
    if message is None:
        functions.append(codec.timeout_check)
    found = []
    for function in functions:
        source = source_of(function)
        if source is None:  # not compiled through firmware_py.generated: a bug, not a quiet gap
            raise TorquecompError(f"no generated source registered for {function.__code__.co_filename}")
        found.append((source, function))
    return found


def _bound_names(function: Any) -> str:
    """The names the generated module was given (its constants, not what it defines), one line."""
    own = function.__code__.co_filename
    names = [
        name
        for name, value in function.__globals__.items()
        if not name.startswith("__") and getattr(getattr(value, "__code__", None), "co_filename", "") != own
    ]
    return ", ".join(names)


def _show_code(args: argparse.Namespace) -> int:
    codec = _codec(config_from(args))
    code = generated_code(codec, args.message)
    if not code:
        names = [rx.name for rx in codec.rx.values()] + [tx.name for tx in codec.tx]
        raise TorquecompError(
            f"no generated code for message {args.message!r} (the codec reads or sends: {', '.join(names)})"
        )
    for i, (generated, function) in enumerate(code):
        if i:
            print()
        print(f"# {generated.filename}")
        print(f"# bound at compile time: {_bound_names(function)}")
        print(generated.source, end="")
    return 0
