"""`vcan-sim attack`: an attacker as a process of its own on a live bus (python-can).

It joins the bus, listens to the real sender of one message and either spoofs it (a second sender
at `--rate` times the message's cycle rate, the latest real frame's values with `--scale`d signals,
its own alive counter or, `--track-counter`, the bus's + 1, a valid checksum: `attacks.Forger`) or
records its frames for `--record` s and replays them at their recorded spacing, for `--duration` s
or `--max-frames` frames. `--fd` plays the authenticated FD contract: frames of 24 bytes, a forged
frame signed with a key that is not the real one and a freshness one above the latest seen (what an
attacker without the key can do); a replay re-sends recorded frames as they are.

`LiveAttacker` owns no bus and no clock: a test gives it python-can's virtual bus and a fake clock
and drives it with `poll(0)`. Mount: `add_parser(subparsers)` registers the `attack` subcommand
(its handler is the parsed namespace's `func`); `main(argv)` runs it stand-alone.
Exit status: 0 done, 2 bad input (one line on stderr), 1 the bus cannot be opened.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from vcan_sim.attacks import Contract, Forger, MessageCoder
from vcan_sim.cliutil import add_bus_options, fail

PROG = "vcan-sim attack"
#: Longest single wait on the bus, s (bounds the reaction time to the stop event).
MAX_WAIT_S = 0.02
#: What the attacker signs forged FD frames with: any key but the real one.
ATTACKER_KEY = bytes.fromhex("00112233445566778899aabbccddeeff")


@dataclass(slots=True)
class AttackStats:
    """What an attack did: frames of the target heard and sent, sends refused, time it ran (s)."""

    heard: int = 0
    sent: int = 0
    send_errors: int = 0
    elapsed_s: float = 0.0
    stopped: bool = False


class SpoofPlan:
    """Forge a frame every `period_s` (s), the first half a period after the first real frame heard."""

    def __init__(self, forger: Forger, period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError("the spoofing period must be positive")
        self.forger = forger
        self.period_s = period_s
        self.due_s: float | None = None

    def hear(self, data: bytes, now_s: float) -> None:
        self.forger.observe(data)
        if self.due_s is None:
            self.due_s = now_s + 0.5 * self.period_s

    def next_due(self) -> float | None:
        return self.due_s

    def take(self, now_s: float) -> bytes | None:
        """The frame due at `now_s` (s), or None; the schedule moves on by one period (and skips
        periods missed by more than one, rather than sending a burst)."""
        if self.due_s is None or now_s < self.due_s:
            return None
        self.due_s += self.period_s
        if self.due_s < now_s - self.period_s:
            self.due_s = now_s + self.period_s
        return self.forger.forge()


class ReplayPlan:
    """Record the message's frames for `record_s` (s) from the first heard, then re-send them
    unchanged at their recorded spacing, over and over."""

    def __init__(self, record_s: float, cycle_s: float) -> None:
        if not record_s > 0.0:
            raise ValueError("the recording must last a positive time")
        self.record_s = record_s
        self.cycle_s = cycle_s
        self.recorded: list[tuple[float, bytes]] = []
        self.start_s: float | None = None
        self.replay_at_s: float | None = None  # when recorded frame 0 goes out again
        self.index = 0

    def hear(self, data: bytes, now_s: float) -> None:
        if self.start_s is None:
            self.start_s = now_s
        if self.replay_at_s is None:
            if now_s - self.start_s < self.record_s:
                self.recorded.append((now_s - self.start_s, data))
            elif self.recorded:
                self.replay_at_s = now_s

    def next_due(self) -> float | None:
        if self.replay_at_s is None:
            return None
        return self.replay_at_s + self.recorded[self.index][0]

    def take(self, now_s: float) -> bytes | None:
        due = self.next_due()
        if due is None or now_s < due:
            return None
        data = self.recorded[self.index][1]
        self.index += 1
        if self.index == len(self.recorded):
            assert self.replay_at_s is not None
            self.replay_at_s += self.recorded[-1][0] + self.cycle_s
            self.index = 0
        return data


class LiveAttacker:
    """Attacks `coder`'s message on `bus` by `plan` for `duration_s` (s) of `clock` (monotonic s) or
    until `max_frames` were sent. The bus must not deliver the attacker's own frames back
    (python-can's receive_own_messages=False, its default), so what it hears is the real sender."""

    def __init__(
        self,
        bus: Any,
        coder: MessageCoder,
        plan: SpoofPlan | ReplayPlan,
        duration_s: float,
        max_frames: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.coder = coder
        self.plan = plan
        self.duration_s = duration_s
        self.max_frames = max_frames
        self.clock = clock
        self.stats = AttackStats()
        self._start_s: float | None = None

    def done(self) -> bool:
        """True once the duration (from the first poll) has passed or the frame budget is spent."""
        if self._start_s is None:
            self._start_s = self.clock()
        over = self.clock() - self._start_s >= self.duration_s
        return over or (self.max_frames is not None and self.stats.sent >= self.max_frames)

    def poll(self, timeout_s: float) -> None:
        """Receive at most one frame (waiting up to `timeout_s`, s), then send what is due."""
        import can

        msg = self.bus.recv(timeout=timeout_s)
        if msg is not None and not msg.is_error_frame and msg.arbitration_id == self.coder.frame_id:
            self.stats.heard += 1
            self.plan.hear(bytes(msg.data), self.clock())
        while not self.done():
            data = self.plan.take(self.clock())
            if data is None:
                break
            message = can.Message(
                arbitration_id=self.coder.frame_id,
                data=data,
                is_extended_id=self.coder.is_extended,
                is_fd=len(data) > 8,
            )
            try:
                self.bus.send(message)
            except can.CanError:
                self.stats.send_errors += 1
                continue
            self.stats.sent += 1

    def run(self, stop: threading.Event | None = None) -> AttackStats:
        """Attack until done or `stop` is set; waits only in the bus's receive."""
        t0 = self.clock()
        while not self.done():
            if stop is not None and stop.is_set():
                self.stats.stopped = True
                break
            due = self.plan.next_due()
            wait = MAX_WAIT_S if due is None else min(max(due - self.clock(), 0.0), MAX_WAIT_S)
            self.poll(wait)
        self.stats.elapsed_s = self.clock() - t0
        return self.stats


# --- the command line --------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """The command line's parser: errors are one line (`_fail`), exit status 2."""

    def error(self, message: str) -> NoReturn:
        _fail(message)


def _fail(message: str, status: int = 2) -> NoReturn:
    fail(PROG, message, status)


def _options(p: argparse.ArgumentParser) -> None:
    add_bus_options(p, "the bus to join", "bus channel (default vcan0)", required=True)
    p.add_argument("--message", default="ENG_1", metavar="NAME", help="the message attacked (default ENG_1)")
    p.add_argument(
        "--mode",
        choices=("spoof", "replay"),
        default="spoof",
        help="spoof (default: frames of its own) or replay (recorded frames sent again)",
    )
    p.add_argument("--rate", type=float, default=1.0, metavar="X", help="spoof: X times the message's rate")
    p.add_argument(
        "--track-counter", action="store_true", help="spoof: the bus's alive counter + 1 (default: its own)"
    )
    p.add_argument(
        "--scale",
        action="append",
        default=[],
        metavar="SIGNAL=FACTOR",
        help="spoof: send SIGNAL times FACTOR (repeatable; e.g. EngTrqNetNom=2)",
    )
    p.add_argument("--record", type=float, default=2.0, metavar="S", help="replay: record S seconds first")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="attack this long, s")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after sending N frames")
    p.add_argument(
        "--fd", action="store_true", help="the authenticated CAN FD contract (torquecomp_p2_fd.dbc)"
    )
    p.add_argument("--dbc", type=Path, default=None, metavar="FILE", help="the contract (default: installed)")
    p.add_argument("--seed", type=int, default=0, help="seeds the spoofer's own counter (default 0)")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `attack` on `subparsers`; the parsed namespace's `func(args)` runs it."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "attack", help="a second sender on a live bus: spoof or replay one message"
    )
    _options(p)
    p.set_defaults(func=run_args)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The stand-alone parser (`main`)."""
    p = _Parser(prog=PROG, description="A second sender on a live bus: spoof or replay one message.")
    _options(p)
    return p


def _scales(specs: Sequence[str], coder: MessageCoder) -> tuple[tuple[str, float], ...]:
    out = []
    for spec in specs:
        name, _, factor = spec.partition("=")
        if name not in coder.signal_names:
            _fail(f"--scale {spec!r}: {coder.name} has no signal {name!r}")
        try:
            x = float(factor)
        except ValueError:
            _fail(f"--scale {spec!r}: the factor {factor!r} is not a number")
        if not math.isfinite(x):
            _fail(f"--scale {spec!r}: the factor must be finite")
        out.append((name, x))
    return tuple(out)


def plan_from_args(args: argparse.Namespace) -> tuple[MessageCoder, SpoofPlan | ReplayPlan]:
    """The message and the plan the options describe; SystemExit(2) with one line for bad options."""
    import importlib.resources

    if not (math.isfinite(args.duration) and args.duration > 0.0):
        _fail("--duration must be a positive number of seconds")
    if args.max_frames is not None and args.max_frames < 1:
        _fail("--max-frames must be at least 1")
    if not (math.isfinite(args.rate) and 0.0 < args.rate <= 100.0):
        _fail("--rate must lie in (0, 100]")
    dbc = args.dbc
    if dbc is None:
        name = "torquecomp_p2_fd.dbc" if args.fd else "torquecomp_p2.dbc"
        dbc = Path(str(importlib.resources.files("torquecomp_contract") / name))
    try:
        contract = Contract.load(dbc)
    except Exception as exc:
        _fail(f"{dbc}: cannot load the contract: {str(exc).splitlines()[0] if str(exc) else exc}")
    if args.message not in contract.by_name:
        _fail(f"--message {args.message!r}: not in {dbc.name} (one of {', '.join(contract.by_name)})")
    coder = contract[args.message]
    if not coder.cycle_s > 0.0:
        _fail(f"--message {args.message}: not a cyclic message")
    plan: SpoofPlan | ReplayPlan
    if args.mode == "spoof":
        key = ATTACKER_KEY if coder.authenticated else None
        forger = Forger(coder, _scales(args.scale, coder), args.track_counter, args.seed, key)
        plan = SpoofPlan(forger, coder.cycle_s / args.rate)
    else:
        if not (math.isfinite(args.record) and args.record > 0.0):
            _fail("--record must be a positive number of seconds")
        plan = ReplayPlan(args.record, coder.cycle_s)
    return coder, plan


def run_args(args: argparse.Namespace) -> int:
    """Open the bus the options name and attack; the exit status."""
    import can

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    coder, plan = plan_from_args(args)
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, receive_own_messages=False, fd=args.fd)
    except (can.CanError, OSError, ValueError) as exc:
        _fail(f"cannot open {args.interface} bus {args.channel!r}: {exc}", 1)
    try:
        attacker = LiveAttacker(bus, coder, plan, args.duration, args.max_frames)
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            stats = attacker.run(stop)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    finally:
        bus.shutdown()
    what = f"{args.mode} {args.message}"
    if args.mode == "spoof":
        what += f" at {args.rate:g}x, {'tracked' if args.track_counter else 'own'} counter"
    sys.stderr.write(
        f"{PROG}: {what}: heard {stats.heard}, sent {stats.sent}, refused {stats.send_errors}, "
        f"{stats.elapsed_s:.1f} s{' (stopped)' if stats.stopped else ''}\n"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run `vcan-sim attack` stand-alone; returns the exit status."""
    return run_args(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
