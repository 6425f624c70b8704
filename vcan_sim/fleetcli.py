"""`vcan-sim fleet`: write a simulated fleet's logs, manifest and truth (`vcan_sim.fleet`).

Exit status: 0 done, 2 bad input (one line on stderr), 1 a file cannot be written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from firmware_py.progress import Progress
from vcan_sim.cliutil import fail
from vcan_sim.fleet import FLEET_CYCLES, FleetSpec, write_fleet

PROG = "vcan-sim fleet"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        fail(PROG, message)


def _range(text: str) -> tuple[float, float]:
    """LOW:HIGH, or X for LOW = HIGH = X."""
    parts = text.split(":")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LOW:HIGH or X") from None
    if len(values) not in (1, 2):
        raise argparse.ArgumentTypeError(f"{text!r}: expected LOW:HIGH or X")
    return values[0], values[-1]


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of `vcan-sim fleet`."""
    p = _Parser(
        prog=PROG,
        description="Write a fleet of simulated P2 hybrids for `torquecomp fleet run`: one folder per "
        "vehicle with its drives' logs (candump -L, gzip), manifest.csv and truth.csv. Each vehicle "
        "has its own C, ageing rate and payload; each drive a drive cycle "
        f"({', '.join(FLEET_CYCLES)}) and bus seed of its own (docs/fleet.md).",
    )
    p.add_argument("--vehicles", type=int, required=True, metavar="N", help="number of vehicles")
    p.add_argument("--drives", type=int, required=True, metavar="M", help="drives per vehicle")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the fleet into")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of every draw (default 0)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="each drive's length, s (default: its drive cycle's whole length, 600-1800 s)",
    )
    p.add_argument(
        "--life-hours",
        type=float,
        default=1000.0,
        metavar="H",
        help="engine hours the drives are spread over, the first at 0 h (default 1000)",
    )
    p.add_argument(
        "--c0",
        type=_range,
        default=(0.85, 1.15),
        metavar="LOW:HIGH",
        help="C at the first drive (default 0.85:1.15)",
    )
    p.add_argument(
        "--ageing",
        type=_range,
        default=(-0.03, 0.0),
        metavar="LOW:HIGH",
        help="ageing rate, change of C per 100 engine hours (default -0.03:0; "
        "a negative LOW given as --ageing=-0.05:0)",
    )
    p.add_argument(
        "--payload-max-kg", type=float, default=300.0, metavar="KG", help="largest payload, kg (default 300)"
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help=f"processes simulating drives (default 1; this machine has {os.cpu_count()} CPUs)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run `vcan-sim fleet`; returns the exit status."""
    args = build_parser().parse_args(argv)
    spec = FleetSpec(
        args.vehicles, args.drives, args.seed, args.duration, args.life_hours, args.c0, args.ageing,
        args.payload_max_kg,
    )  # fmt: skip
    try:
        spec.check()
    except ValueError as exc:
        fail(PROG, str(exc))
    if not 1 <= args.jobs <= 256:
        fail(PROG, "--jobs must lie in [1, 256]")
    if args.out.exists() and not args.out.is_dir():
        fail(PROG, f"--out {args.out}: not a folder")
    progress = Progress(spec.vehicles * spec.drives, "fleet", unit="drives")
    start = time.perf_counter()
    frames = 0

    def on_drive(n: int) -> None:
        nonlocal frames
        frames += n
        progress.advance()

    try:
        write_fleet(spec, args.out, args.jobs, on_drive)
    except OSError as exc:
        fail(PROG, f"cannot write {args.out}: {exc.strerror or exc}", 1)
    finally:
        progress.close()
    sys.stderr.write(
        f"{PROG}: {spec.vehicles} vehicles x {spec.drives} drives, {frames} frames in "
        f"{time.perf_counter() - start:.1f} s; wrote {args.out / 'manifest.csv'} and "
        f"{args.out / 'truth.csv'}\n"
    )
    return 0
