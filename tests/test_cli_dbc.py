"""`torquecomp dbc`: list, check and decode, on the shipped sample log (golden counts); show-code."""

from __future__ import annotations

import json
import linecache
import re

import pytest

from firmware_py.cli import main
from firmware_py.codec import FrameCodec
from firmware_py.config import Config
from firmware_py.logs import LogStats, read_frames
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


def test_decode_frames_per_message_and_the_messages_never_seen(tmp_path, capsys) -> None:
    """`timeouts` 0 for a message never seen would hide it: the table counts frames and says so."""
    path = tmp_path / "no_tcu.log"
    path.write_text("".join(line for line in SAMPLE.read_text().splitlines(True) if " 120#" not in line))
    assert main(["dbc", "decode", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages"]["TCU_1"]["frames"] == 0
    assert report["messages"]["ABS_1"]["frames"] == report["messages"]["ABS_1"]["accepted"] + 10
    assert main(["dbc", "decode", str(path)]) == 0
    (row,) = [line for line in capsys.readouterr().out.splitlines() if line.split()[:1] == ["TCU_1"]]
    assert row.endswith("never seen")


def _signal_lines(capsys, *args: str) -> tuple[list[str], str]:
    assert main(["dbc", "decode", str(SAMPLE), *args]) == 0
    captured = capsys.readouterr()
    return captured.out.splitlines(), captured.err


def test_decode_chosen_signals_with_any_dbc(capsys) -> None:
    """`--signals`: one line per frame of a message that has one, with those signals only."""
    lines, err = _signal_lines(capsys, "--signals", "EngSpeed", "MOT_1.MotSpeed")
    messages = {line.split(" :: ")[1].split("(")[0] for line in lines}
    assert messages == {"ENG_1", "MOT_1"}
    eng = next(line for line in lines if ":: ENG_1(" in line)
    assert re.search(r":: ENG_1\(EngSpeed: [-0-9.]+ rpm\)$", eng), eng
    assert all(re.search(r":: MOT_1\(MotSpeed: [-0-9.]+ rpm\)$", line) for line in lines if "MOT_1" in line)
    # every ENG_1 and MOT_1 frame of the log (the ENG_1 frames cut short included), nothing else
    stats = LogStats()
    wanted = sum(1 for _, key, _ in read_frames(SAMPLE, stats) if key in (0x100, 0x110))
    assert len(lines) == wanted
    assert "verdicts: unchecked" in err and "--config" not in err
    assert main(["dbc", "decode", str(SAMPLE), "--signals", "NoSuchSignal"]) == 2
    assert "NoSuchSignal" in capsys.readouterr().err


def test_decode_with_a_dbc_and_a_configuration_gives_each_frame_the_codecs_verdict(capsys) -> None:
    dbc = ROOT / "dbc" / "torquecomp_p2.dbc"
    lines, err = _signal_lines(capsys, "--dbc", str(dbc), "--config", str(ROOT / "dbc" / "torquecomp.toml"))
    inputs = {"ENG_1", "ENG_2", "MOT_1", "TCU_1", "ABS_1", "HCU_1"}  # what the mapping reads
    verdicts: dict[str, int] = {}
    for line in lines:
        match = re.search(r"\[(\w+)\]$", line)
        message = line.split(" :: ")[1].split("(")[0].split(":")[0]
        assert bool(match) == (message in inputs), line  # the flood's frames of other IDs: unchecked
        if match:
            verdicts[match[1]] = verdicts.get(match[1], 0) + 1
    assert verdicts["checksum"] == 10 and verdicts["counter"] == 5  # as the codec's table counts them
    abs_rejected = [line for line in lines if ":: ABS_1(" in line and line.endswith("[checksum]")]
    assert len(abs_rejected) == 10 and all(
        5.0 <= float(line[1:].split(")")[0]) % 100 <= 5.2 for line in abs_rejected
    )
    assert "verdicts: accepted " in err and "checksum 10" in err
    # without --config: decoded alike, no verdict
    plain, _ = _signal_lines(capsys, "--dbc", str(dbc))
    assert len(plain) == len(lines) and all(not line.endswith("]") for line in plain)
    assert sum(verdicts.values()) == sum(1 for line in plain if line.split(" :: ")[1].split("(")[0] in inputs)


def test_decode_signals_as_json_lines(capsys) -> None:
    lines, _ = _signal_lines(capsys, "--signals", "HCU_1.EngClutchState", "--json")
    rows = [json.loads(line) for line in lines]
    assert rows and {row["message"] for row in rows} == {"HCU_1"}
    assert all(set(row["signals"]) == {"EngClutchState"} for row in rows)
    assert {type(row["signals"]["EngClutchState"]) for row in rows} == {int}  # numbers, not names
    assert rows[0]["id"] == 0x140 and rows[0]["verdict"] == "unchecked"


_HEADER = re.compile(r"^# <torquecomp-generated (\S+)(?: ([^ #>]+))?(?: #\d+)?>$")


def _printed_code(text: str) -> dict[tuple[str, str], tuple[str, str]]:
    """`dbc show-code` output -> {(kind, name): (file name, source)}."""
    chunks: dict[tuple[str, str], tuple[str, str]] = {}
    key: tuple[str, str] | None = None
    filename, lines = "", []
    for line in [*text.splitlines(keepends=True), "# <torquecomp-generated end>\n"]:
        match = _HEADER.match(line.rstrip("\n"))
        if match:
            if key is not None:
                chunks[key] = (filename, "".join(lines).rstrip("\n") + "\n")
            key, filename, lines = (match[1], match[2] or ""), line[2:].rstrip("\n"), []
        elif not line.startswith("# bound at compile time: "):
            lines.append(line)
    return chunks


def test_show_code_prints_the_code_the_codec_runs(
    shipped_config: Config, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each printed source is the one the running function was compiled from (its code object's
    file name and the linecache entry under it), and executing the printed text with the
    function's constants decodes, checks and encodes exactly as the codec does."""
    assert main(["dbc", "show-code"]) == 0
    printed = _printed_code(capsys.readouterr().out)
    codec = FrameCodec.from_contract(shipped_config.contract, shipped_config.vehicle)
    rerun = FrameCodec.from_contract(shipped_config.contract, shipped_config.vehicle)
    functions = [("decode", rx.name, rx.decode) for rx in codec.rx.values()]
    functions += [("encode", tx.name, tx.encode) for tx in codec.tx]
    functions.append(("timeout-check", "", codec.timeout_check))
    assert sorted(printed) == sorted((kind, name) for kind, name, _ in functions)
    for kind, name, function in functions:
        assert function is not None
        filename, source = printed[(kind, name)]
        assert function.__code__.co_filename == filename, (kind, name)
        assert "".join(linecache.getlines(filename)) == source
    # the printed text, run with the constants of a second codec's functions, in their place
    for key, rx in rerun.rx.items():
        namespace = dict(rerun.decoders[key].__globals__)
        exec(printed[("decode", rx.name)][1], namespace)
        rerun.decoders[key] = namespace["decode"]
    namespace = dict(rerun.timeout_check.__globals__)
    exec(printed[("timeout-check", "")][1], namespace)
    rerun.timeout_check = namespace["check"]
    for tx in rerun.tx:
        assert tx.encode is not None
        namespace = dict(tx.encode.__globals__)
        exec(printed[("encode", tx.name)][1], namespace)
        tx.encode = namespace["make"]()
    for t_s, key, data in read_frames(str(SAMPLE), LogStats()):
        assert codec.decode(key, data, t_s) == rerun.decode(key, data, t_s)
        assert vars_of(codec.measurement) == vars_of(rerun.measurement)
        codec.check_timeouts(t_s)
        rerun.check_timeouts(t_s)
        assert (codec.all_fresh, codec.all_valid, codec.all_current) == (
            rerun.all_fresh,
            rerun.all_valid,
            rerun.all_current,
        )
    assert codec.per_message() == rerun.per_message() and codec.timeout_events == rerun.timeout_events
    assert sum(row["accepted"] for row in codec.per_message().values()) > 1000
    for step in range(50):
        for out in (codec.outputs, rerun.outputs):
            out.c_hat, out.compensated_torque_nm, out.rejected_frames = 0.5 + step / 100, -step * 3.3, step
        for a, b in zip(codec.tx, rerun.tx, strict=True):
            assert bytes(codec.encode(a)) == bytes(rerun.encode(b))


def vars_of(m: object) -> dict[str, object]:
    return {name: getattr(m, name) for name in type(m).__slots__}  # type: ignore[attr-defined]


def test_show_code_of_one_message_and_of_an_unknown_one() -> None:
    result = run_cli("dbc", "show-code", "EMS_DATA", "--config", str(FILES / "other_vehicle.toml"))
    assert result.returncode == 0, result.stderr
    assert list(_printed_code(result.stdout)) == [("decode", "EMS_DATA")]
    assert result.stdout.count("def decode(data, t_s):") == 1
    result = run_cli("dbc", "show-code", "NO_SUCH")
    assert result.returncode == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "'NO_SUCH'" in result.stderr
