"""The fleet run's output tables: their schemas, and Parquet files written so that a kill leaves none half.

Folder `--out DIR` of `torquecomp fleet run`:

- `drives.parquet`: one row per drive (`DRIVE_SCHEMA`), by vehicle and drive;
- `periods.parquet`: Ĉ at the end of each adaptation period (`PERIOD_SCHEMA`), by vehicle and time;
- `fleet.json`: what the run was (source, version, counts, complete or not, unfinished vehicles);
- `parts/drives/KEY.parquet`, `parts/periods/KEY.parquet`: each finished vehicle's rows, written
  as soon as its last drive is replayed. A part holds its vehicle's signature in its metadata: a
  run with `--resume` skips the vehicles whose part carries the signature they have now.

Every file is written beside its place and renamed into it after an fsync (`write_table`); a
vehicle's periods part is written before its drives part, whose presence marks the vehicle done.
The two tables are removed when a run starts and rebuilt from the parts when it has finished
every vehicle, so they never hold another run's rows, nor a row twice.

Every column is deterministic except `elapsed_s` (the replay's wall time on its worker).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from firmware_py.layout import REJECTION_REASONS
from firmware_py.persistence import write_atomically

from .drive import FAULT_COUNTERS

#: Rejection reasons a drive row counts, one `rejected_<reason>` column each (`FrameCodec.rejection_counts`).
REJECTED = (*REJECTION_REASONS, "unknown_id", "timeout")
_TIME = pa.timestamp("us", tz="UTC")

#: One row per drive. Times UTC; Ĉ dimensionless; hours h; durations s.
DRIVE_SCHEMA = pa.schema(
    [
        ("vehicle_id", pa.string()),
        ("drive", pa.int32()),  # the drive's place in its vehicle's chain, from 0
        ("path", pa.string()),
        ("status", pa.string()),  # "ok" or "failed"
        ("failure", pa.string()),  # why it failed (null: ok)
        ("law", pa.string()),
        (
            "state_restart",
            pa.string(),
        ),  # why the drive started from c0, not the carried state (null: it did not)
        ("start", _TIME),  # the manifest's start, or the log's first frame (null: no calendar time)
        ("end", _TIME),
        ("engine_hours_start", pa.float64()),  # h
        ("duration_s", pa.float64()),  # the loop's running time, s
        ("frames", pa.int64()),
        ("c_hat_start", pa.float64()),
        ("c_hat_end", pa.float64()),
        ("c_sigma_end", pa.float64()),  # the law's standard uncertainty of Ĉ at the end (null: none)
        ("adapt_periods", pa.int32()),  # adaptation periods in this drive
        ("adapt_periods_total", pa.int64()),  # in the vehicle's life so far (the law's count)
        ("adapting_steps", pa.int64()),
        ("state_final", pa.string()),  # the estimator's state at the end (EstState)
        ("reason_final", pa.string()),  # and its reason (EstReason)
        *((f"rejected_{r}", pa.int64()) for r in REJECTED),
        *((name, pa.int64()) for name in FAULT_COUNTERS),
        ("trust_fault", pa.string()),
        ("malformed_lines", pa.int64()),
        ("schedule_jumps", pa.int64()),
        ("inputs_never_seen", pa.list_(pa.string())),
        ("elapsed_s", pa.float64()),  # the replay's wall time, s (not deterministic)
        ("state", pa.binary()),  # the learned state after the drive: a state file's bytes
    ]
)

#: One row per adaptation period's end.
PERIOD_SCHEMA = pa.schema(
    [
        ("vehicle_id", pa.string()),
        ("drive", pa.int32()),
        ("period", pa.int64()),  # its number in the vehicle's life (the law's count)
        ("start", _TIME),  # its first update (null: no calendar time)
        ("end", _TIME),  # its last update
        ("engine_hours", pa.float64()),  # at its end, h
        ("c_hat", pa.float64()),  # Ĉ at its end
        ("c_sigma", pa.float64()),  # the law's standard uncertainty of Ĉ then (null: none)
        ("converged", pa.bool_()),
    ]
)

#: Columns that differ between two runs of the same fleet.
NONDETERMINISTIC = frozenset({"elapsed_s"})
#: Metadata key of a part's vehicle signature.
SIGNATURE_KEY = b"torquecomp.signature"
DRIVES = "drives"
PERIODS = "periods"


def to_table(rows: Iterable[dict[str, Any]], schema: pa.Schema) -> pa.Table:
    """`rows` (dicts; times s since 1970) as a table of `schema`; absent keys are null."""
    columns: dict[str, list[Any]] = {name: [] for name in schema.names}
    for row in rows:
        for name, values in columns.items():
            value = row.get(name)
            if value is not None and schema.field(name).type == _TIME:
                value = round(value * 1e6)
            values.append(value)
    arrays = [
        pa.array(columns[f.name], type=pa.int64()).cast(f.type)
        if f.type == _TIME
        else pa.array(columns[f.name], type=f.type)
        for f in schema
    ]
    return pa.Table.from_arrays(arrays, schema=schema)


def write_table(path: Path, table: pa.Table) -> None:
    """`table` as Parquet at `path`, atomically (`persistence.write_atomically`)."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    write_atomically(path, sink.getvalue().to_pybytes(), 0o644)


def write_json(path: Path, data: dict[str, Any]) -> None:
    """`data` as indented JSON at `path`, atomically."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_atomically(path, text.encode("utf-8"), 0o644)


def part_key(vehicle_id: str) -> str:
    """A vehicle's part file name (without suffix): its ID made safe for a file name, and a digest of
    the ID so that two IDs never share one."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", vehicle_id)[:64]
    return f"{safe}-{hashlib.sha256(vehicle_id.encode()).hexdigest()[:12]}"


def part_path(out: Path, kind: str, vehicle_id: str) -> Path:
    """Where vehicle `vehicle_id`'s part of table `kind` (DRIVES or PERIODS) is."""
    return out / "parts" / kind / f"{part_key(vehicle_id)}.parquet"


def write_parts(
    out: Path, vehicle_id: str, signature: str, drives: list[dict[str, Any]], periods: list[dict[str, Any]]
) -> None:
    """A finished vehicle's two parts, the periods first: the drives part marks it done."""
    meta = {SIGNATURE_KEY: signature.encode()}
    write_table(
        part_path(out, PERIODS, vehicle_id), to_table(periods, PERIOD_SCHEMA).replace_schema_metadata(meta)
    )
    write_table(
        part_path(out, DRIVES, vehicle_id), to_table(drives, DRIVE_SCHEMA).replace_schema_metadata(meta)
    )


def part_signature(out: Path, vehicle_id: str) -> str | None:
    """The signature both of a vehicle's parts carry (None: a part missing or unreadable, or the two
    parts of different runs)."""
    found = set()
    for kind in (DRIVES, PERIODS):
        try:
            meta = pq.read_schema(part_path(out, kind, vehicle_id)).metadata or {}
        except (OSError, pa.ArrowException):
            return None
        value = meta.get(SIGNATURE_KEY)
        if value is None:
            return None
        found.add(value.decode())
    return found.pop() if len(found) == 1 else None


def combine(out: Path, vehicle_ids: Iterable[str]) -> tuple[pa.Table, pa.Table]:
    """The drives and periods tables of `vehicle_ids`' parts, in that order (rows of vehicles not
    named, left by an earlier source, are not taken)."""
    drives, periods = [], []
    for vehicle_id in vehicle_ids:
        drives.append(pq.read_table(part_path(out, DRIVES, vehicle_id), schema=DRIVE_SCHEMA))
        periods.append(pq.read_table(part_path(out, PERIODS, vehicle_id), schema=PERIOD_SCHEMA))
    d = pa.concat_tables(drives) if drives else DRIVE_SCHEMA.empty_table()
    p = pa.concat_tables(periods) if periods else PERIOD_SCHEMA.empty_table()
    return d.replace_schema_metadata(None), p.replace_schema_metadata(None)


def remove_temporaries(out: Path) -> None:
    """Remove what killed writes left (`.NAME.tmpPID` files) under `out` (the run holds its lock)."""
    for folder in (out, out / "parts" / DRIVES, out / "parts" / PERIODS):
        with contextlib.suppress(OSError):
            for stale in folder.iterdir():
                if stale.name.startswith(".") and ".tmp" in stale.name:
                    with contextlib.suppress(OSError):
                        stale.unlink()
