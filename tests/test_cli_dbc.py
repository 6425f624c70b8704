"""`torquecomp dbc`: list, check and decode, on the shipped sample log (golden counts)."""

from __future__ import annotations

import json

from tests.conftest import FILES, ROOT, run_cli

SAMPLE = ROOT / "dbc" / "samples" / "paper_faults.log"


def test_list_shows_every_message_and_the_mapping() -> None:
    result = run_cli("dbc", "list")
    assert result.returncode == 0, result.stderr
    for name in ("ENG_1", "ENG_2", "MOT_1", "TCU_1", "ABS_1", "HCU_1", "TQC_1", "TQC_2"):
        assert name in result.stdout
    assert "<- engine_speed_rad_s" in result.stdout and "-> c_hat" in result.stdout


def test_check_the_other_vehicle() -> None:
    result = run_cli("dbc", "check", "--config", str(FILES / "other_vehicle.toml"))
    assert result.returncode == 0, result.stderr
    assert "5 messages read, 1 sent" in result.stdout


def test_decode_sample_log_counts_each_injected_fault() -> None:
    """The sample was written by vcan-sim with faults (dbc/samples/README.md) and two damaged lines."""
    result = run_cli("dbc", "decode", str(SAMPLE), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["malformed_lines"] == 2
    rejected = report["rejected"]
    assert rejected["checksum"] == 10  # checksum:ABS_1:5-5.1
    assert rejected["counter"] == 5  # counter-stuck:TCU_1:6-6.05
    assert rejected["length"] == 3  # length:ENG_1:7-7.03
    assert rejected["timeout"] == 1  # silent:MOT_1:9-9.5
    assert rejected["unknown_id"] > 0  # flood:0.3@10-10.2
    assert report["messages"]["ABS_1"]["checksum"] == 10
    assert report["messages"]["MOT_1"]["timeouts"] == 1
    assert (
        report["frames"]
        == report["accepted"]
        + sum(rejected[r] for r in ("length", "checksum", "counter", "nan", "range"))
        + rejected["unknown_id"]
    )
    gear = report["quantities"]["gear"]
    assert gear["max"] == 3


def test_decode_table_output_and_bad_log() -> None:
    result = run_cli("dbc", "decode", str(SAMPLE))
    assert result.returncode == 0 and "2 malformed lines (first at line 301)" in result.stdout
    result = run_cli("dbc", "decode", "/nonexistent.log")
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "no such log file" in result.stderr
