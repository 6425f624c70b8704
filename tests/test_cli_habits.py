"""The command-line habits of python-can and cantools: -i/-c/-b, --dbc, `-` for stdin with
--format, and every option with choices naming them in its help."""

from __future__ import annotations

import argparse
import gzip
import io
import json
import shutil
import sys
from pathlib import Path

import pytest

from firmware_py.cli import build_parser, main
from tests.conftest import ROOT, SHIPPED_TOML

SAMPLE = ROOT / "dbc" / "samples" / "paper_faults.log"
DBC = ROOT / "dbc" / "torquecomp_p2.dbc"


class _Stdin:
    """Standard input whose bytes are `data` (as `sys.stdin.buffer` reads them)."""

    def __init__(self, data: bytes) -> None:
        self.buffer = io.BufferedReader(io.BytesIO(data))


def _replay_json(capsys, *args: str) -> dict[str, object]:
    assert main(["replay", *args, "--json"]) == 0
    summary: dict[str, object] = json.loads(capsys.readouterr().out)
    return summary


@pytest.fixture(scope="module")
def from_file() -> dict[str, object]:
    from firmware_py.config import load_config
    from firmware_py.replay import run_replay

    return run_replay(load_config(SHIPPED_TOML), SAMPLE).summary()


@pytest.mark.parametrize("compress", [False, True], ids=["plain", "gzip"])
def test_replay_reads_standard_input_with_format(monkeypatch, capsys, from_file, compress: bool) -> None:
    data = SAMPLE.read_bytes()
    monkeypatch.setattr(sys, "stdin", _Stdin(gzip.compress(data) if compress else data))
    summary = _replay_json(capsys, "-", "--format", "log")
    assert summary["log"] == "-"
    for key in ("frames", "steps", "c_hat_final", "adapting_steps", "rejected", "malformed_lines"):
        assert summary[key] == from_file[key], key


def test_standard_input_needs_a_format_and_a_streamable_one(monkeypatch, capsys) -> None:
    monkeypatch.setattr(sys, "stdin", _Stdin(SAMPLE.read_bytes()))
    assert main(["replay", "-"]) == 2
    assert "needs --format" in capsys.readouterr().err
    assert main(["replay", "-", "--format", "db"]) == 2
    assert "cannot be read from standard input" in capsys.readouterr().err


def test_format_overrides_the_suffix(tmp_path: Path, capsys, from_file) -> None:
    renamed = tmp_path / "drive.txt"
    shutil.copy(SAMPLE, renamed)
    assert main(["replay", str(renamed)]) == 2
    assert "name it with --format" in capsys.readouterr().err
    summary = _replay_json(capsys, str(renamed), "--format", "log")
    assert summary["c_hat_final"] == from_file["c_hat_final"]


def test_asc_from_standard_input(tmp_path: Path, monkeypatch, capsys) -> None:
    """A python-can text format through stdin: the same frames as from its file."""
    import can

    asc = tmp_path / "sample.asc"
    with can.ASCWriter(str(asc)) as writer:
        for line in SAMPLE.read_text().splitlines()[:400]:
            stamp, _, frame = line.partition(") ")
            ident, _, payload = frame.split(" ")[1].partition("#")
            if len(ident) not in (3, 8) or not all(c in "0123456789ABCDEFabcdef" for c in ident + payload):
                continue
            message = can.Message(
                timestamp=float(stamp[1:]),
                arbitration_id=int(ident, 16),
                data=bytes.fromhex(payload),
                is_extended_id=len(ident) == 8,
            )
            writer.on_message_received(message)
    by_file = _replay_json(capsys, str(asc))
    monkeypatch.setattr(sys, "stdin", _Stdin(asc.read_bytes()))
    by_stdin = _replay_json(capsys, "-", "--format", "asc")
    assert by_file["frames"] == by_stdin["frames"] and by_file["frames"]
    assert by_file["c_hat_final"] == by_stdin["c_hat_final"]


def test_dbc_option_replaces_the_configurations_dbc(tmp_path: Path, capsys) -> None:
    own = tmp_path / "copy.dbc"
    shutil.copy(DBC, own)
    assert main(["dbc", "check", "--dbc", str(own)]) == 0
    assert str(own) in capsys.readouterr().out
    assert main(["dbc", "check", "--dbc", str(tmp_path / "missing.dbc")]) == 2
    assert "missing.dbc: found no such file" in capsys.readouterr().err
    assert main(["replay", str(SAMPLE), "--dbc", str(tmp_path / "missing.dbc")]) == 2
    capsys.readouterr()


def test_no_strict_loads_the_contract_leniently(tmp_path: Path, capsys) -> None:
    """A DBC whose two unmapped signals overlap: refused strictly, taken with --no-strict."""
    text = DBC.read_text()
    overlapping = text.replace(
        " SG_ EngRunning : 32|1@1+",
        ' SG_ EngVariant : 32|8@1+ (1,0) [0|255] "" TQC\n SG_ EngRunning : 32|1@1+',
        1,
    )
    assert overlapping != text
    own = tmp_path / "overlapping.dbc"
    own.write_text(overlapping)
    assert main(["dbc", "check", "--dbc", str(own)]) == 2
    assert "--no-strict" in capsys.readouterr().err
    assert main(["dbc", "check", "--dbc", str(own), "--no-strict"]) == 0
    capsys.readouterr()
    config = tmp_path / "lenient.toml"
    toml = SHIPPED_TOML.read_text().replace('dbc = "torquecomp_p2.dbc"', f'dbc = "{own}"')
    config.write_text(toml.replace("dbc_strict = true", "dbc_strict = false"))
    assert main(["dbc", "check", "--config", str(config)]) == 0


def test_bus_options_take_python_cans_short_forms() -> None:
    args = build_parser("run").parse_args(
        ["run", "--config", "x.toml", "-i", "socketcan", "-c", "can1", "-b", "250000"]
    )
    assert (args.interface, args.channel, args.bitrate) == ("socketcan", "can1", 250000)
    from vcan_sim.cli import build_parser as sim_parser

    args = sim_parser().parse_args(["-i", "virtual", "-c", "bench0"])
    assert (args.interface, args.channel) == ("virtual", "bench0")
    args = build_parser("bench").parse_args(["bench", "hil", "-i", "socketcan", "-c", "vcan0"])
    assert (args.interface, args.channel) == ("socketcan", "vcan0")


def _parsers(parser: argparse.ArgumentParser, name: str) -> list[tuple[str, argparse.ArgumentParser]]:
    found = [(name, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                found += _parsers(sub, f"{name} {sub_name}")
    return found


def _all_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    from vcan_sim.attack import build_parser as attack_parser
    from vcan_sim.cli import build_parser as sim_parser
    from vcan_sim.fleetcli import build_parser as fleet_parser

    return (
        _parsers(build_parser(None), "torquecomp")
        + _parsers(sim_parser(), "vcan-sim")
        + _parsers(attack_parser(), "vcan-sim attack")
        + _parsers(fleet_parser(), "vcan-sim fleet")
    )


def test_every_option_with_choices_lists_them_in_its_help() -> None:
    """`--help` shows an option's choices either in its usage ({a,b}) or, with a metavar, in its
    text; every choice must be there."""
    checked = 0
    for name, parser in _all_parsers():
        help_text = parser.format_help()
        for action in parser._actions:
            if (
                not action.choices
                or isinstance(action, argparse._SubParsersAction)
                or not action.option_strings
            ):
                continue
            checked += 1
            shown = help_text if action.metavar is None else (action.help or "")
            missing = [c for c in action.choices if str(c) not in shown]
            assert not missing, f"{name} {action.option_strings[0]}: choices {missing} not in its help"
            assert action.help, f"{name} {action.option_strings[0]}: no help"
    assert checked >= 8


def test_law_and_scenario_options_list_every_value() -> None:
    """--law and --scenario take a name from a fixed set, checked with a one-line error rather
    than argparse's: their help lists the set."""
    from firmware_py.laws import LAWS
    from vcan_sim.scenarios import SCENARIOS

    wanted = {"--law": sorted(LAWS), "--scenario": SCENARIOS}
    seen = set()
    for name, parser in _all_parsers():
        for action in parser._actions:
            for option, values in wanted.items():
                if option in action.option_strings:
                    seen.add((name, option))
                    missing = [v for v in values if v not in (action.help or "")]
                    assert not missing, f"{name} {option}: {missing} not in its help"
    assert {
        ("torquecomp replay", "--law"),
        ("vcan-sim", "--scenario"),
        ("torquecomp bench hil", "--scenario"),
    } <= seen
