"""A replay tells what the log never delivered: inputs never accepted, no mapped frame, noise."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from firmware_py.cli import main
from firmware_py.replay import run_replay
from tests.conftest import ROOT

SAMPLE = ROOT / "dbc" / "samples" / "paper_faults.log"


def _lines_without(ident: str) -> str:
    return "".join(line for line in SAMPLE.read_text().splitlines(True) if f" {ident}#" not in line)


@pytest.fixture
def without_tcu(tmp_path: Path) -> Path:
    """The sample log with every TCU_1 frame (ID 0x120) removed."""
    path = tmp_path / "no_tcu.log"
    path.write_text(_lines_without("120"))
    return path


def test_the_inputs_of_a_message_never_seen_are_named(shipped_config, without_tcu: Path) -> None:
    result = run_replay(shipped_config, without_tcu)
    summary = result.summary()
    tcu = [q for q, ref in shipped_config.contract.inputs.items() if ref.message == "TCU_1"]
    assert tcu and sorted(summary["inputs_never_seen"]) == sorted(tcu)
    assert set(summary["inputs_never_seen"].values()) == {"TCU_1"}
    assert summary["messages_never_seen"] == ["TCU_1"]
    assert summary["mapped_frames"] == result.stats.frames - summary["rejected"]["unknown_id"]
    (line,) = result.missing_data()
    assert "never arrived" in line and "gear (TCU_1)" in line


def test_a_complete_log_has_nothing_missing(shipped_config) -> None:
    result = run_replay(shipped_config, SAMPLE)
    summary = result.summary()
    assert summary["inputs_never_seen"] == {} and summary["messages_never_seen"] == []
    assert result.missing_data() == []


def test_inputs_whose_every_frame_was_rejected_count_as_never_seen(shipped_config, tmp_path: Path) -> None:
    """A message that arrived but never passed its checks gave the estimator no value."""
    lines = []
    for line in SAMPLE.read_text().splitlines(True):
        if " 130#" in line:  # ABS_1: flip the last payload bit, the checksum's
            head, _, payload = line.rstrip("\n").rpartition("#")
            line = f"{head}#{payload[:-1]}{int(payload[-1], 16) ^ 1:X}\n"
        lines.append(line)
    path = tmp_path / "bad_abs.log"
    path.write_text("".join(lines))
    summary = run_replay(shipped_config, path).summary()
    assert set(summary["inputs_never_seen"].values()) == {"ABS_1"}
    assert summary["messages_never_seen"] == []  # its frames did arrive
    assert summary["rejected"]["checksum"] > 0


def test_replay_warns_and_strict_makes_it_an_error(without_tcu: Path, capsys) -> None:
    assert main(["replay", str(without_tcu), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["messages_never_seen"] == ["TCU_1"]
    (warning,) = captured.err.strip().splitlines()
    assert warning.startswith("torquecomp replay: warning: ") and "TCU_1" in warning
    assert main(["replay", str(without_tcu), "--strict"]) == 2
    err = capsys.readouterr().err
    assert "torquecomp replay: error: " in err and "TCU_1" in err
    assert main(["replay", str(SAMPLE), "--strict"]) == 0
    assert capsys.readouterr().err == ""


def test_a_log_without_a_mapped_frame_is_told(tmp_path: Path, capsys) -> None:
    path = tmp_path / "other_bus.log"
    path.write_text("".join(f"({i * 0.01:.6f}) can1 7A{i % 10}#0011223344556677\n" for i in range(500)))
    assert main(["replay", str(path)]) == 0
    err = capsys.readouterr().err
    assert "none of its 500 frames has an identifier the mapping reads" in err
    assert err.count("\n") == 1  # that line alone, not every input besides
    assert main(["replay", str(path), "--strict"]) == 2


def test_a_mostly_malformed_log_is_an_error_not_a_replay(tmp_path: Path, capsys) -> None:
    good = SAMPLE.read_text().splitlines(True)[:100]
    noise = [f"garbage line {i}\n" for i in range(101)]
    path = tmp_path / "noise.log"
    path.write_text("".join(good + noise))
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert "101 of its 201 lines are malformed" in err and err.count("\n") == 1
    assert main(["dbc", "decode", str(path)]) == 2
    assert "are malformed" in capsys.readouterr().err
    # half malformed is still a log, with its malformed lines counted
    path.write_text("".join(good + noise[:100]))
    assert main(["replay", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["malformed_lines"] == 100


def test_random_bytes_named_log_are_refused(tmp_path: Path, capsys) -> None:
    path = tmp_path / "random.log"
    path.write_bytes(bytes((i * 7919 + 13) % 256 for i in range(50_000)))
    assert main(["replay", str(path)]) == 2
    assert "not a candump -L log" in capsys.readouterr().err
