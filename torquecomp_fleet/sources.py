"""What a fleet run replays: vehicles, each with its drives in time order, from a folder tree or a manifest.

Folder tree: every folder directly under SOURCE is a vehicle, its name the vehicle's ID (hidden
folders and the files beside them are left out); every file under it (any depth, not in a hidden
folder, not hidden itself) whose suffix is a
format `torquecomp replay` reads (`firmware_py.logs.LOG_FORMATS`, gzip or not) is a drive. A
drive's start is its log's first timestamp. A vehicle's drives are in the order of their starts,
unless one of its logs has no calendar time (a first timestamp before 2000, a relative log) or none
that can be read: then all of that vehicle's drives are in the order of their paths.

Manifest (CSV with a header, or Parquet): columns `vehicle_id`, `path` (relative to the manifest's
folder, or absolute), `start` (ISO 8601, e.g. 2026-01-01T08:00:00Z, a naive time read as UTC; or s
since 1970; a Parquet timestamp), optionally `engine_hours` (the engine's operating hours at the
drive's start, h) and `config` (a configuration file for the vehicle, relative like `path`; every
drive of a vehicle names the same one or none). Drives are in the order of their starts, ties
broken by path. Any other column is ignored.
"""

from __future__ import annotations

import csv
import datetime as dt
import hashlib
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_py.errors import TorquecompError
from firmware_py.logs import LogStats, is_log_file, read_frames

#: Timestamps before this are not calendar times (a log's time since its own start), s since 1970.
CALENDAR_FROM_S = 946_684_800.0  # 2000-01-01 00:00 UTC
#: The manifest's required columns.
REQUIRED_COLUMNS = ("vehicle_id", "path", "start")


class SourceError(TorquecompError):
    """SOURCE cannot be read as a fleet: a missing column, an unreadable start, an empty tree."""


@dataclass(frozen=True, slots=True)
class DriveSource:
    """One drive: its log and what is known of it before it is replayed.

    Attributes:
        path: the log, absolute.
        start_s: its start, s since 1970 (None: unknown).
        engine_hours: the engine's operating hours at its start, h (None: unknown; the run counts
            the hours of the vehicle's earlier drives).
        size_bytes, mtime_ns: the file's size and modification time when listed (-1: no such file),
            part of the vehicle's signature: a changed log is replayed again on --resume.
    """

    path: str
    start_s: float | None
    engine_hours: float | None
    size_bytes: int
    mtime_ns: int


@dataclass(frozen=True, slots=True)
class VehicleSource:
    """A vehicle: its ID, its drives in the order they are replayed, its configuration file (None:
    the run's)."""

    vehicle_id: str
    drives: tuple[DriveSource, ...]
    config: str | None = None

    def signature(self, config_digest: str) -> str:
        """A digest of everything that decides this vehicle's results: its drives (path, start,
        hours, size, mtime) and its configuration's `config_digest`."""
        h = hashlib.sha256(f"{self.vehicle_id}\0{config_digest}\0".encode())
        for d in self.drives:
            h.update(f"{d.path}\0{d.start_s!r}\0{d.engine_hours!r}\0{d.size_bytes}\0{d.mtime_ns}\0".encode())
        return h.hexdigest()


def load_source(source: Path) -> list[VehicleSource]:
    """The vehicles of SOURCE, a folder tree or a manifest (.csv, .parquet), sorted by ID;
    `SourceError` for what cannot be read as a fleet."""
    if source.is_dir():
        vehicles = _from_tree(source)
    elif source.is_file():
        vehicles = _from_manifest(source)
    else:
        raise SourceError(f"{source}: no such folder or manifest")
    if not vehicles:
        raise SourceError(f"{source}: no vehicle with a drive (docs/fleet.md: a folder per vehicle)")
    return sorted(vehicles, key=lambda v: v.vehicle_id)


def _stat(path: Path) -> tuple[int, int]:
    try:
        st = path.stat()
    except OSError:
        return -1, -1
    return st.st_size, st.st_mtime_ns


def first_timestamp(path: Path) -> float | None:
    """The log's first frame's timestamp, s (None: no frame can be read)."""
    try:
        for t_s, _, _ in read_frames(path, LogStats()):
            return t_s
    except (TorquecompError, OSError, ValueError, EOFError):
        return None
    return None


def _natural(text: str) -> list[Any]:
    """Sort key: digits as numbers (drive-2 before drive-10)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _from_tree(root: Path) -> list[VehicleSource]:
    vehicles = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        logs = sorted(
            (
                p
                for p in folder.rglob("*")
                if p.is_file()
                and not any(part.startswith(".") for part in p.relative_to(folder).parts)
                and is_log_file(p)
            ),
            key=lambda p: _natural(str(p.relative_to(folder))),
        )
        if not logs:
            continue
        starts = [first_timestamp(p) for p in logs]
        calendar = all(s is not None and s >= CALENDAR_FROM_S for s in starts)
        drives = [
            DriveSource(str(p.resolve()), s if calendar else None, None, *_stat(p))
            for p, s in zip(logs, starts, strict=True)
        ]
        if calendar:
            drives.sort(key=lambda d: d.start_s or 0.0)  # stable: ties keep the path order
        vehicles.append(VehicleSource(folder.name, tuple(drives)))
    return vehicles


def parse_start(value: Any) -> float:
    """A manifest's start as s since 1970: ISO 8601 text (naive: UTC), a number, or a datetime;
    ValueError otherwise."""
    if isinstance(value, dt.datetime):
        stamp = value if value.tzinfo is not None else value.replace(tzinfo=dt.UTC)
        return stamp.timestamp()
    if isinstance(value, int | float) and not isinstance(value, bool):
        number = float(value)
    else:
        text = str(value).strip()
        try:
            number = float(text)
        except ValueError:
            return parse_start(dt.datetime.fromisoformat(text))
    if not math.isfinite(number):
        raise ValueError(f"{value!r} is not a time")
    return number


def _hours(value: Any) -> float | None:
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    hours = float(value)
    if not (math.isfinite(hours) and hours >= 0.0):
        raise ValueError(f"engine_hours {value!r}: not a number of hours >= 0")
    return hours


def _rows(manifest: Path) -> Iterable[Mapping[str, Any]]:
    if manifest.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(manifest)
        except Exception as exc:  # pyarrow raises its own types for unreadable files
            raise SourceError(f"{manifest}: not a Parquet file that can be read ({exc})") from None
        columns = table.column_names
        missing = [c for c in REQUIRED_COLUMNS if c not in columns]
        if missing:
            raise SourceError(
                f"{manifest}: no column {', '.join(missing)} (needs {', '.join(REQUIRED_COLUMNS)})"
            )
        import pyarrow as pa

        kind = table.schema.field("start").type
        if pa.types.is_timestamp(kind):
            # as s since 1970 (a ns timestamp has no exact datetime; a naive one is UTC)
            per_s = {"s": 1, "ms": 1_000, "us": 1_000_000, "ns": 1_000_000_000}[kind.unit]
            ticks = table.column("start").cast(pa.int64()).to_pylist()
            table = table.set_column(
                table.schema.get_field_index("start"),
                "start",
                pa.array([None if v is None else v / per_s for v in ticks], pa.float64()),
            )
        try:
            rows: list[Mapping[str, Any]] = table.to_pylist()
        except (ValueError, pa.ArrowException) as exc:
            raise SourceError(f"{manifest}: a value cannot be read ({exc})") from None
        return rows
    if manifest.suffix.lower() != ".csv":
        raise SourceError(f"{manifest}: a manifest is .csv or .parquet (or SOURCE is a folder tree)")
    try:
        with manifest.open(encoding="utf-8", newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in REQUIRED_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                needs = ", ".join(REQUIRED_COLUMNS)
                raise SourceError(f"{manifest}: no column {', '.join(missing)} in its header (needs {needs})")
            return list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SourceError(f"{manifest}: cannot be read ({exc})") from None


def _from_manifest(manifest: Path) -> list[VehicleSource]:
    base = manifest.parent
    drives: dict[str, list[DriveSource]] = {}
    configs: dict[str, str | None] = {}
    seen: set[tuple[str, str]] = set()
    for number, row in enumerate(_rows(manifest), start=2):  # line 1 is the header
        where = f"{manifest}: row {number}"
        vehicle = str(row.get("vehicle_id") or "").strip()
        rel = str(row.get("path") or "").strip()
        if not vehicle or not rel:
            raise SourceError(f"{where}: empty vehicle_id or path")
        try:
            start = parse_start(row.get("start"))
            hours = _hours(row.get("engine_hours"))
        except ValueError as exc:
            raise SourceError(f"{where}: {exc}") from None
        path = (base / rel).resolve()
        if (vehicle, str(path)) in seen:
            raise SourceError(f"{where}: {rel} listed twice for vehicle {vehicle}")
        seen.add((vehicle, str(path)))
        config_text = str(row.get("config") or "").strip()
        config = str((base / config_text).resolve()) if config_text else None
        if vehicle in configs and configs[vehicle] != config:
            raise SourceError(
                f"{where}: vehicle {vehicle} names two configurations ({configs[vehicle]}, {config})"
            )
        configs[vehicle] = config
        drives.setdefault(vehicle, []).append(DriveSource(str(path), start, hours, *_stat(path)))
    return [
        VehicleSource(v, tuple(sorted(ds, key=lambda d: (d.start_s or 0.0, _natural(d.path)))), configs[v])
        for v, ds in drives.items()
    ]


def config_digest(paths: Iterable[Path]) -> str:
    """A digest of the files a configuration is made of (its TOML, its DBC): what decides results
    beside the logs."""
    h = hashlib.sha256()
    for path in paths:
        try:
            h.update(path.read_bytes())
        except OSError as exc:
            raise SourceError(f"{path}: cannot be read ({exc.strerror or exc})") from None
        h.update(b"\0")
    return h.hexdigest()
