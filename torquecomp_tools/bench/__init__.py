"""`torquecomp bench`: accuracy, performance, hardware-in-the-loop and fault benches (needs vcan_sim).

All benches use the shipped configuration unless `--config` names another; `--json FILE`
writes the results as one JSON object; `torquecomp bench report` rebuilds the README's
Results section from those files.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
from pathlib import Path
from typing import Any

from firmware_py.commands import add_config_option, config_from
from firmware_py.errors import CommandUnavailable
from firmware_py.laws import LAWS


def add_parser(sub: Any) -> None:
    """Register `bench` and its actions; unavailable without the simulator package `vcan_sim`."""
    if importlib.util.find_spec("vcan_sim") is None:
        raise CommandUnavailable("needs the simulator package vcan_sim, which is not installed")
    parser = sub.add_parser("bench", help="measure accuracy, performance and the HIL loop")
    actions = parser.add_subparsers(dest="action", metavar="BENCH", required=True)

    p = actions.add_parser("accuracy", help="the paper's law and the default law on every case, both tiers")
    add_config_option(p, dbc=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--conventional-config",
        metavar="FILE",
        help="the configuration of the conventional car's lockup cases (default: the shipped "
        "torquecomp_conv.toml); --config is the P2 cases'",
    )
    p.add_argument(
        "--timing",
        choices=("fixed", "road"),
        default="fixed",
        help="the ECUs' transmission timing (vcan-sim --timing): fixed (the default) or road, each "
        "configuration then given the road tier's cycle times and alignment delay (docs/vcan_sim.md)",
    )
    p.add_argument(
        "--quick", action="store_true", help="paper cases and one lockup case, one seed (a smoke run)"
    )
    p.add_argument("--jobs", type=int, metavar="N", help="parallel simulations (default: one per core)")
    p.add_argument(
        "--validation",
        action="store_true",
        help="the validation set (seeds from 200001, never used while designing: 216 paper runs, "
        "72 lockup runs, 3 seeds per drive cycle and ageing) instead of the tuning set",
    )
    p.add_argument(
        "--clock-skew-ppm",
        type=_skew_ppm,
        default=0.0,
        metavar="PPM",
        help="the ECUs' clocks skewed by up to ±PPM against the HCU's (vcan-sim --clock-skew-ppm; "
        "default 0: one clock, the phases fixed)",
    )
    p.set_defaults(func=_accuracy)

    p = actions.add_parser("draws", help="which draw of a seed (ECU timing or sensor noise) moves the error")
    add_config_option(p, dbc=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--seeds", type=int, default=12, metavar="N", help="tuning seeds 1..N (default 12)")
    p.add_argument(
        "--fixed", type=int, default=1, metavar="S", help="the seed whose draw is held (default 1)"
    )
    p.add_argument("--jobs", type=int, metavar="N", help="parallel simulations (default: one per core)")
    p.set_defaults(func=_draws)

    p = actions.add_parser(
        "phases", help="the ideal tier sampled at each phase of the 10 ms control period, and period means"
    )
    add_config_option(p, dbc=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--jobs", type=int, metavar="N", help="parallel simulations (default: one per core)")
    p.set_defaults(func=_phases)

    p = actions.add_parser(
        "perf", help="step time, allocation, replay throughput against a bare cantools decode"
    )
    add_config_option(p, dbc=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--duration",
        type=float,
        default=3600.0,
        metavar="S",
        help="simulated driving in the long log, s (default 3600)",
    )
    p.set_defaults(func=_perf)

    p = actions.add_parser("hil", help="simulator and daemon over a real-time bus: latency, jitter, drops")
    add_config_option(p, dbc=False)
    p.add_argument(
        "-i",
        "--interface",
        choices=("virtual", "socketcan"),
        default="virtual",
        help="the bus: virtual (default, python-can's in-process bus) or socketcan",
    )
    p.add_argument(
        "-c", "--channel", default="torquecomp-hil", metavar="NAME", help="bus channel (e.g. vcan0)"
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write trajectory.csv, truth.csv and bench.json there (for `torquecomp plot DIR`)",
    )
    p.add_argument(
        "--scenario",
        default="paper",
        metavar="NAME",
        help=f"simulator scenario, one of: {_scenarios()} (default paper)",
    )
    p.add_argument("--c-true", type=float, default=0.77, metavar="X", help="true C (default 0.77)")
    p.add_argument("--c0", type=float, default=1.0, metavar="X", help="initial C^ (default 1.0)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, metavar="S", help="run length, s (default: the scenario's)")
    p.add_argument(
        "--flood",
        type=float,
        default=0.0,
        metavar="LOAD",
        help="add unrelated IDs up to LOAD x 1 Mbit/s in all (0.98: a full bus, ~7,800 frames/s)",
    )
    p.add_argument("--quiet", action="store_true", help="do not print C^ once a second")
    p.add_argument(
        "--no-stall-probe",
        action="store_true",
        help="do not run the machine-stall probe (a real-time process per CPU; "
        "torquecomp_tools/bench/stalls.py)",
    )
    p.set_defaults(func=_hil)

    p = actions.add_parser(
        "decompose", help="a production run's error, with chosen inputs swapped for the plant's values"
    )
    add_config_option(p, dbc=False)
    p.add_argument(
        "--scenario",
        default="wltc",
        metavar="NAME",
        help=f"simulator scenario, one of: {_scenarios()} (default wltc)",
    )
    p.add_argument("--c-true", type=float, default=0.9, metavar="X", help="true C at the start (default 0.9)")
    p.add_argument(
        "--c-end", type=float, metavar="X", help="true C at the end (an ageing run; default constant)"
    )
    p.add_argument("--c0", type=float, default=1.0, metavar="X", help="initial C^ (default 1.0)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, metavar="S", help="run length, s (default: the scenario's)")
    p.add_argument(
        "--law",
        metavar="NAME",
        help=f"adaptive law, one of: {', '.join(sorted(LAWS))} (default: the configuration's)",
    )
    p.add_argument(
        "--swap",
        action="append",
        default=[],
        metavar="GROUPS",
        help="a swap set: engine_speed, engine_torque, motor_speed, motor_torque, input_shaft, wheels "
        "(comma-separated) or all; repeat for more sets",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.set_defaults(func=_decompose)

    p = actions.add_parser(
        "instructions", help="CPU instructions per replayed frame under cachegrind (needs valgrind)"
    )
    p.add_argument("--frames", type=int, default=60_000, metavar="N", help="frames replayed (default 60000)")
    p.add_argument("--runs", type=int, default=3, metavar="N", help="repetitions (default 3)")
    p.add_argument(
        "--mode",
        choices=("replay", "decode"),
        default="replay",
        help="replay (whole loop) or decode (decoding only)",
    )
    p.add_argument(
        "--tree", type=Path, metavar="DIR", help="measure another checkout's code (e.g. a git worktree)"
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--log",
        type=Path,
        metavar="FILE",
        help="take the frames from this log (default: the perf bench's hour)",
    )
    p.add_argument(
        "--first", type=int, default=None, metavar="N", help="first frame taken (default: the 30th minute's)"
    )
    p.set_defaults(func=_instructions)

    p = actions.add_parser(
        "faults", help="the fault and attack campaign: each case detected in time or harmless"
    )
    add_config_option(p, dbc=False)
    p.add_argument(
        "--fd-config",
        type=Path,
        metavar="FILE",
        help="configuration of the authenticated FD contract (default: the shipped torquecomp_fd.toml)",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--seed", type=int, default=1001, help="first seed (default 1001, never used in tuning)")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="run seeds SEED..SEED+N-1 (default 1)")
    p.add_argument(
        "--cases", metavar="PATTERN", help="only the cases matching these comma-separated globs ('spoof-*')"
    )
    p.set_defaults(func=_faults)

    p = actions.add_parser(
        "fleet", help="the fleet replay on 1 and 2 Dask workers: drives/s, speed-up, overhead (needs [fleet])"
    )
    add_config_option(p, dbc=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--vehicles", type=int, default=8, metavar="N", help="vehicles in the fleet (default 8)")
    p.add_argument("--drives", type=int, default=4, metavar="M", help="drives per vehicle (default 4)")
    p.add_argument(
        "--duration", type=float, default=300.0, metavar="S", help="each drive's length, s (default 300)"
    )
    p.add_argument(
        "--fleet",
        type=Path,
        metavar="DIR",
        help="keep the generated fleet in DIR and reuse it from there (default: a temporary folder)",
    )
    p.add_argument(
        "--repeat",
        type=int,
        default=3,
        metavar="N",
        help="runs of each kind; the medians are reported (default 3)",
    )
    p.set_defaults(func=_fleet)

    p = actions.add_parser("report", help="rebuild the README's Results section from the benches' JSON files")
    p.add_argument("--results", type=Path, default=Path("results"), metavar="DIR")
    p.add_argument("--readme", type=Path, default=Path("README.md"), metavar="FILE")
    p.set_defaults(func=_report)


def _scenarios() -> str:
    """The simulator's scenarios, for a help text."""
    from vcan_sim.scenarios import SCENARIOS

    return ", ".join(SCENARIOS)


def _skew_ppm(text: str) -> float:
    """`--clock-skew-ppm`: a number of ppm in [0, 10000]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0.0 <= value <= 1e4):
        raise argparse.ArgumentTypeError(f"must lie in [0, 10000], not {text}")
    return value


def _accuracy(args: argparse.Namespace) -> int:
    from firmware_py.config import load_config

    from .accuracy import main

    conventional = load_config(args.conventional_config) if args.conventional_config else None
    return main(
        config_from(args),
        args.json,
        args.quick,
        args.jobs,
        args.validation,
        args.clock_skew_ppm,
        conventional_config=conventional,
        timing=args.timing,
    )


def _draws(args: argparse.Namespace) -> int:
    from .draws import main

    return main(config_from(args), args.json, args.seeds, args.fixed, args.jobs)


def _phases(args: argparse.Namespace) -> int:
    from .phases import main

    return main(config_from(args), args.json, args.jobs)


def _perf(args: argparse.Namespace) -> int:
    from .perf import main

    return main(config_from(args), args.json, args.duration)


def _hil(args: argparse.Namespace) -> int:
    from .hil import main

    return main(config_from(args), args)


def _decompose(args: argparse.Namespace) -> int:
    from .decompose import main

    return main(config_from(args), args)


def _instructions(args: argparse.Namespace) -> int:
    from .instructions import FIRST_FRAME, main

    first = args.first if args.first is not None else (0 if args.log else FIRST_FRAME)
    return main(args.json, args.frames, args.runs, args.mode, args.tree, args.log, first)


def _faults(args: argparse.Namespace) -> int:
    from .faults import main

    if args.seeds < 1:
        raise SystemExit("torquecomp bench faults: --seeds must be at least 1")
    return main(config_from(args), args.json, args.seed, args.seeds, args.cases, args.fd_config)


def _fleet(args: argparse.Namespace) -> int:
    from firmware_py.errors import TorquecompError

    if importlib.util.find_spec("distributed") is None or importlib.util.find_spec("pyarrow") is None:
        raise TorquecompError(
            "bench fleet: needs dask[distributed] and pyarrow (pip install 'torquecomp[fleet]')"
        )
    if not (1 <= args.vehicles <= 10_000 and 1 <= args.drives <= 10_000):
        raise TorquecompError("bench fleet: --vehicles and --drives must lie in [1, 10000]")
    if not (math.isfinite(args.duration) and args.duration >= 10.0):
        raise TorquecompError("bench fleet: --duration must be at least 10 s")
    if not 1 <= args.repeat <= 100:
        raise TorquecompError("bench fleet: --repeat must lie in [1, 100]")
    from .fleet import main

    return main(
        config_from(args), args.json, args.vehicles, args.drives, args.duration, args.fleet, args.repeat
    )


def _report(args: argparse.Namespace) -> int:
    from .report import update_readme

    update_readme(args.readme, args.results)
    print(f"updated {args.readme} from {args.results}/")
    return 0
