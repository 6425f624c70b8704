"""The fleet run: each vehicle's drives a chain of Dask tasks, vehicles in parallel, parts as they
finish.

Each drive is one task (`drive.replay_drive`) that takes the previous drive's outcome as its input:
Dask runs a vehicle's drives in order and its vehicles side by side. At most `in_flight` vehicles
are submitted at a time (`IN_FLIGHT_PER_THREAD` per worker thread), so that a fleet of thousands
holds a bounded number of tasks on the scheduler (the count follows the workers that join or leave).
The client gathers each outcome; when a vehicle's last drive is in, its parts are written
(`tables.write_parts`) and the next vehicle is submitted.

A worker that dies (SIGKILL, out of memory) costs a retry: the scheduler runs its tasks again
elsewhere, and since a drive's outcome depends only on its inputs, the output is the same. A vehicle
whose tasks fail beyond the scheduler's allowed failures (`distributed.scheduler.allowed-failures`)
is reported unfinished; `--resume` runs it again. `client=None` runs the same chains in this
process, one drive after the other (the bench's sequential reference).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_py import __version__
from firmware_py.config import Config
from firmware_py.errors import TorquecompError
from firmware_py.progress import Progress

from . import tables
from .drive import FAILED, DriveOutcome, DriveTask, replay_drive
from .sources import VehicleSource

#: Vehicles submitted at a time per worker thread.
IN_FLIGHT_PER_THREAD = 4
#: Version of fleet.json's layout.
FORMAT_VERSION = 1


class FleetError(TorquecompError):
    """The run cannot start or finish: an output folder of another run, a vehicle left unfinished."""


@dataclass(slots=True)
class RunSummary:
    """What a run did.

    Attributes:
        vehicles, drives: in the source.
        skipped_vehicles, skipped_drives: found finished in the output folder (--resume).
        failed_drives: drives whose row says "failed" (all vehicles, those skipped included).
        unfinished: vehicle ID -> why its chain did not finish (empty: the tables are complete).
        wall_s: the run's wall time, s.
    """

    vehicles: int = 0
    drives: int = 0
    skipped_vehicles: int = 0
    skipped_drives: int = 0
    failed_drives: int = 0
    unfinished: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Job:
    """A vehicle to run: its drives as tasks, and the signature its parts will carry."""

    vehicle: VehicleSource
    tasks: tuple[DriveTask, ...]
    signature: str


def plan_jobs(vehicles: list[VehicleSource], configs: dict[str | None, tuple[Config, str]]) -> list[Job]:
    """The jobs of `vehicles`, each with its configuration (`configs[vehicle.config]`: the loaded
    configuration and its digest; None: the run's)."""
    jobs = []
    for v in vehicles:
        config, digest = configs[v.config]
        tasks = tuple(
            DriveTask(v.vehicle_id, k, d.path, d.start_s, d.engine_hours, config)
            for k, d in enumerate(v.drives)
        )
        jobs.append(Job(v, tasks, v.signature(f"{digest}\0{__version__}")))
    return jobs


@contextlib.contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold `out`'s lock for the run: a second run on the same folder is refused, not interleaved."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise FleetError(f"{out}: cannot write into it ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FleetError(f"{out}: another fleet run is writing into it") from None
        yield
    finally:
        os.close(fd)


def check_out(out: Path, resume: bool) -> None:
    """FleetError unless `out` may take a run: empty or absent, or (`resume`) a fleet run's folder
    (read only: the command checks it before it starts a cluster)."""
    if out.exists() and not out.is_dir():
        raise FleetError(f"{out}: not a folder")
    if (out / "fleet.json").exists():
        if not resume:
            raise FleetError(
                f"{out}: holds a fleet run already; --resume continues it, or give another --out"
            )
    elif out.exists() and any(p.name != ".lock" for p in out.iterdir()):
        raise FleetError(f"{out}: not empty and not a fleet run's folder")


def prepare(out: Path, resume: bool) -> None:
    """`check_out`, then remove what killed writes left and the tables of an earlier run (this run
    rebuilds them once every vehicle is done)."""
    check_out(out, resume)
    tables.remove_temporaries(out)
    for name in ("drives.parquet", "periods.parquet"):
        (out / name).unlink(missing_ok=True)


def run_fleet(
    jobs: list[Job],
    out: Path,
    source: str,
    client: Any = None,
    resume: bool = False,
    on_vehicle: Callable[[str], None] | None = None,
    progress: bool = True,
) -> RunSummary:
    """Run `jobs` into `out` on `client` (a `distributed.Client`; None: in this process); see the
    module docstring. `on_vehicle(vehicle_id)` after each vehicle's parts are written. Returns the
    summary; the tables are written when every vehicle finished (`RunSummary.unfinished` empty)."""
    start = time.perf_counter()
    summary = RunSummary(vehicles=len(jobs), drives=sum(len(j.tasks) for j in jobs))
    with locked(out):
        prepare(out, resume)
        todo = [
            j
            for j in jobs
            if not (resume and tables.part_signature(out, j.vehicle.vehicle_id) == j.signature)
        ]
        summary.skipped_vehicles = len(jobs) - len(todo)
        summary.skipped_drives = summary.drives - sum(len(j.tasks) for j in todo)
        _write_meta(out, source, summary, complete=False)
        bar = Progress(summary.drives, "fleet", unit="drives", done=summary.skipped_drives)
        bar.enabled = bar.enabled and progress
        try:
            if client is None:
                _run_here(todo, out, bar, on_vehicle)
            else:
                summary.unfinished = _run_on(client, todo, out, bar, on_vehicle)
        finally:
            bar.close()
        if not summary.unfinished:
            ids = [j.vehicle.vehicle_id for j in jobs]
            drives, periods = tables.combine(out, ids)
            tables.write_table(out / "periods.parquet", periods)
            tables.write_table(out / "drives.parquet", drives)
            summary.failed_drives = sum(1 for s in drives.column("status").to_pylist() if s == FAILED)
        summary.wall_s = time.perf_counter() - start
        _write_meta(out, source, summary, complete=not summary.unfinished)
    return summary


def _finish(
    out: Path, job: Job, outcomes: list[DriveOutcome], on_vehicle: Callable[[str], None] | None
) -> None:
    rows = [o.row for o in outcomes]
    periods = [p for o in outcomes for p in o.periods]
    tables.write_parts(out, job.vehicle.vehicle_id, job.signature, rows, periods)
    if on_vehicle is not None:
        on_vehicle(job.vehicle.vehicle_id)


def _run_here(jobs: list[Job], out: Path, bar: Progress, on_vehicle: Callable[[str], None] | None) -> None:
    for job in jobs:
        outcomes: list[DriveOutcome] = []
        previous: DriveOutcome | None = None
        for task in job.tasks:
            previous = replay_drive(task, previous)
            outcomes.append(previous)
            bar.advance()
        _finish(out, job, outcomes, on_vehicle)


def _run_on(
    client: Any, jobs: list[Job], out: Path, bar: Progress, on_vehicle: Callable[[str], None] | None
) -> dict[str, str]:
    from distributed import as_completed

    def in_flight() -> int:
        """Vehicles to have submitted: per worker thread of the cluster now (workers may join late)."""
        return max(2, IN_FLIGHT_PER_THREAD * sum(client.nthreads().values()))

    waiting = iter(jobs)
    results: dict[str, list[DriveOutcome | None]] = {}
    by_vehicle: dict[str, Job] = {}
    where: dict[str, tuple[str, int]] = {}  # future key -> (vehicle, drive)
    unfinished: dict[str, str] = {}
    pending = as_completed(with_results=True, raise_errors=False)

    def submit(job: Job) -> None:
        vid = job.vehicle.vehicle_id
        by_vehicle[vid] = job
        results[vid] = [None] * len(job.tasks)
        previous = None
        for task in job.tasks:
            key = f"fleet-{tables.part_key(vid)}-{task.index}-{job.signature[:16]}"
            previous = client.submit(replay_drive, task, previous, key=key, pure=False)
            where[previous.key] = (vid, task.index)
            pending.add(previous)

    def top_up() -> None:
        while len(results) < in_flight():
            job = next(waiting, None)
            if job is None:
                return
            submit(job)

    top_up()
    for future, result in pending:
        vid, index = where.pop(future.key)
        if vid in unfinished:
            continue
        if future.status != "finished":
            unfinished[vid] = f"drive {index}: {type(result).__name__}: {result}"
            bar.advance(sum(1 for r in results[vid] if r is None))
        else:
            results[vid][index] = result
            bar.advance()
            if all(r is not None for r in results[vid]):
                _finish(out, by_vehicle[vid], [r for r in results[vid] if r is not None], on_vehicle)
            else:
                continue
        del results[vid]
        top_up()
    return unfinished


def _write_meta(out: Path, source: str, summary: RunSummary, complete: bool) -> None:
    tables.write_json(
        out / "fleet.json",
        {
            "format": FORMAT_VERSION,
            "torquecomp": __version__,
            "source": source,
            "vehicles": summary.vehicles,
            "drives": summary.drives,
            "complete": complete,
            "failed_drives": summary.failed_drives if complete else None,
            "unfinished": summary.unfinished,
            "wall_s": summary.wall_s,
        },
    )
