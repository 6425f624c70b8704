"""`vcan-sim fleet`: a fleet of simulated P2 hybrids, each with an engine of its own, and its truth.

For `torquecomp fleet` (tests, benchmarks, demonstrations). Per vehicle, drawn from the seed:

- C at its first drive, uniform in `FleetSpec.c0_range`;
- an ageing rate, the change of C per 100 h of engine operation, uniform in `ageing_range`
  (negative: the engine delivers less than its map says as it wears);
- a payload, uniform in [0, `payload_max_kg`] kg on the 1900 kg car (`PlantParams.mass_kg`);
- `drives` drives spread evenly over `life_hours` of engine operation, the first at 0 h: drive k
  at engine_hours = k · life_hours / drives. Between logged drives the vehicle is driven unlogged,
  as a fleet that records a sample of its drives. C is constant within a drive, at
  c0 + rate · engine_hours / 100 of its start;
- per drive: a drive cycle drawn from `FLEET_CYCLES`, cut at `duration_s` (None: the whole
  cycle), with its own bus seed (phases, jitter, noise).

The calendar: `HOURS_PER_DAY` of engine operation a day, from `EPOCH_S` (2026-01-01 00:00 UTC)
plus a start hour of the vehicle's own; a drive's log has absolute timestamps from its start.

Layout of the output folder (a `torquecomp fleet run` SOURCE either way):

- `<vehicle_id>/drive-NNN.log.gz`: candump -L, gzip; one folder per vehicle;
- `manifest.csv`: `vehicle_id,path,start,engine_hours` (path relative to the folder, start ISO
  8601 UTC, engine hours at the drive's start, h);
- `truth.csv`: per drive `TRUTH_COLUMNS`.

Drives are simulated on `jobs` processes; the output does not depend on how many.
"""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import io
import math
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vcan_sim.frames import build_packers, load_database
from vcan_sim.offline import run_offline
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation, default_duration_s
from vcan_sim.stream import EcuBehaviour

#: The drive cycles a fleet's drives are drawn from.
FLEET_CYCLES = ("udds", "hwfet", "us06", "wltc")
#: Calendar time of engine hour 0 of every vehicle, s since 1970 (2026-01-01 00:00 UTC).
EPOCH_S = 1_767_225_600
#: Engine operation per calendar day, h.
HOURS_PER_DAY = 2.0
#: Columns of truth.csv, one row per drive.
TRUTH_COLUMNS = (
    "vehicle_id", "drive", "path", "start", "engine_hours", "cycle", "duration_s", "seed",
    "c_true", "c0", "ageing_per_100h", "payload_kg", "mass_kg",
)  # fmt: skip
#: Columns of manifest.csv.
MANIFEST_COLUMNS = ("vehicle_id", "path", "start", "engine_hours")
#: The simulated car's test mass without payload, kg (`vcan_sim.params.PlantParams.mass_kg`).
BASE_MASS_KG = 1900.0


@dataclass(frozen=True, slots=True)
class FleetSpec:
    """What fleet to write.

    Attributes:
        vehicles: number of vehicles (≥ 1).
        drives: drives per vehicle (≥ 1).
        seed: seeds every draw (vehicles, cycles, bus behaviour).
        duration_s: each drive's length, s (None: its cycle's whole length).
        life_hours: engine hours the drives are spread over, h.
        c0_range: (low, high) of C at a vehicle's first drive.
        ageing_range: (low, high) of the ageing rate, change of C per 100 engine hours.
        payload_max_kg: largest payload, kg.
    """

    vehicles: int
    drives: int
    seed: int = 0
    duration_s: float | None = None
    life_hours: float = 1000.0
    c0_range: tuple[float, float] = (0.85, 1.15)
    ageing_range: tuple[float, float] = (-0.03, 0.0)
    payload_max_kg: float = 300.0

    def check(self) -> None:
        """ValueError with a one-line reason for values the generator cannot use."""
        if not (1 <= self.vehicles <= 100_000 and 1 <= self.drives <= 100_000):
            raise ValueError("--vehicles and --drives must lie in [1, 100000]")
        if self.seed < 0:
            raise ValueError("--seed must not be negative")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s >= 10.0):
            raise ValueError("--duration must be at least 10 s")
        if not (math.isfinite(self.life_hours) and self.life_hours > 0.0):
            raise ValueError("--life-hours must be a positive number of hours")
        for name, (low, high) in (("--c0", self.c0_range), ("--ageing", self.ageing_range)):
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(f"{name}: LOW:HIGH with LOW <= HIGH")
        low_c = min(self.c0_range[0], self.c0_range[0] + self.ageing_range[0] * self.life_hours / 100.0)
        high_c = max(self.c0_range[1], self.c0_range[1] + self.ageing_range[1] * self.life_hours / 100.0)
        if low_c < 0.5 or high_c > 2.0:
            raise ValueError(f"C would leave [0.5, 2] over the life ({low_c:.3f} .. {high_c:.3f})")
        if not (math.isfinite(self.payload_max_kg) and 0.0 <= self.payload_max_kg <= 1000.0):
            raise ValueError("--payload-max-kg must lie in [0, 1000]")


@dataclass(frozen=True, slots=True)
class DriveSpec:
    """One drive to simulate: everything that decides its log (and its truth row)."""

    vehicle_id: str
    drive: int
    path: str  # relative to the fleet's folder
    start_s: int  # s since 1970
    engine_hours: float
    cycle: str
    duration_s: float
    seed: int
    c_true: float
    c0: float
    ageing_per_100h: float
    payload_kg: float

    def truth_row(self) -> list[str]:
        """The drive's row of truth.csv (`TRUTH_COLUMNS`)."""
        return [
            self.vehicle_id, str(self.drive), self.path, iso_utc(self.start_s), repr(self.engine_hours),
            self.cycle, repr(self.duration_s), str(self.seed), repr(self.c_true), repr(self.c0),
            repr(self.ageing_per_100h), repr(self.payload_kg), repr(BASE_MASS_KG + self.payload_kg),
        ]  # fmt: skip


def iso_utc(t_s: float) -> str:
    """`t_s` (s since 1970) as ISO 8601 UTC, to the second: 2026-01-01T08:00:00Z."""
    return dt.datetime.fromtimestamp(t_s, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def plan(spec: FleetSpec) -> list[DriveSpec]:
    """Every drive of the fleet, vehicle by vehicle and in time order (pure: the seed decides all)."""
    spec.check()
    rng = np.random.default_rng(spec.seed)
    width = max(4, len(str(spec.vehicles)))
    drives: list[DriveSpec] = []
    for v in range(spec.vehicles):
        vehicle_id = f"V{v + 1:0{width}d}"
        c0 = float(rng.uniform(*spec.c0_range))
        rate = float(rng.uniform(*spec.ageing_range))
        payload = float(rng.uniform(0.0, spec.payload_max_kg))
        start_hour = float(rng.uniform(6.0, 18.0))
        for k in range(spec.drives):
            hours = k * spec.life_hours / spec.drives
            cycle = FLEET_CYCLES[int(rng.integers(len(FLEET_CYCLES)))]
            seed = int(rng.integers(0, 2**31 - 1))
            duration = default_duration_s(cycle) if spec.duration_s is None else spec.duration_s
            days = hours / HOURS_PER_DAY
            start = EPOCH_S + round(days * 86_400.0 + start_hour * 3600.0)
            drives.append(
                DriveSpec(
                    vehicle_id,
                    k,
                    f"{vehicle_id}/drive-{k:03d}.log.gz",
                    start,
                    hours,
                    cycle,
                    float(duration),
                    seed,
                    c0 + rate * hours / 100.0,
                    c0,
                    rate,
                    payload,
                )
            )
    return drives


def simulate_drive(drive: DriveSpec, out: Path) -> int:
    """Simulate `drive` and write its log (gzip, written beside and renamed into place: a killed
    generator leaves no half log); returns its frames."""
    scenario = ScenarioConfig(
        drive.cycle,
        drive.duration_s,
        CProfile(drive.c_true, drive.c_true, drive.duration_s),
        payload_kg=drive.payload_kg,
    )
    sim = build_simulation(scenario)
    packers = build_packers(load_database())
    text = io.StringIO()
    stats = run_offline(
        sim, packers, EcuBehaviour(drive.seed), drive.duration_s, text, None, "vcan0", drive.start_s
    )
    path = out / drive.path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    # the final name and mtime 0 in the header: the same fleet gives the same bytes
    with (
        open(tmp, "wb") as raw,
        gzip.GzipFile(path.name, mode="wb", compresslevel=6, fileobj=raw, mtime=0) as gz,
    ):
        gz.write(text.getvalue().encode("ascii"))
    os.replace(tmp, path)
    return stats.frames


def _simulate_job(job: tuple[DriveSpec, Path]) -> int:
    return simulate_drive(*job)


def write_fleet(
    spec: FleetSpec, out: Path, jobs: int = 1, on_drive: Callable[[int], None] | None = None
) -> list[DriveSpec]:
    """Plan the fleet, simulate every drive into `out` on `jobs` processes, write manifest.csv and
    truth.csv (last, so that a complete manifest means complete logs); `on_drive(frames)` after
    each drive. Returns the plan."""
    drives = plan(spec)
    out.mkdir(parents=True, exist_ok=True)
    for frames in _map(drives, out, jobs):
        if on_drive is not None:
            on_drive(frames)
    _write_csv(out / "truth.csv", TRUTH_COLUMNS, (d.truth_row() for d in drives))
    manifest = ([d.vehicle_id, d.path, iso_utc(d.start_s), repr(d.engine_hours)] for d in drives)
    _write_csv(out / "manifest.csv", MANIFEST_COLUMNS, manifest)
    return drives


def _map(drives: list[DriveSpec], out: Path, jobs: int) -> Iterator[int]:
    work = [(d, out) for d in drives]
    if jobs <= 1:
        yield from map(_simulate_job, work)
        return
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        yield from pool.map(_simulate_job, work, chunksize=1)


def _write_csv(path: Path, header: tuple[str, ...], rows: Iterator[list[str]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="ascii", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
    os.replace(tmp, path)
