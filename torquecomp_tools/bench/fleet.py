"""`torquecomp bench fleet`: the fleet replay's throughput on 1 and 2 Dask workers, against a sequential run.

Method:

1. A fleet from `vcan-sim fleet` (`--vehicles`, `--drives`, `--duration`; seed 1): written into
   `--fleet DIR` and reused from there when it holds one of that size, else into a temporary folder.
2. The sequential reference: `runner.run_fleet` with no client, every drive in this process.
3. For 1 and then 2 workers: a LocalCluster of that many worker processes (one thread each) is
   started and warmed (each worker imports the firmware and builds a compensator once), then the
   same run is timed from the first submission to the last table written. The cluster's start is
   not in the time; its duration is reported apart (`cluster_start_s`).
4. Steps 2 and 3 are repeated `--repeat` times (default 3), in turn, and each figure is the median
   of its repetitions (all of them in the JSON): on a shared virtual machine one run varies by
   ±10 % from the next. The CPU time the hypervisor gave to others over the bench is reported
   (`cpu_steal_share`).
5. Each run's tables are compared with the sequential run's, every column but `elapsed_s`.

Reported (JSON keys): drives/s and vehicle-hours per wall-hour of each run, the speed-up of 2
workers over 1, the scheduler's overhead per drive ((t₁ − t_seq) / drives: what one worker costs
beyond the same drives in-process: submission, transfer, scheduling, result gathering, the
worker's own event loop), the mean compute time of a drive (`elapsed_s` of the sequential run),
and whether every run's tables equal the sequential one's. Nothing is asserted:
`target_speedup_2_workers` is printed beside the measurement.
"""

from __future__ import annotations

import contextlib
import csv
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from firmware_py.config import Config, default_config_path

from .machine import CpuSteal, machine_info, save_result, share_text

#: The speed-up 2 workers on 2 cores are to reach over 1 (docs/fleet.md).
TARGET_SPEEDUP_2_WORKERS = 1.8
#: The fleet's seed.
FLEET_SEED = 1


def _warm(config_path: str) -> float:
    """On a worker: import and build what a drive needs once (the DBC cache); returns the time, s."""
    start = time.perf_counter()
    from firmware_py.config import load_config
    from firmware_py.replay import CandumpSink
    from firmware_py.wiring import build_compensator

    build_compensator(load_config(config_path), CandumpSink())
    return time.perf_counter() - start


def _fleet(folder: Path, vehicles: int, drives: int, duration_s: float) -> Path:
    """The bench's fleet in `folder` (written unless a fleet of this size is there); its manifest."""
    from vcan_sim.fleet import FleetSpec, write_fleet

    manifest = folder / "manifest.csv"
    truth = folder / "truth.csv"
    if manifest.exists() and truth.exists():
        with truth.open(encoding="ascii") as f:
            rows = list(csv.DictReader(f))
        if (
            len(rows) == vehicles * drives
            and len({r["vehicle_id"] for r in rows}) == vehicles
            and all(float(r["duration_s"]) == duration_s for r in rows)
        ):
            return manifest
    start = time.perf_counter()
    write_fleet(FleetSpec(vehicles, drives, FLEET_SEED, duration_s), folder, jobs=2)
    print(f"bench fleet: wrote the fleet in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    return manifest


def _rows(out: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    import pyarrow.parquet as pq

    from torquecomp_fleet.tables import NONDETERMINISTIC

    def read(name: str) -> list[dict[str, Any]]:
        table = pq.read_table(out / name)
        rows: list[dict[str, Any]] = table.select(
            [c for c in table.column_names if c not in NONDETERMINISTIC]
        ).to_pylist()
        return rows

    return read("drives.parquet"), read("periods.parquet")


def main(
    config: Config,
    json_path: Path | None,
    vehicles: int,
    drives: int,
    duration_s: float,
    fleet_dir: Path | None,
    repeat: int = 3,
) -> int:
    """Run the bench (module docstring); returns the exit status."""
    import pyarrow.parquet as pq
    from distributed import Client

    from torquecomp_fleet.cli import local_cluster
    from torquecomp_fleet.runner import plan_jobs, run_fleet
    from torquecomp_fleet.sources import config_digest, load_source

    with contextlib.ExitStack() as stack:
        scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="torquecomp-bench-fleet-")))
        manifest = _fleet(fleet_dir or scratch / "fleet", vehicles, drives, duration_s)
        source = load_source(manifest)
        config_path = config.source if config.source.exists() else default_config_path()
        digest = config_digest([config_path, config.contract.dbc])
        jobs = plan_jobs(source, {None: (config, digest)})
        n_drives = sum(len(j.tasks) for j in jobs)

        steal = CpuSteal()
        walls: dict[int, list[float]] = {0: [], 1: [], 2: []}  # 0: sequential
        runs: dict[int, dict[str, Any]] = {}
        reference: tuple[list[dict[str, Any]], list[dict[str, Any]]] | None = None
        compute = 0.0
        identical = {1: True, 2: True}
        for _ in range(repeat):
            out = scratch / "sequential"
            shutil.rmtree(out, ignore_errors=True)
            start = time.perf_counter()
            run_fleet(jobs, out, "bench", client=None, progress=False)
            walls[0].append(time.perf_counter() - start)
            if reference is None:
                reference = _rows(out)
                elapsed = pq.read_table(out / "drives.parquet", columns=["elapsed_s"])
                compute = sum(elapsed.column("elapsed_s").to_pylist())
            print(f"bench fleet: sequential {walls[0][-1]:.1f} s for {n_drives} drives", file=sys.stderr)
            for workers in (1, 2):
                t0 = time.perf_counter()
                with local_cluster(workers) as cluster, Client(cluster) as client:
                    client.wait_for_workers(workers)
                    warm = client.run(_warm, str(config_path))
                    started = time.perf_counter() - t0
                    out = scratch / f"workers-{workers}"
                    t1 = time.perf_counter()
                    summary = run_fleet(jobs, out, "bench", client, progress=False)
                    walls[workers].append(time.perf_counter() - t1)
                identical[workers] &= not summary.unfinished and _rows(out) == reference
                runs[workers] = {"cluster_start_s": started, "warm_up_s_max": max(warm.values())}
                took = walls[workers][-1]
                print(
                    f"bench fleet: {workers} worker(s) {took:.1f} s, identical {identical[workers]}",
                    file=sys.stderr,
                )
                shutil.rmtree(out, ignore_errors=True)
        assert reference is not None
        hours = sum(r["duration_s"] for r in reference[0]) / 3600.0
        wall_seq = statistics.median(walls[0])
        for workers in (1, 2):
            wall = statistics.median(walls[workers])
            runs[workers].update(
                wall_s=wall,
                wall_s_all=walls[workers],
                drives_per_s=n_drives / wall,
                vehicle_hours_per_wall_hour=hours / (wall / 3600.0),
                identical_to_sequential=identical[workers],
            )

    result = {
        "machine": machine_info(),
        "vehicles": vehicles,
        "drives": n_drives,
        "drive_duration_s": duration_s,
        "vehicle_hours": hours,
        "repeat": repeat,
        "cpu_steal_share": steal.share(),
        "sequential_wall_s": wall_seq,
        "sequential_wall_s_all": walls[0],
        "drives_per_s_sequential": n_drives / wall_seq,
        "compute_s_per_drive": compute / n_drives,
        "drives_per_s_1_worker": runs[1]["drives_per_s"],
        "drives_per_s_2_workers": runs[2]["drives_per_s"],
        "vehicle_hours_per_wall_hour_1_worker": runs[1]["vehicle_hours_per_wall_hour"],
        "vehicle_hours_per_wall_hour_2_workers": runs[2]["vehicle_hours_per_wall_hour"],
        "speedup_2_workers": runs[1]["wall_s"] / runs[2]["wall_s"],
        "target_speedup_2_workers": TARGET_SPEEDUP_2_WORKERS,
        "overhead_s_per_drive": (runs[1]["wall_s"] - wall_seq) / n_drives,
        "identical_to_sequential": all(r["identical_to_sequential"] for r in runs.values()),
        "runs": {str(k): v for k, v in runs.items()},
    }
    print(report(result))
    save_result(json_path, result)
    return 0


def report(r: dict[str, Any]) -> str:
    """The bench's result as a Markdown table and a line."""
    rows = [
        ("sequential (this process)", r["sequential_wall_s"], r["drives_per_s_sequential"], None),
        ("1 worker", r["runs"]["1"]["wall_s"], r["drives_per_s_1_worker"],
         r["vehicle_hours_per_wall_hour_1_worker"]),
        ("2 workers", r["runs"]["2"]["wall_s"], r["drives_per_s_2_workers"],
         r["vehicle_hours_per_wall_hour_2_workers"]),
    ]  # fmt: skip
    lines = ["| run | wall s | drives/s | vehicle-h per wall-h |", "|---|---|---|---|"]
    for name, wall, rate, vh in rows:
        vh_text = f"{vh:.0f}" if vh is not None else f"{r['vehicle_hours'] / (wall / 3600.0):.0f}"
        lines.append(f"| {name} | {wall:.1f} | {rate:.2f} | {vh_text} |")
    lines.append("")
    lines.append(
        f"{r['vehicles']} vehicles, {r['drives']} drives of {r['drive_duration_s']:.0f} s "
        f"({r['vehicle_hours']:.2f} vehicle-hours); compute {r['compute_s_per_drive']:.3f} s per drive; "
        f"speed-up of 2 workers {r['speedup_2_workers']:.2f} (target ≥ {r['target_speedup_2_workers']}); "
        f"scheduler overhead {1000 * r['overhead_s_per_drive']:+.1f} ms per drive; "
        f"identical to the sequential run: {'yes' if r['identical_to_sequential'] else 'NO'}. "
        f"Medians of {r['repeat']} runs each; CPU steal {share_text(r['cpu_steal_share'])}."
    )
    return "\n".join(lines)
