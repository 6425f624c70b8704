"""`torquecomp fleet run SOURCE --out DIR` and `torquecomp fleet report DIR`: the plug-in subcommand.

Registered through the `torquecomp.commands` entry point; unavailable (one line, exit 2) where
dask[distributed] or pyarrow is not installed (`pip install torquecomp[fleet]`).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys
from pathlib import Path
from typing import Any

from firmware_py.commands import add_config_option
from firmware_py.config import Config, default_config_path, load_config
from firmware_py.errors import CommandUnavailable, TorquecompError

#: What `torquecomp fleet` needs beside the firmware: import name -> distribution.
NEEDS = {"distributed": "dask[distributed]", "pyarrow": "pyarrow"}


def add_parser(sub: Any) -> None:
    """Register `fleet` with its actions `run` and `report`."""
    missing = [dist for name, dist in NEEDS.items() if importlib.util.find_spec(name) is None]
    if missing:
        raise CommandUnavailable(f"needs {', '.join(missing)} (pip install 'torquecomp[fleet]')")
    parser = sub.add_parser(
        "fleet",
        help="replay a fleet's logs on Dask and follow each engine's C^ over its life",
        description="Replay many vehicles' logs, each vehicle's drives in time order with the learned "
        "state carried from drive to drive as the daemon carries it, vehicles in parallel on Dask "
        "distributed (docs/fleet.md).",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = actions.add_parser(
        "run",
        help="replay SOURCE into Parquet tables",
        description="SOURCE: a folder with a folder per vehicle holding its logs (any format replay "
        "reads, gzip too), or a manifest (.csv or .parquet: vehicle_id, path, start, optionally "
        "engine_hours and config). Writes DIR/drives.parquet (a row per drive) and "
        "DIR/periods.parquet (C^ at each adaptation period's end).",
    )
    p.add_argument("source", type=Path, metavar="SOURCE", help="folder tree or manifest (.csv, .parquet)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler's address (tcp://host:8786) or a scheduler file (.json); "
        "default: a LocalCluster on this machine",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"the LocalCluster's worker processes, one thread each (default: the CPUs, {os.cpu_count()})",
    )
    add_config_option(p, dbc=False)
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in DIR: vehicles finished with the same drives and configuration are "
        "not replayed again",
    )
    p.add_argument("--json", action="store_true", help="print the run's summary as one JSON object")
    p.set_defaults(func=_run)

    r = actions.add_parser(
        "report",
        help="summary, figures and drifting engines of a fleet run",
        description="Read DIR's tables; print the summary table and the vehicles whose C^ moved by more "
        "than --threshold per 100 engine hours; write the figures (PNG) into --figures.",
    )
    r.add_argument("dir", type=Path, metavar="DIR", help="a fleet run's output folder")
    r.add_argument(
        "--threshold",
        type=float,
        default=None,
        metavar="X",
        help="flag a vehicle whose C^ moves by more than X per 100 engine hours (default 0.02)",
    )
    r.add_argument("--vehicle", metavar="ID", help="draw C^ against time for this vehicle alone")
    r.add_argument(
        "--figures", type=Path, metavar="DIR", help="where the PNG figures go (default: DIR/report)"
    )
    r.add_argument(
        "--max-panels",
        type=int,
        default=24,
        metavar="N",
        help="vehicles in the small multiples, the fastest-moving first (default 24)",
    )
    r.add_argument("--json", action="store_true", help="print the report as one JSON object")
    r.set_defaults(func=_report)


def _configs(args: argparse.Namespace, wanted: set[str | None]) -> dict[str | None, tuple[Config, str]]:
    """Every configuration the vehicles name (None: --config, or the shipped one), loaded and checked
    here, with the digest of its files (the TOML, its DBC, its SecOC key file if it names one: a key
    that cannot be read is an error here, not on every worker)."""
    from .sources import config_digest

    configs: dict[str | None, tuple[Config, str]] = {}
    for name in sorted(wanted, key=lambda n: n or ""):
        path = Path(name) if name is not None else Path(args.config) if args.config else default_config_path()
        config = load_config(path)
        files = [path, config.contract.dbc]
        if config.contract.auth is not None and config.contract.auth.key_file:
            files.append(Path(config.contract.auth.key_file))  # the SecOC key decides what is accepted
        configs[name] = (config, config_digest(files))
    return configs


def _client(args: argparse.Namespace, stack: Any) -> Any:
    """The Dask client: of --scheduler's cluster, or of a LocalCluster of --workers processes."""
    from distributed import Client

    if args.scheduler is not None:
        if args.workers is not None:
            raise TorquecompError("--workers: a cluster's workers are its own (give it without --scheduler)")
        try:
            if args.scheduler.endswith(".json"):
                return stack.enter_context(Client(scheduler_file=args.scheduler, timeout="30s"))
            return stack.enter_context(Client(args.scheduler, timeout="30s"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise TorquecompError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if not 1 <= workers <= 256:
        raise TorquecompError("--workers must lie in [1, 256]")
    cluster = stack.enter_context(local_cluster(workers))
    return stack.enter_context(Client(cluster))


#: How the fleet's LocalCluster differs from Dask's defaults (docs/fleet.md):
#: - the nanny starts workers with glibc's MALLOC_TRIM_THRESHOLD_ at 64 KiB, to give memory back
#:   to the system sooner; a replay, which allocates and frees small objects at every frame, then
#:   runs about 40 % slower: unset, glibc's own trimming;
#: - the workers' statistical profiler samples every thread's stack every 10 ms: off.
WORKER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
}


def local_cluster(workers: int) -> Any:
    """A LocalCluster on loopback: `workers` processes of one thread, no dashboard, only critical
    log lines (the run reports what failed itself), `WORKER_CONFIG`."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )


def _run(args: argparse.Namespace) -> int:
    import contextlib
    import json

    from .runner import check_out, plan_jobs, run_fleet
    from .sources import load_source

    try:
        check_out(args.out, args.resume)
    except OSError as exc:
        raise TorquecompError(f"{args.out}: cannot be read ({exc.strerror or exc})") from None
    vehicles = load_source(args.source)
    jobs = plan_jobs(vehicles, _configs(args, {v.config for v in vehicles}))
    with contextlib.ExitStack() as stack:
        client = _client(args, stack)
        try:
            summary = run_fleet(jobs, args.out, str(args.source.resolve()), client, args.resume)
        except KeyboardInterrupt:
            print(
                f"torquecomp fleet: interrupted; finished vehicles are kept in {args.out}: "
                "run again with --resume to continue",
                file=sys.stderr,
            )
            return 130
        except OSError as exc:  # a disk full, a folder gone: what is finished stays
            print(
                f"torquecomp fleet: error: writing into {args.out} failed ({exc.strerror or exc}); "
                "finished vehicles are kept: --resume continues once it can be written",
                file=sys.stderr,
            )
            return 1
    done = summary.drives - summary.skipped_drives
    if args.json:
        json.dump(
            {
                "vehicles": summary.vehicles,
                "drives": summary.drives,
                "skipped_vehicles": summary.skipped_vehicles,
                "skipped_drives": summary.skipped_drives,
                "failed_drives": summary.failed_drives,
                "unfinished": summary.unfinished,
                "wall_s": summary.wall_s,
                "drives_per_s": done / summary.wall_s if summary.wall_s > 0 else None,
            },
            sys.stdout,
        )
        print()
    else:
        skipped = f", {summary.skipped_vehicles} vehicles found done" if summary.skipped_vehicles else ""
        print(
            f"{summary.vehicles} vehicles, {summary.drives} drives ({done} replayed{skipped}) in "
            f"{summary.wall_s:.1f} s; {summary.failed_drives} drives failed"
        )
    if summary.unfinished:
        for vid, why in summary.unfinished.items():
            print(f"torquecomp fleet: error: vehicle {vid} unfinished: {why}", file=sys.stderr)
        print(f"torquecomp fleet: run again with --resume {args.out} to finish them", file=sys.stderr)
        return 1
    print(f"wrote {args.out / 'drives.parquet'} and {args.out / 'periods.parquet'}", file=sys.stderr)
    return 0


def _report(args: argparse.Namespace) -> int:
    import json

    from .report import DEFAULT_THRESHOLD_PER_100H, build_report, draw_figures, render_text

    threshold = DEFAULT_THRESHOLD_PER_100H if args.threshold is None else args.threshold
    if not threshold > 0.0:
        raise TorquecompError("--threshold must be a positive change of C^ per 100 h")
    report = build_report(args.dir, threshold)
    if args.vehicle is not None and args.vehicle not in report.vehicles:
        raise TorquecompError(f"--vehicle {args.vehicle}: not in {args.dir}")
    folder = args.figures or args.dir / "report"
    try:
        figures = draw_figures(report, folder, args.vehicle, args.max_panels)
    except OSError as exc:
        raise TorquecompError(f"{folder}: cannot write the figures ({exc.strerror or exc})") from None
    if args.json:
        json.dump({**report.as_dict(), "figures": [str(f) for f in figures]}, sys.stdout)
        print()
    else:
        print(render_text(report))
        print(f"wrote {', '.join(str(f) for f in figures)}", file=sys.stderr)
    return 0
