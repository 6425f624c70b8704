"""`vcan-sim`: the driveline simulator playing the ECUs, offline into a log or live on a bus.

`vcan-sim attack ...` (the first word) is the live attacker of `vcan_sim.attack` instead: a second
sender on a bus; `vcan-sim fleet ...` writes a simulated fleet (`vcan_sim.fleetcli`); every other
command line is the simulator's.

Exit status: 0 done, 2 bad input (one line on stderr, no traceback), 1 a runtime failure (the bus
cannot be opened, a file cannot be written).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn, TextIO

from firmware_py.secoc import FRESHNESS_MAX, KeyFileError, load_key
from firmware_py.topology import CONVENTIONAL, P2_HYBRID, TOPOLOGIES
from vcan_sim.attacks import VALUE_KINDS, Contract
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.cliutil import add_bus_options, fail
from vcan_sim.faults import STREAM_KINDS, Fault, FaultSpecError, parse_faults
from vcan_sim.frames import (
    FRESHNESS_SIGNAL,
    MAC_SIGNAL,
    FramePacker,
    build_packers,
    ecu_signals,
    load_database,
)
from vcan_sim.offline import run_offline
from vcan_sim.profiles import parse_c_true, parse_grade
from vcan_sim.recode import RecodeError, Recoder
from vcan_sim.scenarios import (
    CONVENTIONAL_SCENARIOS,
    SCENARIOS,
    ScenarioConfig,
    build_simulation,
    default_duration_s,
)
from vcan_sim.simulation import Simulation
from vcan_sim.stream import EcuBehaviour
from vcan_sim.timing import FIXED, TIMINGS

PROG = "vcan-sim"
#: The subcommand word of the live attacker (`vcan_sim.attack`).
ATTACK = "attack"
#: The subcommand word of the fleet generator (`vcan_sim.fleetcli`).
FLEET = "fleet"

_EPILOG = """\
Fleet: vcan-sim fleet --vehicles N --drives M --out DIR [--seed S] writes a simulated fleet for
torquecomp fleet run (vcan-sim fleet --help).

Live attacker: vcan-sim attack --interface virtual|socketcan [--message ENG_1] [--mode spoof|replay] ...
joins a bus as a second sender of one message, spoofed or replayed (vcan-sim attack --help).

C drift: --c-true 1.0:0.85 goes linearly from 1.00 at t = 0 to 0.85 at the end of the run.
Grade:   --grade-percent 3 (constant) or 0:0,20:4,40:0 (time s:percent, linear between points).

Fault specs (repeatable; times in s from the start, windows [T0, T1)):
  drop:MSG:P[@T0-T1]        lose frames with probability P (counter still advances)
  delay:MSG:S[@T0-T1]       frames reach the bus S seconds late
  checksum:MSG:T0-T1        wrong checksum (XOR 0xFF)
  counter-stuck:MSG:T0-T1   alive counter does not advance
  counter-skip:MSG:T0-T1    alive counter advances by 2
  length:MSG:T0-T1[:DLC]    frames sent with DLC bytes (default 7)
  silent:MSG:T0-T1          MSG not sent
  flood:LOAD[@T0-T1]        unrelated IDs up to a total bus load LOAD (fraction of 1 Mbit/s)
The fault campaign's (vcan_sim.attacks; the window on the frames' bus time):
  stuck:MSG.SIGNAL@T0-T1                SIGNAL frozen (valid checksum, running counter)
  step:MSG.SIGNAL:X@T0-T1               SIGNAL + X, in its DBC unit
  spike:MSG.SIGNAL:X[:PERIOD_S]@T0-T1   SIGNAL + X in one frame every PERIOD_S (default 1 s)
  drift:MSG.SIGNAL:X_PER_S@T0-T1        SIGNAL + X_PER_S per s since T0
  noise:MSG.SIGNAL:SIGMA@T0-T1          SIGNAL + Gaussian noise of SIGMA
  duplicate:MSG@T0-T1                   each frame twice, the copy 0.15 ms later
  reorder:MSG@T0-T1                     adjacent frames swapped in pairs
  spoof:MSG:RATE[:tracked][:SIGNAL=FACTOR]@T0-T1
                                        a second sender at RATE x MSG's rate, SIGNAL x FACTOR,
                                        its own counter or (tracked) the bus's + 1
MSG: ENG_1 ENG_2 MOT_1 TCU_1 ABS_1 HCU_1. A signing ECU (--key) signs a faulty value.

Contract: --dbc FILE plays another DBC with the same ECU messages, e.g. the CAN FD contract
torquecomp_p2_fd.dbc (24-byte FD frames, logged as ID##1DATA). --key FILE (32 hex digits or 16
raw bytes, mode 600) signs every message with SecOcFreshness and SecOcMac (docs/security.md):
freshness from --freshness-start (default 1) up by one per frame, data ID = the frame ID. Without
--key those bytes stay zero.

Offline (no --interface): writes --log (candump -L) and/or --truth (CSV) as fast as it can and
prints the speed to stderr. Live (--interface): plays the frames in real time, logs all traffic.
"""


class _Parser(argparse.ArgumentParser):
    """The command line's parser: errors are one line (`_fail`), exit status 2."""

    def error(self, message: str) -> NoReturn:
        _fail(message)


def _fail(message: str, status: int = 2) -> NoReturn:
    fail(PROG, message, status)


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    p = _Parser(
        prog=PROG,
        description=(
            "P2-hybrid driveline plant playing the ECUs of the torquecomp bus contract.\n"
            "The live attacker, a second sender on a bus: vcan-sim attack [options] (--help there)."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="paper", metavar="NAME", help=f"one of: {', '.join(SCENARIOS)}")
    p.add_argument(
        "--powertrain",
        choices=TOPOLOGIES,
        default=None,
        help="the car that drives the scenario: p2_hybrid or conventional (default: the scenario's own, "
        "the conventional car for lockup; a drive cycle takes either)",
    )
    p.add_argument("--c-true", default="1.0", metavar="X[:Y]", help="true torque constant C, or a drift X:Y")
    p.add_argument("--seed", type=int, default=0, help="seed of phases, jitter, noise, drops (default 0)")
    p.add_argument(
        "--duration", type=float, default=None, metavar="S", help="run length, s (default: scenario's)"
    )
    p.add_argument("--fault", action="append", default=[], metavar="SPEC", help="inject a fault (see below)")
    p.add_argument(
        "--noise", type=float, default=1.0, metavar="K", help="sensor noise, K x half an LSB (0: none)"
    )
    p.add_argument("--jitter-ms", type=float, default=0.3, metavar="MS", help="timestamp jitter bound, ms")
    p.add_argument(
        "--burst-ms",
        type=float,
        default=None,
        metavar="MS",
        help="every ECU samples at this phase of its cycle: one burst of frames (default: a phase per ECU)",
    )
    p.add_argument(
        "--clock-skew-ppm",
        type=float,
        default=0.0,
        metavar="PPM",
        help="each ECU but the HCU on a clock of its own, skewed by up to ±PPM (drawn from the seed):"
        " its phase slips against the supervisor's commands (default 0: one clock, fixed phases)",
    )
    p.add_argument(
        "--timing",
        choices=TIMINGS,
        default=FIXED,
        help="the ECUs' transmission timing: fixed (every message at its DBC cycle time, the default)"
        " or road (the gaps a conventional car's were logged with, drawn frame by frame: ENG_1, ENG_2,"
        " TCU_1 22-40 ms, median 33; ABS_1 3-23 ms, median 11; the P2 car's MOT_1 and HCU_1 at their"
        " cycle time). Replay a road log with the cycle times and alignment delay it needs"
        " (docs/vcan_sim.md)",
    )
    p.add_argument(
        "--grade-percent",
        default=None,
        metavar="G|T:G,...",
        help="road grade, percent (default: the scenario's own, level but for lockup's 2.5)",
    )
    p.add_argument("--payload-kg", type=float, default=0.0, metavar="KG", help="payload added to 1900 kg")
    p.add_argument(
        "--gearbox-efficiency", type=float, default=None, metavar="ETA", help="mesh efficiency in every gear"
    )
    p.add_argument("--log", default=None, metavar="FILE", help="candump -L log to write")
    p.add_argument("--truth", default=None, metavar="FILE.csv", help="true plant states at the frame rate")
    add_bus_options(p, "play live on this bus", "bus channel and log channel name", required=False)
    p.add_argument("--epoch", type=int, default=DEFAULT_EPOCH_S, metavar="S", help="log time of t = 0, s")
    p.add_argument(
        "--dbc", default=None, metavar="FILE", help="bus contract to play (default: the installed one)"
    )
    p.add_argument(
        "--contract-config",
        default=None,
        metavar="FILE",
        help="write the log in the contract this torquecomp configuration maps (a car's own DBC: "
        "examples/*.toml), each frame re-encoded from the simulator's (vcan_sim/recode.py); offline only",
    )
    p.add_argument(
        "--contract-dbc",
        default=None,
        metavar="FILE",
        help="the DBC of --contract-config, in place of its contract.dbc (as torquecomp's --dbc)",
    )
    p.add_argument(
        "--key", default=None, metavar="FILE", help="SecOC key file: sign the authenticated messages"
    )
    p.add_argument(
        "--freshness-start",
        type=int,
        default=None,
        metavar="N",
        help="first freshness value of every signed message (default 1; needs --key)",
    )
    return p


def _config(args: argparse.Namespace) -> tuple[ScenarioConfig, EcuBehaviour, float]:
    if args.scenario not in SCENARIOS:
        _fail(f"unknown scenario {args.scenario!r} (choose from {', '.join(SCENARIOS)})")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
        _fail(f"--duration must be a positive number of seconds, not {args.duration}")
    duration = args.duration if args.duration is not None else default_duration_s(args.scenario)
    if args.seed < 0:
        _fail("--seed must not be negative")
    if not (math.isfinite(args.noise) and args.noise >= 0.0):
        _fail("--noise must be a non-negative number")
    if not (math.isfinite(args.jitter_ms) and 0.0 <= args.jitter_ms <= 5.0):
        _fail("--jitter-ms must lie in [0, 5]")
    if args.burst_ms is not None and not (math.isfinite(args.burst_ms) and 0.0 <= args.burst_ms < 1000.0):
        _fail("--burst-ms must lie in [0, 1000)")
    if not (math.isfinite(args.clock_skew_ppm) and 0.0 <= args.clock_skew_ppm <= 1e4):
        _fail("--clock-skew-ppm must lie in [0, 10000]")
    if not (math.isfinite(args.payload_kg) and 0.0 <= args.payload_kg <= 1000.0):
        _fail("--payload-kg must lie in [0, 1000]")
    eta = args.gearbox_efficiency
    if eta is not None and not (math.isfinite(eta) and 0.5 <= eta <= 1.0):
        _fail("--gearbox-efficiency must lie in [0.5, 1]")
    if args.epoch < 0:
        _fail("--epoch must not be negative")
    if not args.channel or any(c.isspace() for c in args.channel):
        _fail("--channel must be a non-empty name without spaces")
    try:
        c_profile = parse_c_true(args.c_true, duration)
        grade = parse_grade(args.grade_percent) if args.grade_percent is not None else None
        topology = _topology(args)
        faults = parse_faults(args.fault, tuple(ecu_signals(topology)))
    except (ValueError, FaultSpecError) as exc:
        _fail(str(exc))
    if args.interface is None and args.log is None and args.truth is None:
        _fail("nothing to do: give --log and/or --truth (offline) or --interface (live)")
    if args.contract_dbc is not None and args.contract_config is None:
        _fail("--contract-dbc: give it with --contract-config")
    if args.contract_config is not None and args.interface is not None:
        _fail("--contract-config: offline only (--log), not on a live bus")
    if args.freshness_start is not None:
        if args.key is None:
            _fail("--freshness-start needs --key")
        if not 1 <= args.freshness_start <= FRESHNESS_MAX:
            _fail("--freshness-start must lie in [1, 2**64 - 1]")
    key = None
    if args.key is not None:
        try:
            key = load_key(args.key)
        except KeyFileError as exc:
            _fail(str(exc))
    scenario = ScenarioConfig(
        args.scenario, duration, c_profile, grade, args.payload_kg, eta, args.powertrain
    )
    burst = None if args.burst_ms is None else args.burst_ms / 1000.0
    start = 1 if args.freshness_start is None else args.freshness_start
    bus = EcuBehaviour(
        args.seed,
        args.noise,
        args.jitter_ms / 1000.0,
        faults,
        burst,
        key,
        start,
        clock_skew_ppm=args.clock_skew_ppm,
        timing=args.timing,
    )
    return scenario, bus, duration


def _topology(args: argparse.Namespace) -> str:
    """The powertrain of the run (--powertrain, or the scenario's own)."""
    if args.powertrain is not None:
        return str(args.powertrain)
    return CONVENTIONAL if args.scenario in CONVENTIONAL_SCENARIOS else P2_HYBRID


def _packers(
    args: argparse.Namespace, faults: tuple[Fault, ...]
) -> tuple[dict[str, FramePacker], Contract | None]:
    """The packers of --dbc (default: the installed contract) and, when a fault of the campaign
    needs them, its coders; a bad DBC is a one-line error."""
    db: Any = None
    topology = _topology(args)
    if args.dbc is None:
        db = load_database(topology=topology)
    else:
        path = Path(args.dbc)
        if path.exists() and not path.is_file():  # a FIFO would block the load, a device never end it
            _fail(f"--dbc {args.dbc}: not a regular file")
        try:
            db = load_database(path)
        except OSError as exc:
            _fail(f"cannot read --dbc {args.dbc}: {exc.strerror or exc}")
        except Exception as exc:  # cantools raises many unrelated types for bad input
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            _fail(f"--dbc {args.dbc}: not a DBC that cantools loads with strict=True ({text})")
    try:
        packers = build_packers(db, topology=topology)
    except ValueError as exc:
        _fail(f"--dbc {args.dbc or 'default'}: {exc}")
    if args.key is not None and not any(p.auth is not None for p in packers.values()):
        _fail(f"--key: no message of the DBC has both {FRESHNESS_SIGNAL} and {MAC_SIGNAL}")
    contract = None
    if any(f.kind in VALUE_KINDS or f.kind in STREAM_KINDS for f in faults):
        try:
            contract = Contract(db)
        except (ValueError, KeyError) as exc:
            _fail(f"--dbc {args.dbc or 'default'}: the faults cannot rewrite its messages ({exc})")
    return packers, contract


def _recoder(args: argparse.Namespace, sim: Simulation) -> Recoder | None:
    """The re-encoder into --contract-config's contract (None without it); errors are one line."""
    if args.contract_config is None:
        return None
    from firmware_py.config import default_config_path, load_config, replace_dbc
    from firmware_py.errors import TorquecompError

    try:
        source = replace_dbc(
            load_config(default_config_path(sim.topology)), Path(args.dbc) if args.dbc else None
        )
        target = load_config(args.contract_config)
        target = replace_dbc(target, Path(args.contract_dbc) if args.contract_dbc else None)
        return Recoder(source, target)
    except (TorquecompError, RecodeError, OSError) as exc:
        _fail(f"--contract-config {args.contract_config}: {exc}")


def _open(stack: ExitStack, path: str | None) -> TextIO | None:
    if path is None:
        return None
    try:
        return stack.enter_context(open(path, "w", encoding="ascii", newline="\n"))
    except OSError as exc:
        _fail(f"cannot write {path}: {exc.strerror or exc}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status. A first word `attack` runs `vcan-sim attack`,
    `fleet` runs `vcan-sim fleet`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == [ATTACK]:
        from vcan_sim import attack  # only the attacker needs it

        return attack.main(argv[1:])
    if argv[:1] == [FLEET]:
        from vcan_sim import fleetcli

        return fleetcli.main(argv[1:])
    args = build_parser().parse_args(argv)
    scenario, bus_config, duration = _config(args)
    packers, contract = _packers(args, bus_config.faults)
    try:
        sim = build_simulation(scenario)
    except ValueError as exc:  # a scenario the powertrain does not drive
        _fail(str(exc))
    with ExitStack() as stack:
        log = _open(stack, args.log)
        truth = _open(stack, args.truth)
        try:
            if args.interface is None:
                return _offline(args, sim, packers, contract, bus_config, duration, log, truth)
            return _live(args, sim, packers, contract, bus_config, duration, log, truth)
        except OSError as exc:
            _fail(f"write failed: {exc.strerror or exc}", 1)


def _offline(
    args: argparse.Namespace,
    sim: Simulation,
    packers: dict[str, FramePacker],
    contract: Contract | None,
    bus_config: EcuBehaviour,
    duration: float,
    log: TextIO | None,
    truth: TextIO | None,
) -> int:
    recoder = _recoder(args, sim)
    stats = run_offline(
        sim, packers, bus_config, duration, log, truth, args.channel, args.epoch, contract, recoder
    )
    sys.stderr.write(
        f"{PROG}: {args.scenario}: {stats.simulated_s:.1f} s simulated in {stats.wall_s:.3f} s wall "
        f"({stats.speed_factor:.0f}x real time), {stats.frames} frames\n"
    )
    return 0


def _live(
    args: argparse.Namespace,
    sim: Simulation,
    packers: dict[str, FramePacker],
    contract: Contract | None,
    bus_config: EcuBehaviour,
    duration: float,
    log: TextIO | None,
    truth: TextIO | None,
) -> int:
    import can  # only live runs need python-can

    from vcan_sim.live import LiveRunner

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            fd = any(p.is_fd for p in packers.values())
            bus = can.Bus(interface=args.interface, channel=args.channel, receive_own_messages=False, fd=fd)
        except (can.CanError, OSError, ValueError) as exc:
            _fail(f"cannot open {args.interface} bus {args.channel!r}: {exc}", 1)
        try:
            runner = LiveRunner(
                bus,
                sim,
                packers,
                bus_config,
                duration,
                stop,
                log,
                truth,
                args.channel,
                args.epoch,
                contract=contract,
            )
            stats = runner.run()
        finally:
            bus.shutdown()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    received = sum(stats.received.values())
    stopped = " (stopped)" if stats.stopped else ""
    sys.stderr.write(
        f"{PROG}: {args.scenario}: live {stats.simulated_s:.1f} s, {stats.sent} frames sent, "
        f"{received} received, max lag {stats.max_lag_s * 1000:.2f} ms{stopped}\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
