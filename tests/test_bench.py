"""The benches' interfaces: JSON keys, a short HIL run, the README report (numbers are the benches' job)."""

from __future__ import annotations

import json
import math
import os
import shutil
import statistics
import subprocess
import sys

import pytest

from tests.conftest import run_cli


@pytest.fixture(scope="module")
def accuracy(tmp_path_factory) -> dict:
    path = tmp_path_factory.mktemp("bench") / "accuracy.json"
    result = run_cli("bench", "accuracy", "--quick", "--jobs", "1", "--json", str(path))
    assert result.returncode == 0, result.stderr
    return json.loads(path.read_text())


def test_accuracy_json_has_the_named_keys(accuracy) -> None:
    cases = accuracy["cases"]
    assert len(cases) == 4 * 2 * 2  # three paper cases and a lockup case x two tiers x two laws
    for case in cases:
        for key in ("scenario", "topology", "tier", "law", "c_true", "c0", "seed", "c_final", "abs_error"):
            assert key in case
        assert case["tier"] in ("ideal", "production")
        assert case["law"] in ("paper", "filtered_rls")
    paper = [c for c in cases if c["scenario"] == "paper"]
    assert {(c["c_true"], c["c0"]) for c in paper} == {(1.0, 0.77), (0.77, 1.0), (1.2, 1.0)}
    assert {c["topology"] for c in paper} == {"p2_hybrid"}
    lockup = [c for c in cases if c["scenario"] == "lockup"]
    assert len(lockup) == 4 and {c["topology"] for c in lockup} == {"conventional"}
    assert accuracy["conventional_config"].endswith("torquecomp_conv.toml")


def test_default_law_beats_the_paper_on_ideal_sensors(accuracy) -> None:
    ideal = {(c["law"], c["c_true"]): c["abs_error"] for c in accuracy["cases"] if c["tier"] == "ideal"}
    for c_true in (1.0, 0.77, 1.2):
        assert ideal[("filtered_rls", c_true)] <= 0.002
        assert ideal[("filtered_rls", c_true)] < ideal[("paper", c_true)]
    assert accuracy["verdict"]["filtered_rls"]["met"]["ideal_paper_max"] is True


def test_the_conventional_car_is_estimated_with_its_own_configuration(accuracy) -> None:
    """The lockup case runs through the conventional contract and configuration: on ideal sensors
    the default law ends within the P2 target, on the production tier it adapts and converges."""
    lockup = {(c["law"], c["tier"]): c for c in accuracy["cases"] if c["scenario"] == "lockup"}
    assert lockup[("filtered_rls", "ideal")]["abs_error"] <= 0.002
    assert lockup[("filtered_rls", "ideal")]["abs_error"] < lockup[("paper", "ideal")]["abs_error"]
    production = lockup[("filtered_rls", "production")]
    assert production["adapt_periods"] == 3 and production["abs_error"] < 0.03
    assert accuracy["verdict"]["filtered_rls"]["met"]["ideal_lockup_max"] is True


def test_short_hil_run_on_the_virtual_bus(tmp_path) -> None:
    path = tmp_path / "hil.json"
    result = run_cli(
        "bench",
        "hil",
        "--quiet",
        "--duration",
        "6",
        "--channel",
        f"tc-bench-{id(path)}",
        "--json",
        str(path),
        "--out",
        str(tmp_path / "out"),
    )
    assert result.returncode == 0, result.stderr
    r = json.loads(path.read_text())
    for key in (
        "c_true",
        "c_hat_final",
        "latency_ms_p50",
        "latency_ms_p99",
        "jitter_ms_p50",
        "jitter_ms_p99",
        "overruns",
        "dropped_mapped_frames",
    ):
        assert key in r
    assert r["mapped_frames_sent"] == 6 * 600 and r["dropped_mapped_frames"] == 0
    assert r["rx_stamp_fallbacks"] == 0  # the virtual bus stamps every frame at its send
    m = r["machine_stalls"]  # the probe ran on every CPU and its counts are the run's
    assert m["cpus"] == sorted(os.sched_getaffinity(0))
    assert 0 <= m["late_steps_in_stall"] <= m["late_steps"]
    assert 0 <= m["overruns_in_stall"] <= m["overruns"] <= r["overruns"]
    assert (tmp_path / "out" / "trajectory.csv").exists() and (tmp_path / "out" / "truth.csv").exists()


def test_perf_bench_on_a_short_log(tmp_path) -> None:
    """The named keys, every round kept, and the steady state allocation-free (the rates are the
    bench's to report, not this test's)."""
    path = tmp_path / "perf.json"
    result = run_cli("bench", "perf", "--duration", "60", "--json", str(path))
    assert result.returncode == 0, result.stderr
    r = json.loads(path.read_text())
    for key in (
        "step_us_median",
        "step_us_p99",
        "alloc_growth_bytes",
        "gc_collections",
        "replay_frames_per_s",
        "cantools_decode_frames_per_s",
        "replay_to_decode_ratio",
    ):
        assert key in r
    assert r["frames"] == 6 * 100 * 60 and r["steps"] == 100 * 60
    assert len(r["replay_1h_s_runs"]) == len(r["cantools_decode_1h_s_runs"]) == r["rounds"] == 3
    assert r["replay_1h_s"] == statistics.median(r["replay_1h_s_runs"])
    ratios = [f / p for f, p in zip(r["cantools_decode_1h_s_runs"], r["replay_1h_s_runs"], strict=True)]
    assert r["replay_to_decode_ratio"] == pytest.approx(statistics.median(ratios))
    assert r["replay_frames_per_s"] == pytest.approx(r["frames"] / (r["replay_1h_s"] * 60 / 3600))
    assert r["alloc_growth_bytes"] == 0 and r["gc_collections"] == 0
    assert "median of 3 rounds" in result.stdout


def test_report_fills_the_marked_section(tmp_path, accuracy) -> None:
    results = tmp_path / "results"
    results.mkdir()
    (results / "accuracy.json").write_text(json.dumps(accuracy))
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n## Results\n\n<!-- results:begin -->\nold\n<!-- results:end -->\ntail\n")
    result = run_cli("bench", "report", "--results", str(results), "--readme", str(readme))
    assert result.returncode == 0, result.stderr
    text = readme.read_text()
    assert "old" not in text and "### Accuracy" in text and text.endswith("<!-- results:end -->\ntail\n")
    readme.write_text("no markers\n")
    result = run_cli("bench", "report", "--results", str(results), "--readme", str(readme))
    assert result.returncode == 2 and "markers" in result.stderr


def test_metrics_measure_the_drift_while_held() -> None:
    from array import array

    from torquecomp_tools.bench.cases import Trajectory, metrics

    # C drifts 1.0 -> 0.9 over 1000 s; Ĉ follows except for a hold from 400 s to 600 s
    t = array("d", (float(k) for k in range(1001)))
    c_true = array("d", (1.0 - 1e-4 * k for k in range(1001)))
    c_hat = array("d", (c_true[k] if not 400 <= k <= 600 else c_true[400] for k in range(1001)))
    m = metrics(Trajectory(t, c_hat, c_true, 2, 800, 2))
    assert m["max_drift_while_held_after_settle"] == pytest.approx(0.02, abs=1e-9)
    assert m["max_error_after_settle"] == pytest.approx(0.02, abs=1e-9)
    assert m["abs_error"] == 0.0
    constant = metrics(Trajectory(t, array("d", [0.95] * 1001), array("d", [0.9] * 1001), 0, 0, 1))
    assert constant["max_drift_while_held_after_settle"] == 0.0


def test_decompose_reproduces_the_replay_and_the_plants_inputs_give_the_ideal_tier() -> None:
    from firmware_py.config import default_config_path, load_config
    from firmware_py.laws import DEFAULT_LAW
    from torquecomp_tools.bench.cases import Case
    from torquecomp_tools.bench.decompose import decompose, parse_swap

    # seed 5: a run whose production error is well away from the ideal tier's (-0.015 against
    # +0.004), so that "the inputs explain the gap" is a test; on seed 1 the gap is 0.002 and the
    # swap's fixed 0.0005 (the aligned instants' phase in the command period) is a quarter of it
    r = decompose(load_config(default_config_path()), Case("paper", 0.77, 1.0, 5), DEFAULT_LAW, ["all"])
    assert r["rerun_error"] == r["production_error"]  # the recorded inputs are the replay's, exactly
    gap = abs(r["production_error"] - r["ideal_error"])
    assert gap > 0.001  # the production tier does differ here...
    assert abs(r["swaps"][0]["error"] - r["ideal_error"]) < 0.2 * gap  # ...and the inputs are why
    assert parse_swap("wheels,motor_torque,wheels") == (
        "wheel_speed_fl_rad_s",
        "wheel_speed_fr_rad_s",
        "wheel_speed_rl_rad_s",
        "wheel_speed_rr_rad_s",
        "motor_torque_nm",
    )
    with pytest.raises(ValueError, match="unknown swap group 'wheel'"):
        parse_swap("wheel")
    result = run_cli("bench", "decompose", "--scenario", "paper", "--swap", "wheel")
    assert result.returncode == 2 and "unknown swap group" in result.stderr


def test_decompose_takes_the_plants_values_at_the_instants_the_loop_aligned_to() -> None:
    """The swapped-in plant values are those of the recorded inputs' own instants, not a tick off."""
    from array import array

    from firmware_py.config import default_config_path, load_config
    from firmware_py.laws import DEFAULT_LAW
    from torquecomp_tools.bench.cases import Case, simulate
    from torquecomp_tools.bench.decompose import _SLOTS, _plant_column, record

    run = simulate(Case("paper", 0.77, 1.0, 1))
    rec = record(load_config(default_config_path()), run, DEFAULT_LAW)
    i = _SLOTS.index("engine_speed_rad_s")
    received = [v[i] for v in rec.inputs][1000:5000]  # engine running, speeds changing

    def rms_at(lag_s: float) -> float:
        times = array("d", (t + lag_s for t in rec.aligned_t_s[1000:5000]))
        plant = _plant_column(run, "engine_speed_rad_s", times)
        return math.sqrt(sum((a - b) ** 2 for a, b in zip(received, plant, strict=True)) / len(plant))

    at_zero = rms_at(0.0)
    assert at_zero < 0.05  # rad/s: quantisation and noise only (0.25 rpm steps)
    assert at_zero < 0.5 * min(rms_at(-0.01), rms_at(0.01))


@pytest.mark.skipif(
    shutil.which("valgrind") is None or shutil.which("setarch") is None, reason="needs valgrind and setarch"
)
def test_instruction_counts_of_decoding_and_of_the_whole_replay(tmp_path) -> None:
    """`bench instructions` on a 60 s log: the JSON it promises, and decoding alone counted below
    the whole replay (by far more than the start-up's run-to-run spread of about 1 %)."""
    log = tmp_path / "paper.log"
    sim = subprocess.run(
        [sys.executable, "-m", "vcan_sim.cli", "--scenario", "paper", "--duration", "60", "--log", str(log)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert sim.returncode == 0, sim.stderr
    counts = {}
    for mode in ("replay", "decode"):
        path = tmp_path / f"{mode}.json"
        args = ("--log", str(log), "--frames", "30000", "--runs", "1", "--mode", mode, "--json", str(path))
        result = run_cli("bench", "instructions", *args)
        assert result.returncode == 0, result.stderr
        r = json.loads(path.read_text())
        assert (r["frames"], r["mode"], r["log"], r["first_frame"]) == (30000, mode, str(log), 0)
        assert r["instructions_per_frame"] == r["instructions_per_frame_runs"][0]
        counts[mode] = r["instructions_per_frame"]
        assert f"{mode}: " in result.stdout and "instructions per frame" in result.stdout
    assert 1000 < counts["decode"] < 0.9 * counts["replay"]


def test_fleet_bench_on_a_small_fleet(tmp_path) -> None:
    """The named keys, the medians of the repetitions, the runs equal to the sequential one, and the
    README section (the rates are the bench's to report)."""
    path = tmp_path / "fleet.json"
    result = run_cli(
        "bench", "fleet", "--vehicles", "2", "--drives", "2", "--duration", "20", "--repeat", "2",
        "--fleet", str(tmp_path / "fleet"), "--json", str(path),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    r = json.loads(path.read_text())
    for key in (
        "drives_per_s_1_worker",
        "drives_per_s_2_workers",
        "speedup_2_workers",
        "overhead_s_per_drive",
        "identical_to_sequential",
        "vehicle_hours_per_wall_hour_1_worker",
        "vehicle_hours_per_wall_hour_2_workers",
    ):
        assert key in r
    assert r["drives"] == 4 and r["identical_to_sequential"] is True
    assert r["vehicle_hours"] == pytest.approx(4 * 20 / 3600, rel=0.01)
    for workers in ("1", "2"):
        run = r["runs"][workers]
        assert len(run["wall_s_all"]) == 2 and run["wall_s"] == statistics.median(run["wall_s_all"])
        assert r[f"drives_per_s_{workers}_worker{'s' if workers == '2' else ''}"] == pytest.approx(
            4 / run["wall_s"]
        )
    assert r["speedup_2_workers"] == pytest.approx(r["runs"]["1"]["wall_s"] / r["runs"]["2"]["wall_s"])
    assert r["sequential_wall_s"] == statistics.median(r["sequential_wall_s_all"])
    assert r["overhead_s_per_drive"] == pytest.approx((r["runs"]["1"]["wall_s"] - r["sequential_wall_s"]) / 4)
    results = tmp_path / "results"
    results.mkdir()
    (results / "fleet.json").write_text(path.read_text())
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    assert run_cli("bench", "report", "--results", str(results), "--readme", str(readme)).returncode == 0
    assert "### The fleet replay on Dask" in readme.read_text() and "| 2 workers |" in readme.read_text()
