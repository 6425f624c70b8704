"""The fleet replay (torquecomp_fleet) on a small generated fleet: chains, determinism, faults, resume.

The fleet: 3 vehicles x 3 drives of 60 s (`vcan_sim.fleet`), generated once per test run. Runs on
Dask use LocalClusters on loopback; no test asserts a time.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from firmware_py import cli
from firmware_py.config import default_config_path, load_config
from torquecomp_fleet import tables
from torquecomp_fleet.cli import local_cluster
from torquecomp_fleet.drive import DriveTask, replay_drive
from torquecomp_fleet.report import build_report, drift_rate
from torquecomp_fleet.runner import FleetError, Job, plan_jobs, run_fleet
from torquecomp_fleet.sources import SourceError, config_digest, load_source, parse_start
from vcan_sim.fleet import FleetSpec, plan, write_fleet

ROOT = Path(__file__).resolve().parent.parent
SPEC = FleetSpec(vehicles=3, drives=3, seed=11, duration_s=60.0, life_hours=300.0)


@pytest.fixture(scope="session")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet")
    write_fleet(SPEC, out, jobs=2)
    return out


def _jobs(source: Path) -> list[Job]:
    path = default_config_path()
    config = load_config(path)
    return plan_jobs(load_source(source), {None: (config, config_digest([path, config.contract.dbc]))})


def _rows(out: Path, name: str = "drives.parquet") -> list[dict[str, Any]]:
    """A table's rows without the columns that differ between runs."""
    table = pq.read_table(out / name)
    keep = [c for c in table.column_names if c not in tables.NONDETERMINISTIC]
    return table.select(keep).to_pylist()


@pytest.fixture(scope="session")
def sequential(fleet_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet run in this process, one drive after the other: the reference."""
    out = tmp_path_factory.mktemp("sequential") / "out"
    summary = run_fleet(_jobs(fleet_dir / "manifest.csv"), out, "test", client=None, progress=False)
    assert summary.unfinished == {} and summary.failed_drives == 0
    return out


@contextlib.contextmanager
def _client(workers: int) -> Iterator[Any]:
    from distributed import Client

    with local_cluster(workers) as cluster, Client(cluster) as client:
        yield client


# -- the generator -------------------------------------------------------------------------------


def test_the_fleet_plan_is_the_seeds_alone() -> None:
    a, b = plan(SPEC), plan(SPEC)
    assert a == b
    assert plan(FleetSpec(3, 3, seed=12, duration_s=60.0)) != a
    by_vehicle: dict[str, list[Any]] = {}
    for d in a:
        by_vehicle.setdefault(d.vehicle_id, []).append(d)
    assert len(by_vehicle) == 3
    for drives in by_vehicle.values():
        hours = [d.engine_hours for d in drives]
        assert hours == sorted(hours) and hours[0] == 0.0
        # C falls (or stays) with the vehicle's own ageing rate, per 100 engine hours
        for d in drives:
            assert d.c_true == pytest.approx(d.c0 + d.ageing_per_100h * d.engine_hours / 100.0)
        assert len({d.c0 for d in drives}) == 1 and len({d.seed for d in drives}) == 3


def test_the_generated_fleet_is_complete_and_the_same_on_any_number_of_jobs(
    fleet_dir: Path, tmp_path: Path
) -> None:
    truth = (fleet_dir / "truth.csv").read_text().splitlines()
    assert len(truth) == 1 + 9
    manifest = (fleet_dir / "manifest.csv").read_text().splitlines()
    assert manifest[0] == "vehicle_id,path,start,engine_hours" and len(manifest) == 10
    for line in manifest[1:]:
        path = fleet_dir / line.split(",")[1]
        with gzip.open(path, "rt") as f:
            first = f.readline()
        assert first.startswith("(17")  # absolute time (2026)
    one = FleetSpec(1, 2, seed=11, duration_s=20.0)
    write_fleet(one, tmp_path / "a", jobs=1)
    write_fleet(one, tmp_path / "b", jobs=2)
    for name in ("V0001/drive-000.log.gz", "V0001/drive-001.log.gz", "manifest.csv", "truth.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_vcan_sim_fleet_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    for args, says in (
        (["--vehicles", "0", "--drives", "1"], "--vehicles"),
        (["--vehicles", "1", "--drives", "1", "--ageing=-0.5:0", "--life-hours", "1000"], "leave"),
        (["--vehicles", "1", "--drives", "1", "--c0", "x"], "--c0"),
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "vcan_sim.cli", "fleet", *args, "--out", str(tmp_path / "f")],
            capture_output=True, text=True, cwd=ROOT,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert says in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert "Traceback" not in proc.stderr


# -- sources -------------------------------------------------------------------------------------


def test_a_folder_tree_orders_drives_by_their_logs_first_timestamps(fleet_dir: Path, tmp_path: Path) -> None:
    tree = tmp_path / "tree"
    (tree / "car-7").mkdir(parents=True)
    # names in the opposite order of the drives' times; a file beside the vehicles is left out
    for k, name in enumerate(("z.log.gz", "m.log.gz", "a.log.gz")):
        shutil.copy(fleet_dir / f"V0001/drive-{k:03d}.log.gz", tree / "car-7" / name)
    (tree / "notes.txt").write_text("not a vehicle")
    (tree / "car-7" / "readme.md").write_text("not a log")
    [vehicle] = load_source(tree)
    assert vehicle.vehicle_id == "car-7"
    assert [Path(d.path).name for d in vehicle.drives] == ["z.log.gz", "m.log.gz", "a.log.gz"]
    starts = [d.start_s for d in vehicle.drives]
    assert all(s is not None for s in starts) and starts == sorted(starts)  # type: ignore[type-var]
    # a log without calendar time: the vehicle's drives in the order of their paths
    (tree / "car-7" / "b.log").write_text("(0.000100) vcan0 101#0000000000000000\n")
    [vehicle] = load_source(tree)
    assert [Path(d.path).name for d in vehicle.drives] == ["a.log.gz", "b.log", "m.log.gz", "z.log.gz"]
    assert {d.start_s for d in vehicle.drives} == {None}


def test_a_manifest_is_read_from_csv_or_parquet_alike(fleet_dir: Path, tmp_path: Path) -> None:
    from_csv = load_source(fleet_dir / "manifest.csv")
    rows = list(
        zip(
            *[line.split(",") for line in (fleet_dir / "manifest.csv").read_text().splitlines()[1:]],
            strict=True,
        )
    )
    table = pa.table({"vehicle_id": rows[0], "path": [str(fleet_dir / p) for p in rows[1]], "start": rows[2],
                      "engine_hours": [float(h) for h in rows[3]]})  # fmt: skip
    pq.write_table(table, tmp_path / "m.parquet")
    assert load_source(tmp_path / "m.parquet") == from_csv
    assert [v.vehicle_id for v in from_csv] == ["V0001", "V0002", "V0003"]
    assert [d.engine_hours for d in from_csv[0].drives] == [0.0, 100.0, 200.0]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("vehicle_id,path\nV1,a.log\n", "no column start"),
        ("vehicle_id,path,start\nV1,a.log,yesterday\n", "row 2"),
        ("vehicle_id,path,start\nV1,a.log,0\nV1,a.log,5\n", "listed twice"),
        ("vehicle_id,path,start,config\nV1,a.log,0,x.toml\nV1,b.log,5,y.toml\n", "two configurations"),
        ("vehicle_id,path,start,engine_hours\nV1,a.log,0,-3\n", "engine_hours"),
        ("vehicle_id,path,start\n", "no vehicle"),
    ],
)
def test_a_bad_manifest_is_a_clear_error(tmp_path: Path, text: str, says: str) -> None:
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(SourceError, match=says):
        load_source(tmp_path / "m.csv")


def test_a_parquet_manifests_timestamps_are_read_to_the_nanosecond(tmp_path: Path) -> None:
    table = pa.table({"vehicle_id": ["a", "a"], "path": ["x.log", "y.log"],
                      "start": pa.array([1_767_225_600_123_456_789, 1_767_225_000_000_000_000],
                                        pa.timestamp("ns", tz="UTC"))})  # fmt: skip
    pq.write_table(table, tmp_path / "m.parquet")
    [vehicle] = load_source(tmp_path / "m.parquet")
    assert [Path(d.path).name for d in vehicle.drives] == ["y.log", "x.log"]
    assert vehicle.drives[1].start_s == pytest.approx(1_767_225_600.123456789)


def test_starts_are_read_as_iso_8601_or_seconds() -> None:
    assert parse_start("2026-01-01T00:00:00Z") == 1_767_225_600.0
    assert parse_start("2026-01-01 00:00:00") == 1_767_225_600.0  # naive: UTC
    assert parse_start("1767225600.5") == 1_767_225_600.5
    with pytest.raises(ValueError):
        parse_start("nan")


# -- determinism ---------------------------------------------------------------------------------


def _replay_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, Any]:
    capsys.readouterr()
    assert cli.main(["replay", *args, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def test_each_drive_row_is_what_replay_gives_with_the_carried_state(
    sequential: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = _rows(sequential)
    assert len(rows) == 9
    for vehicle in ("V0001", "V0002", "V0003"):
        state: Path | None = None
        for row in (r for r in rows if r["vehicle_id"] == vehicle):
            saved = tmp_path / f"{vehicle}-{row['drive']}.state"
            args = [row["path"], "--save-state", str(saved)] + (["--state", str(state)] if state else [])
            got = _replay_json(capsys, *args)
            assert row["status"] == "ok"
            assert row["c_hat_start"] == got["c_hat_start"]  # bit for bit: JSON floats round-trip
            assert row["c_hat_end"] == got["c_hat_final"]
            assert row["adapt_periods_total"] == got["adapt_periods"]
            assert row["adapting_steps"] == got["adapting_steps"]
            assert row["state_final"] == got["state_final"] and row["reason_final"] == got["reason_final"]
            assert row["frames"] == got["frames"]
            assert {k: row[f"rejected_{k}"] for k in got["rejected"]} == got["rejected"]
            assert {k: row[k] for k in got["trust"] if k in row} == {
                k: v for k, v in got["trust"].items() if k in row
            }
            assert row["state"] == saved.read_bytes()  # the carried state is the state file
            state = saved
        assert row["adapt_periods_total"] > 3  # the chain carried the law's count across drives


def test_the_dask_run_equals_the_sequential_one(fleet_dir: Path, sequential: Path, tmp_path: Path) -> None:
    with _client(2) as client:
        summary = run_fleet(
            _jobs(fleet_dir / "manifest.csv"), tmp_path / "out", "test", client, progress=False
        )
    assert summary.unfinished == {}
    assert _rows(tmp_path / "out") == _rows(sequential)
    assert _rows(tmp_path / "out", "periods.parquet") == _rows(sequential, "periods.parquet")
    periods = _rows(sequential, "periods.parquet")
    assert len(periods) >= 9
    ends = [p["period"] for p in periods if p["vehicle_id"] == "V0001"]
    assert ends == sorted(ends) and len(set(ends)) == len(ends)  # a period once, in the law's order


# -- faults --------------------------------------------------------------------------------------


def test_a_bad_log_fails_its_drive_and_the_chain_goes_on_from_the_last_good_state(
    fleet_dir: Path, sequential: Path, tmp_path: Path
) -> None:
    source = tmp_path / "fleet"
    shutil.copytree(fleet_dir, source)
    lines = (source / "manifest.csv").read_text().splitlines()
    # V0001's second drive truncated mid-stream (a corrupt gzip); V0002's second not a log at all
    blob = (source / "V0001/drive-001.log.gz").read_bytes()
    (source / "V0001/drive-001.log.gz").write_bytes(blob[: len(blob) // 2])
    with gzip.open(source / "V0002/drive-001.log.gz", "wb") as f:
        f.write(b"this is not a CAN log\n" * 50)
    # a drive listed whose file is missing, before V0003's first (its drives start after 06:00)
    lines.append("V0003,V0003/lost.log.gz,2026-01-01T00:00:00Z,0.0")
    (source / "manifest.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    summary = run_fleet(_jobs(source / "manifest.csv"), out, "test", client=None, progress=False)
    assert summary.unfinished == {} and summary.failed_drives == 3
    rows = {(r["vehicle_id"], r["drive"]): r for r in _rows(out)}
    good = {(r["vehicle_id"], r["drive"]): r | {"path": Path(r["path"]).name} for r in _rows(sequential)}
    corrupt, garbage = rows[("V0001", 1)], rows[("V0002", 1)]
    assert corrupt["status"] == "failed" and corrupt["failure"].startswith("corrupt:")
    assert garbage["status"] == "failed" and garbage["failure"].startswith("unreadable:")
    lost = next(r for r in rows.values() if r["path"].endswith("lost.log.gz"))
    assert lost["status"] == "failed" and lost["failure"].startswith("unreadable:")
    for vid, bad in (("V0001", 1), ("V0002", 1)):
        before, after = rows[(vid, bad - 1)], rows[(vid, bad + 1)]
        assert before | {"path": Path(before["path"]).name} == good[(vid, bad - 1)]
        assert rows[(vid, bad)]["c_hat_start"] == rows[(vid, bad)]["c_hat_end"] == before["c_hat_end"]
        assert rows[(vid, bad)]["state"] == before["state"]
        assert after["c_hat_start"] == before["c_hat_end"]  # from the last good state
        assert after["status"] == "ok"
    # V0003: the lost drive comes first in time, and the chain starts from c0 after it
    assert lost["drive"] == 0 and rows[("V0003", 1)]["c_hat_start"] == 1.0
    first = rows[("V0003", 1)]
    assert first | {"drive": 0, "path": Path(first["path"]).name} == good[("V0003", 0)]


def test_a_worker_killed_mid_run_costs_only_a_retry(
    fleet_dir: Path, sequential: Path, tmp_path: Path
) -> None:
    killed: list[tuple[int, int]] = []  # (pid, tasks it was processing)
    with _client(2) as client:
        pids = client.run(os.getpid)  # worker address -> pid

        def kill_busy(vehicle_id: str) -> None:
            if killed:
                return
            # after the first vehicle: a worker running another vehicle's drive (the scheduler may
            # be between two of a chain's tasks: wait for one to be running)
            deadline = time.monotonic() + 60.0
            while True:
                address, keys = max(client.processing().items(), key=lambda item: len(item[1]))
                if keys or time.monotonic() > deadline:
                    break
                time.sleep(0.01)
            os.kill(pids[address], signal.SIGKILL)
            killed.append((pids[address], len(keys)))

        summary = run_fleet(
            _jobs(fleet_dir / "manifest.csv"),
            tmp_path / "out",
            "test",
            client,
            on_vehicle=kill_busy,
            progress=False,
        )
        client.wait_for_workers(2, timeout=120)
        after = set(client.run(os.getpid).values())
    [(pid, busy)] = killed
    assert busy >= 1, "the killed worker had a drive to lose"
    assert pid not in after  # the nanny started a new worker process
    assert summary.unfinished == {}
    assert _rows(tmp_path / "out") == _rows(sequential)
    assert _rows(tmp_path / "out", "periods.parquet") == _rows(sequential, "periods.parquet")


# -- resume --------------------------------------------------------------------------------------


class _Stop(Exception):
    pass


def test_a_run_stopped_after_a_vehicle_resumes_without_redoing_it(
    fleet_dir: Path, sequential: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    jobs = _jobs(fleet_dir / "manifest.csv")

    def stop(vehicle_id: str) -> None:
        raise _Stop(vehicle_id)

    with pytest.raises(_Stop):
        run_fleet(jobs, out, "test", client=None, on_vehicle=stop, progress=False)
    assert not (out / "drives.parquet").exists()
    assert json.loads((out / "fleet.json").read_text())["complete"] is False
    with pytest.raises(FleetError, match="--resume"):
        run_fleet(jobs, out, "test", client=None, progress=False)
    replayed: list[str] = []
    summary = run_fleet(
        jobs, out, "test", client=None, resume=True, on_vehicle=replayed.append, progress=False
    )
    assert summary.skipped_vehicles == 1 and summary.skipped_drives == 3
    assert replayed == ["V0002", "V0003"]
    assert _rows(out) == _rows(sequential)  # no duplicate rows, none missing
    assert json.loads((out / "fleet.json").read_text())["complete"] is True
    # a vehicle whose log changed is replayed again on --resume, the others not
    changed = [
        Job(j.vehicle, j.tasks, j.signature if j.vehicle.vehicle_id != "V0003" else "other") for j in jobs
    ]
    replayed.clear()
    summary = run_fleet(
        changed, out, "test", client=None, resume=True, on_vehicle=replayed.append, progress=False
    )
    assert replayed == ["V0003"] and _rows(out) == _rows(sequential)


def test_the_command_killed_with_sigkill_resumes_to_the_same_tables(
    fleet_dir: Path, sequential: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    args = [
        sys.executable,
        "-m",
        "firmware_py.cli",
        "fleet",
        "run",
        str(fleet_dir / "manifest.csv"),
        "--out",
        str(out),
    ]
    proc = subprocess.Popen([*args, "--workers", "1"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    parts = out / "parts" / "drives"
    deadline = time.monotonic() + 240.0
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if parts.exists() and any(p.suffix == ".parquet" for p in parts.iterdir()):
                break
            time.sleep(0.05)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the client, its scheduler and its worker at once
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (out / "drives.parquet").exists()
    run = subprocess.run([*args, "--workers", "1", "--resume", "--json"], cwd=ROOT,
                                capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["skipped_vehicles"] >= 1 and summary["unfinished"] == {}
    assert _rows(out) == _rows(sequential)
    assert _rows(out, "periods.parquet") == _rows(sequential, "periods.parquet")


# -- the command line ----------------------------------------------------------------------------


def test_fleet_run_and_report_on_the_command_line(fleet_dir: Path, sequential: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli", "fleet", "run", str(fleet_dir / "manifest.csv"),
         "--out", str(out), "--workers", "1", "--json"],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["drives"] == 9
    assert _rows(out) == _rows(sequential)
    fleet = [sys.executable, "-m", "firmware_py.cli", "fleet"]
    again = subprocess.run(
        [*fleet, "run", str(fleet_dir / "manifest.csv"), "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert again.returncode == 2 and "--resume" in again.stderr and "Traceback" not in again.stderr
    (tmp_path / "file").write_text("not a folder")
    nowhere = subprocess.run(
        [*fleet, "run", str(fleet_dir), "--out", str(tmp_path / "file" / "out"), "--workers", "1"],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert nowhere.returncode == 2 and "cannot write" in nowhere.stderr
    assert len(nowhere.stderr.strip().splitlines()) == 1
    report = subprocess.run(
        [*fleet, "report", str(out), "--json", "--vehicle", "V0002"],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr
    data = json.loads(report.stdout)
    assert data["vehicles"] == 3 and data["drives"] == 9
    for figure in data["figures"]:
        assert Path(figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fleet_run_on_a_running_scheduler(fleet_dir: Path, sequential: Path, tmp_path: Path) -> None:
    """--scheduler ADDRESS: the cluster's workers, not a LocalCluster of the command's own."""
    with local_cluster(1) as cluster:
        fleet = [sys.executable, "-m", "firmware_py.cli", "fleet", "run", str(fleet_dir / "manifest.csv")]
        proc = subprocess.run(
            [*fleet, "--out", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address],
            capture_output=True, text=True, cwd=ROOT, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        address = cluster.scheduler_address
        both = subprocess.run(
            [*fleet, "--out", str(tmp_path / "o2"), "--scheduler", address, "--workers", "2"],
            capture_output=True, text=True, cwd=ROOT, timeout=600,
        )  # fmt: skip
    assert _rows(tmp_path / "out") == _rows(sequential)
    assert both.returncode == 2 and "--workers" in both.stderr


def test_a_strongly_ageing_fleet_is_flagged(tmp_path: Path) -> None:
    source = tmp_path / "fleet"
    write_fleet(FleetSpec(2, 3, seed=5, duration_s=60.0, life_hours=300.0, c0_range=(1.05, 1.1),
                          ageing_range=(-0.08, -0.06)), source, jobs=2)  # fmt: skip
    out = tmp_path / "out"
    run_fleet(_jobs(source / "manifest.csv"), out, "test", client=None, progress=False)
    report = build_report(out, 0.02)
    assert sorted(v.vehicle_id for v in report.flagged()) == ["V0001", "V0002"]
    assert all(v.rate_per_100h is not None and v.rate_per_100h < -0.02 for v in report.vehicles.values())


def test_the_drift_rate_is_the_weighted_slope_per_100_hours() -> None:
    hours = np.array([0.0, 100.0, 200.0, 300.0])
    c = 1.0 - 0.0005 * hours
    rate, se = drift_rate(hours, c)
    assert rate == pytest.approx(-0.05) and se == pytest.approx(0.0, abs=1e-12)
    # an outlier with a large uncertainty hardly moves a weighted fit
    c_out = c.copy()
    c_out[3] += 0.1
    sigma = np.array([0.01, 0.01, 0.01, 1.0])
    weighted, _ = drift_rate(hours, c_out, sigma)
    plain, _ = drift_rate(hours, c_out)
    assert weighted is not None and plain is not None
    assert abs(weighted + 0.05) < 0.001 < abs(plain + 0.05)
    assert drift_rate(hours[:2], c[:2]) == (None, None)
    assert drift_rate(np.array([0.0, 0.1, 0.2]), c[:3]) == (None, None)


def test_report_of_an_unfinished_run_says_so(tmp_path: Path) -> None:
    (tmp_path / "fleet.json").write_text("{}")
    from firmware_py.errors import TorquecompError

    with pytest.raises(TorquecompError, match="--resume"):
        build_report(tmp_path, 0.02)


def test_a_refused_carried_state_starts_the_drive_from_c0_as_the_daemon_does(fleet_dir: Path) -> None:
    from firmware_py.persistence import encode_state
    from torquecomp_fleet.drive import Carried

    config = load_config(default_config_path())
    task = DriveTask("V", 1, str(fleet_dir / "V0001/drive-001.log.gz"), None, 5.0, config)
    fresh = replay_drive(task, None)
    for state, says in ((encode_state("paper", [1.2, 3.0]), "saved by law 'paper'"), (b"junk", "unusable")):
        outcome = replay_drive(task, Carried(state, 1.0))
        assert outcome.row["status"] == "ok" and says in outcome.row["state_restart"]
        assert outcome.row["c_hat_start"] == config.estimator.c0
        assert outcome.row | {"state_restart": None, "elapsed_s": 0} == fresh.row | {"elapsed_s": 0}


def test_engine_hours_count_running_time_in_a_folder_tree(fleet_dir: Path, tmp_path: Path) -> None:
    """Without a manifest's hours, each drive starts at the running time of the earlier ones, and its
    periods' hours lie within its own running time."""
    out = tmp_path / "out"
    run_fleet(_jobs(fleet_dir), out, "test", client=None, progress=False)
    drives = {(r["vehicle_id"], r["drive"]): r for r in _rows(out)}
    for (vid, k), row in drives.items():
        before = sum(d["duration_s"] for (v, j), d in drives.items() if v == vid and j < k)
        assert row["engine_hours_start"] == pytest.approx(before / 3600.0)
    for period in _rows(out, "periods.parquet"):
        row = drives[(period["vehicle_id"], period["drive"])]
        assert row["engine_hours_start"] < period["engine_hours"]
        assert period["engine_hours"] <= row["engine_hours_start"] + row["duration_s"] / 3600.0


def test_a_resumed_run_never_leaves_an_earlier_runs_tables(
    fleet_dir: Path, sequential: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    shutil.copytree(sequential, out)
    jobs = _jobs(fleet_dir / "manifest.csv")
    assert build_report(out, 0.02).vehicles  # a finished run reports

    def stop(vehicle_id: str) -> None:
        raise _Stop(vehicle_id)

    changed = [Job(j.vehicle, j.tasks, "changed") for j in jobs]
    with pytest.raises(_Stop):
        run_fleet(changed, out, "test", client=None, resume=True, on_vehicle=stop, progress=False)
    assert not (out / "drives.parquet").exists() and not (out / "periods.parquet").exists()
    from firmware_py.errors import TorquecompError

    with pytest.raises(TorquecompError, match="not a finished fleet run"):
        build_report(out, 0.02)
    # the first vehicle's parts now carry the new signature; a periods part of another run is not taken
    first = jobs[0].vehicle.vehicle_id
    assert tables.part_signature(out, first) == "changed"
    periods = pq.read_table(tables.part_path(out, tables.PERIODS, first))
    pq.write_table(periods.replace_schema_metadata({tables.SIGNATURE_KEY: b"other"}),
                   tables.part_path(out, tables.PERIODS, first))  # fmt: skip
    assert tables.part_signature(out, first) is None


def test_a_drive_replayed_alone_never_raises_for_its_data(tmp_path: Path) -> None:
    config = load_config(default_config_path())
    (tmp_path / "x.log").write_bytes(b"\x00\xff" * 100)
    outcome = replay_drive(DriveTask("V", 0, str(tmp_path / "x.log"), None, None, config), None)
    assert outcome.row["status"] == "failed" and outcome.carried.state is None
    assert outcome.row["c_hat_end"] == config.estimator.c0
