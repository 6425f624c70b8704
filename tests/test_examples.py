"""The worked mappings shipped in examples/: a conventional Toyota and a Hyundai/Kia on opendbc's
DBCs. The tests use small DBCs written here with those files' messages (tests/files/*_subset.dbc:
IDs, bit positions, scales, as opendbc publishes them), named with --dbc as a user names a copy."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest

from firmware_py.codec import FrameCodec
from firmware_py.config import Config, load_config, replace_dbc
from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN
from tests.conftest import ROOT

EXAMPLES = ROOT / "examples"
FILES = ROOT / "tests" / "files"
RPM = 2.0 * math.pi / 60.0


def _example(name: str) -> tuple[Config, FrameCodec, object]:
    dbc = FILES / f"{name}_subset.dbc"
    config = replace_dbc(load_config(EXAMPLES / f"{name}.toml"), dbc)
    codec = FrameCodec.from_contract(config.contract, config.vehicle)
    return config, codec, cantools.database.load_file(str(dbc), strict=True)


def _toyota_sum(message: object, data: bytes, checksum: str) -> bytes:
    """`data` with its last byte (`checksum`) set as opendbc's toyota_checksum computes it: the
    length, the identifier's bytes and every payload byte but the last, summed mod 256."""
    assert message.get_signal_by_name(checksum).start == 63  # type: ignore[attr-defined]  # the last byte
    address = message.frame_id  # type: ignore[attr-defined]
    total = len(data)
    while address:
        total += address & 0xFF
        address >>= 8
    total += sum(data[:-1])
    return bytes(data[:-1]) + bytes([total & 0xFF])


def test_both_examples_name_the_dbc_by_its_file_name_and_load_leniently() -> None:
    for name in ("toyota_2017_ref_pt", "hyundai_kia_generic"):
        config = load_config(EXAMPLES / f"{name}.toml")
        assert config.contract.dbc.name == f"{name}.dbc" and not config.contract.dbc_strict
        assert config.vehicle.topology == "conventional"


def test_the_toyota_mapping_decodes_its_powertrain_frames() -> None:
    config, codec, db = _example("toyota_2017_ref_pt")
    m = codec.measurement
    frames = [
        ("ENG1F07", {"NE1": 1600.0, "ENGF07SM": 0}, "ENGF07SM"),
        ("ENG1S01", {"ETQREAL": 87.5, "ENG01SUM": 0}, "ENG01SUM"),
        ("ECT1F03", {"NT": 1598.4375, "SFTOUT": 0, "LUOUT": 1, "LUKG": 0, "ECTF03SM": 0}, "ECTF03SM"),
        ("VSC1F01", {"VXFR": 50.0, "VXFL": 50.01, "VXRR": 49.99, "VXRL": 50.0}, None),
        ("ECT1S92", {"B_GEAR": 3}, None),
    ]
    for name, values, checksum in frames:
        message = db.get_message_by_name(name)
        data = message.encode(values)
        if checksum:
            data = _toyota_sum(message, data, checksum)
        assert codec.decode(message.frame_id, data, 1.0), name
    assert m.engine_speed_rad_s == pytest.approx(1600.0 * RPM)
    assert m.engine_running == 1  # 1600 rpm is above the threshold
    assert m.engine_torque_nominal_nm == pytest.approx(87.5)
    assert m.motor_speed_rad_s == pytest.approx(1598.4375 * RPM)  # the turbine: the model's ω_t
    assert m.engine_clutch_state == CLUTCH_LOCKED  # LUOUT 1
    assert m.gear == 3 and m.shift_in_progress == 0  # no shift flag mapped
    wheel = 50.01 / 3.6 / config.vehicle.wheel_radius_m
    assert m.wheel_speed_fl_rad_s == pytest.approx(wheel, abs=1e-9)  # the DBC's offset -67.67 km/h
    # a wrong checksum is refused and counted, the engine stopped reads as not running
    eng = db.get_message_by_name("ENG1F07")
    bad = bytearray(_toyota_sum(eng, eng.encode({"NE1": 0.0, "ENGF07SM": 0}), "ENGF07SM"))
    bad[-1] ^= 0x01
    assert not codec.decode(eng.frame_id, bytes(bad), 1.01)
    assert codec.decode(
        eng.frame_id, _toyota_sum(eng, eng.encode({"NE1": 0.0, "ENGF07SM": 0}), "ENGF07SM"), 1.02
    )
    assert m.engine_running == 0 and m.engine_speed_rad_s == 0.0
    ect = db.get_message_by_name("ECT1F03")
    open_ = ect.encode({"NT": 1400.0, "SFTOUT": 0, "LUOUT": 0, "LUKG": 0, "ECTF03SM": 0})
    assert codec.decode(ect.frame_id, _toyota_sum(ect, open_, "ECTF03SM"), 1.03)
    assert m.engine_clutch_state == CLUTCH_OPEN


def test_the_hyundai_mapping_combines_the_percentages_with_the_reference_torque() -> None:
    _config, codec, db = _example("hyundai_kia_generic")
    m = codec.measurement
    ems11, ems12 = db.get_message_by_name("EMS11"), db.get_message_by_name("EMS12")
    values = {"F_N_ENG": 0, "TQI_ACOR": 50.0, "N": 2000.0, "TQI": 50.0, "TQFR": 12.5}
    assert codec.decode(ems11.frame_id, ems11.encode(values), 1.0)
    assert m.engine_torque_nominal_nm == 0.0  # no reference torque yet
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 3, "TQ_STND": 300.0}), 1.001)
    assert m.engine_torque_indicated_nm == pytest.approx(150.0)
    assert m.engine_torque_friction_nm == pytest.approx(37.5)
    assert m.engine_torque_nominal_nm == pytest.approx(112.5)  # the net follows the reference
    # a frame of another multiplexer value carries no reference: the torque stays
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 0, "CAN_VERS": 3}), 1.002)
    assert m.engine_torque_nominal_nm == pytest.approx(112.5)
    for name, values in (
        ("TCU11", {"SWI_GS": 1, "N_TC": 1990.0, "CF_Tcu_Alive1": 0, "CF_Tcu_ChkSum1": 0}),
        ("TCU12", {"CUR_GR": 4, "CF_Tcu_Alive": 0, "CF_Tcu_ChkSum": 0}),
        ("WHL_SPD11", {"WHL_SPD_FL": 60.0, "WHL_SPD_FR": 60.03125, "WHL_SPD_RL": 60.0, "WHL_SPD_RR": 60.0}),
    ):
        message = db.get_message_by_name(name)
        assert codec.decode(message.frame_id, message.encode(values), 1.003), name
    assert m.engine_speed_rad_s == pytest.approx(2000.0 * RPM) and m.engine_running == 1
    assert m.motor_speed_rad_s == pytest.approx(1990.0 * RPM)
    assert m.gear == 4 and m.shift_in_progress == 1
    assert m.engine_clutch_state == CLUTCH_OPEN  # no lock-up state: the speeds decide (sync)


def test_an_example_is_refused_against_a_dbc_without_its_messages() -> None:
    from firmware_py.errors import ConfigError

    config = replace_dbc(
        load_config(EXAMPLES / "toyota_2017_ref_pt.toml"), FILES / "hyundai_kia_generic_subset.dbc"
    )
    with pytest.raises(ConfigError, match="ENG1F07"):
        FrameCodec.from_contract(config.contract, config.vehicle)


def test_dbc_check_accepts_each_example_with_its_dbc(capsys: pytest.CaptureFixture[str]) -> None:
    from firmware_py.cli import main

    for name in ("toyota_2017_ref_pt", "hyundai_kia_generic"):
        dbc = Path(FILES / f"{name}_subset.dbc")
        assert main(["dbc", "check", "--config", str(EXAMPLES / f"{name}.toml"), "--dbc", str(dbc)]) == 0
        assert "OK:" in capsys.readouterr().out


def test_a_threshold_decodes_alike_through_value_tables_and_arithmetic(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """`above` (engine_running from NE1) in both compiled paths: a table of every bit pattern, and
    the arithmetic wide fields use; the threshold itself is not above it."""
    from firmware_py import codegen

    _config, tabled, db = _example("toyota_2017_ref_pt")
    monkeypatch.setattr(codegen, "TABLE_MAX_BITS", 0)
    _config, arithmetic, _db = _example("toyota_2017_ref_pt")
    eng = db.get_message_by_name("ENG1F07")
    threshold_rpm = 41.9 / RPM
    for k, rpm in enumerate((0.0, 350.0, threshold_rpm - 0.5, threshold_rpm + 0.5, 800.0, 6000.0, -50.0)):
        data = _toyota_sum(eng, eng.encode({"NE1": rpm, "ENGF07SM": 0}), "ENGF07SM")
        assert tabled.decode(eng.frame_id, data, 0.1 * k) == arithmetic.decode(eng.frame_id, data, 0.1 * k)
        for codec in (tabled, arithmetic):
            m = codec.measurement
            assert m.engine_running == (1 if m.engine_speed_rad_s > 41.9 else 0), rpm
            assert isinstance(m.engine_running, int)
        assert tabled.measurement.engine_speed_rad_s == arithmetic.measurement.engine_speed_rad_s


@pytest.mark.parametrize("name", ["toyota_2017_ref_pt", "hyundai_kia_generic"])
def test_a_simulated_drive_written_in_the_example_contract_is_estimated_through_it(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """vcan-sim writes the conventional car's frames in the car's own contract (--contract-config,
    at the road tier's timing), and `torquecomp replay` with the example mapping learns C from
    them as from the simulator's own contract: every frame accepted, the three locked periods
    adapted on, Ĉ near the true C."""
    import json

    from firmware_py.cli import main as torquecomp
    from vcan_sim.cli import main as vcan_sim

    config, dbc, log = EXAMPLES / f"{name}.toml", FILES / f"{name}_subset.dbc", tmp_path / "drive.log"
    argv = ["--scenario", "lockup", "--c-true", "1.1", "--seed", "3", "--timing", "road", "--log", str(log)]
    assert vcan_sim([*argv, "--contract-config", str(config), "--contract-dbc", str(dbc)]) == 0
    ids = {line.split()[2].split("#")[0] for line in log.read_text().splitlines()}
    db = cantools.database.load_file(str(dbc), strict=True)
    assert ids == {f"{m.frame_id:03X}" for m in db.messages}  # the car's IDs, none of ours
    capsys.readouterr()
    # the road tier's timing kept, message by message, but for a display message on its own cycle
    assert torquecomp(["dbc", "decode", str(log), "--dbc", str(dbc), "--gaps", "--json"]) == 0
    gaps = json.loads(capsys.readouterr().out)
    for message, g in gaps.items():
        if message == "ECT1S92":
            assert g["median_ms"] == pytest.approx(100.0, abs=2.0)
        else:
            assert g["p99_ms"] < 41.0 and 10.0 < g["median_ms"] < 34.0, message
    assert torquecomp(["replay", str(log), "--config", str(config), "--dbc", str(dbc), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert sum(result["rejected"].values()) == 0 and result["inputs_never_seen"] == {}
    assert result["adapt_periods"] == 3
    assert abs(result["c_hat_final"] - 1.1) < 0.02


def test_the_simulator_refuses_a_mapping_it_cannot_fill(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vcan_sim.cli import main as vcan_sim

    log = tmp_path / "drive.log"
    with pytest.raises(SystemExit) as info:  # a conventional car's mapping for the P2 car
        vcan_sim(
            [
                "--scenario",
                "paper",
                "--log",
                str(log),
                "--contract-config",
                str(EXAMPLES / "toyota_2017_ref_pt.toml"),
            ]
        )
    assert info.value.code == 2 and "a conventional car's mapping" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--contract-dbc", "x.dbc"], "give it with --contract-config"),
        (["--contract-config", "no-such.toml"], "--contract-config no-such.toml"),
        (
            ["--contract-config", str(EXAMPLES / "toyota_2017_ref_pt.toml"), "--contract-dbc", "no-such.dbc"],
            "no-such.dbc",
        ),
    ],
)
def test_vcan_sim_says_what_is_wrong_with_a_contract_to_write(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vcan_sim.cli import main as vcan_sim

    with pytest.raises(SystemExit) as info:
        vcan_sim(["--scenario", "lockup", "--duration", "1", "--log", str(tmp_path / "x.log"), *extra])
    err = capsys.readouterr().err
    assert info.value.code == 2 and message in err and err.count("\n") == 1


def test_the_recoder_refuses_a_sum_it_cannot_split(tmp_path: Path) -> None:
    from firmware_py.config import default_config_path
    from vcan_sim.recode import RecodeError, Recoder

    text = (
        (EXAMPLES / "hyundai_kia_generic.toml")
        .read_text()
        .replace(
            'unit = "%", times = "engine_torque_reference_nm" }',
            'unit = "%", plus = "engine_torque_reference_nm" }',
            1,
        )
    )
    text = text.replace(
        'dbc = "hyundai_kia_generic.dbc"', f'dbc = "{FILES / "hyundai_kia_generic_subset.dbc"}"'
    )
    target = tmp_path / "sum.toml"
    target.write_text(text)
    with pytest.raises(RecodeError, match="plus"):
        Recoder(load_config(default_config_path("conventional")), load_config(target))


@pytest.mark.parametrize("option", ["above = 0.5", "lookup = [0, 1]", 'times = "gear"'])
def test_an_output_refuses_an_inputs_option(option: str, tmp_path: Path) -> None:
    from firmware_py.errors import ConfigError
    from tests.conftest import SHIPPED_TOML

    old = 'c_hat = { message = "TQC_1", signal = "CHat", unit = "1" }'
    text = SHIPPED_TOML.read_text()
    assert old in text
    text = text.replace(old, old[:-2] + f", {option} }}").replace(
        'dbc = "torquecomp_p2.dbc"', f'dbc = "{ROOT / "dbc" / "torquecomp_p2.dbc"}"'
    )
    path = tmp_path / "out.toml"
    path.write_text(text)
    config = load_config(path)
    with pytest.raises(ConfigError, match=f"contract.outputs.c_hat.{option.split()[0]}"):
        FrameCodec.from_contract(config.contract, config.vehicle)


def test_frame_gaps_are_nearest_rank_percentiles_in_ms() -> None:
    from firmware_py.commands.dbc import frame_gaps

    times = [0.0, 0.010, 0.030, 0.040, 0.050]  # gaps 10, 20, 10, 10 ms
    g = frame_gaps(times)
    assert g["frames"] == 5
    assert g["p01_ms"] == pytest.approx(10.0) and g["median_ms"] == pytest.approx(10.0)
    assert g["p99_ms"] == pytest.approx(20.0)
    assert frame_gaps([1.0]) == {"frames": 1, "p01_ms": None, "median_ms": None, "p99_ms": None}
