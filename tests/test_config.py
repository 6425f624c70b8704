"""Configuration loading: every kind of error names file, key, found and expected; the CLI exits 2."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from firmware_py.codec import FrameCodec
from firmware_py.config import load_config
from firmware_py.errors import ConfigError
from tests.conftest import ROOT, SHIPPED_TOML, run_cli

DBC = ROOT / "dbc" / "torquecomp_p2.dbc"


def write_config(tmp_path: Path, old: str = "", new: str = "", dbc: Path = DBC) -> Path:
    """The shipped configuration with one text replacement, the DBC path made absolute."""
    text = SHIPPED_TOML.read_text(encoding="utf-8")
    text = text.replace('dbc = "torquecomp_p2.dbc"', f'dbc = "{dbc}"')
    if old:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "config.toml"
    path.write_text(text, encoding="utf-8")
    return path


def load_error(path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        config = load_config(path)
        FrameCodec.from_contract(config.contract, config.vehicle)
    return info.value


def test_shipped_config_loads_into_frozen_objects(shipped_config) -> None:
    assert shipped_config.vehicle.engine_inertia_kg_m2 == 0.15
    assert shipped_config.vehicle.gear_ratios[2] == 1.80
    assert shipped_config.contract.dbc.name == "torquecomp_p2.dbc"
    assert shipped_config.loop.period_s == 0.01
    with pytest.raises(AttributeError):
        shipped_config.vehicle.engine_inertia_kg_m2 = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("old", "new", "key", "found", "expected"),
    [
        ('dbc = "', 'dbx = "', "contract.dbx", "unknown key", "one of"),
        (
            "engine_inertia_kg_m2 = 0.15",
            'engine_inertia_kg_m2 = "heavy"',
            "vehicle.engine_inertia_kg_m2",
            "'heavy'",
            "a number",
        ),
        (
            "engine_inertia_kg_m2 = 0.15",
            "engine_inertia_kg_m2 = -0.15",
            "vehicle.engine_inertia_kg_m2",
            "-0.15",
            "must lie in [0.02, 10]",
        ),
        (
            "output_shaft_damping_nm_s_per_rad = 6.0",
            "output_shaft_damping_nm_s_per_rad = -1.0",
            "vehicle.output_shaft_damping_nm_s_per_rad",
            "-1.0",
            "must lie in [0, 10000]",
        ),
        # beyond a road vehicle's range: such a value silently froze the estimator before
        ("wheel_radius_m = 0.336", "wheel_radius_m = inf", "vehicle.wheel_radius_m", "inf", "[0.15, 1]"),
        ("wheel_radius_m = 0.336", "wheel_radius_m = 1e308", "vehicle.wheel_radius_m", "1e+308", "[0.15, 1]"),
        (
            "output_shaft_stiffness_nm_per_rad = 1500.0",
            "output_shaft_stiffness_nm_per_rad = inf",
            "vehicle.output_shaft_stiffness_nm_per_rad",
            "inf",
            "[50, 1e+06]",
        ),
        ("gear_ratios = [4.21,", "gear_ratios = [1e308,", "vehicle.gear_ratios", "1e+308", "[0.2, 20]"),
        ("c_min = 0.5", "c_min = 1e-9", "estimator.c_min", "1e-09", "[0.2, 1)"),
        ("c_max = 1.5", "c_max = 1e9", "estimator.c_max", "1000000000.0", "(1, 5]"),
        ("gear_ratios = [4.21,", 'gear_ratios = ["first",', "vehicle.gear_ratios[0]", "'first'", "a number"),
        ("period_s = 0.01", "period_s = 0", "loop.period_s", "0", "between"),
        ("realtime_priority = 10", "realtime_priority = 100", "loop.realtime_priority", "100", "1-99"),
        ("realtime_priority = 10", "realtime_priority = 2.5", "loop.realtime_priority", "2.5", "an integer"),
        ("align_delay_s = 0.0", "align_delay_s = 0.7", "loop.align_delay_s", "0.7", "up to 0.5 s"),
        (
            'signal = "EngRunning", unit = "1" }',
            'signal = "EngRunning", unit = "1", above = "x" }',
            "contract.inputs.engine_running.above",
            "'x'",
            "a number",
        ),
        (
            'signal = "EngRunning", unit = "1" }',
            'signal = "EngRunning", unit = "1", above = 0.5, lookup = [0, 1] }',
            "contract.inputs.engine_running.above",
            "0.5",
            "not together with lookup",
        ),
        ("late_multiple = 2.5", "late_multiple = 20.0", "contract.late_multiple", "20.0", "timeout_multiple"),
        ("bitrate = 500000", "bitrate = true", "bus.bitrate", "True", "an integer"),
        ("[loop]", "[lopp]", "lopp", "unknown table", "one of"),
        (
            'unit = "rpm" }',
            'unit = "furlongs" }',
            "contract.inputs.engine_speed_rad_s.unit",
            "furlongs",
            "one of",
        ),
        (
            "engine_running = {",
            "engine_runnning = {",
            "contract.inputs.engine_runnning",
            "unknown quantity",
            "one of",
        ),
    ],
)
def test_value_errors_name_key_found_expected(tmp_path, old, new, key, found, expected) -> None:
    error = load_error(write_config(tmp_path, old, new))
    assert error.file.endswith("config.toml")
    assert error.key == key
    assert found in error.found
    assert expected in error.expected


def test_missing_required_key(tmp_path) -> None:
    path = write_config(tmp_path, f'dbc = "{DBC}"', "")
    error = load_error(path)
    assert error.key == "contract.dbc"
    assert "missing" in error.found


def test_missing_mapping_of_a_required_quantity(tmp_path) -> None:
    path = write_config(
        tmp_path, 'motor_torque_nm = { message = "MOT_1", signal = "MotTrq", unit = "Nm" }', ""
    )
    error = load_error(path)
    assert error.key == "contract.inputs.motor_torque_nm" and "not mapped" in error.found


def test_mapping_to_a_signal_the_dbc_lacks(tmp_path) -> None:
    error = load_error(write_config(tmp_path, 'signal = "MotTrq"', 'signal = "MotTorque"'))
    assert error.key == "contract.inputs.motor_torque_nm"
    assert "'MotTorque'" in error.found and "MotTrq" in error.expected


def test_mapping_to_a_message_the_dbc_lacks(tmp_path) -> None:
    error = load_error(
        write_config(
            tmp_path, 'message = "MOT_1", signal = "MotSpeed"', 'message = "MOT_9", signal = "MotSpeed"'
        )
    )
    assert error.key == "contract.inputs.motor_speed_rad_s" and "MOT_9" in error.found


def test_mapping_the_checksum_as_data_is_refused(tmp_path) -> None:
    error = load_error(write_config(tmp_path, 'signal = "MotTrq"', 'signal = "Checksum"'))
    assert error.key == "contract.inputs.motor_torque_nm" and "integrity" in error.found


def test_unknown_profile(tmp_path) -> None:
    error = load_error(write_config(tmp_path, 'profile = "torquecomp-crc8"', 'profile = "crc99"'))
    assert error.key == "contract.profile" and "torquecomp-crc8" in error.expected


def test_invalid_toml(tmp_path) -> None:
    path = tmp_path / "config.toml"
    path.write_text("[bus\ninterface = ", encoding="utf-8")
    error = load_error(path)
    assert "invalid TOML" in error.found


def test_missing_file(tmp_path) -> None:
    error = load_error(tmp_path / "nope.toml")
    assert "no such file" in error.found


@pytest.mark.parametrize(
    "content",
    [
        DBC.read_text(encoding="utf-8")[:900],  # truncated mid-message
        "this is not a DBC at all\n\x00\x01garbage",
        DBC.read_text(encoding="utf-8").replace(" SG_ MotTrq : 16|16@1-", " SG_ MotTrq : 8|16@1-"),  # overlap
    ],
    ids=["truncated", "garbage", "overlapping-signals"],
)
def test_bad_dbc_is_a_config_error(tmp_path, content: str) -> None:
    dbc = tmp_path / "bad.dbc"
    dbc.write_text(content, encoding="utf-8")
    error = load_error(write_config(tmp_path, dbc=dbc))
    assert error.file == str(dbc)
    assert "does not load" in error.found or "lacks" in error.found


def test_cli_config_error_is_one_line_exit_2(tmp_path) -> None:
    path = write_config(tmp_path, "engine_inertia_kg_m2 = 0.15", "engine_inertia_kg_m2 = -1")
    result = run_cli("dbc", "check", "--config", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "vehicle.engine_inertia_kg_m2" in lines[0] and "Traceback" not in result.stderr


def test_cli_check_ok(tmp_path) -> None:
    result = run_cli("dbc", "check")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("OK:")


def test_shipped_file_documents_the_defaults(shipped_config) -> None:
    """Every value written in the shipped, commented example is the code's default: they cannot drift."""
    from firmware_py.config import BusConfig, LoopConfig
    from firmware_py.laws.params import LAW_PARAMS, EstimatorParams
    from firmware_py.vehicle import VehicleParams

    assert shipped_config.vehicle == VehicleParams()
    assert shipped_config.estimator == EstimatorParams()
    for name, cls in LAW_PARAMS.items():
        assert shipped_config.law_params[name] == cls(), name
    assert shipped_config.bus == BusConfig()
    assert shipped_config.loop == LoopConfig()


@pytest.mark.parametrize(
    ("old", "new", "key", "found", "expected"),
    [
        (  # an output on an input's signal: it would forge ENG_1's speed for every node
            'c_hat = { message = "TQC_1", signal = "CHat"',
            'c_hat = { message = "ENG_1", signal = "EngSpeed"',
            "contract.outputs.c_hat",
            "the ID of input message ENG_1",
            "no input is read from",
        ),
        (  # two outputs on one signal
            'state = { message = "TQC_1", signal = "EstState"',
            'state = { message = "TQC_1", signal = "CHat"',
            "contract.outputs.state",
            "TQC_1.CHat, which already carries c_hat",
            "one output per signal",
        ),
        (  # one signal feeding two inputs
            'engine_running = { message = "ENG_1", signal = "EngRunning"',
            'engine_running = { message = "ENG_1", signal = "EngSpeed"',
            "contract.inputs.engine_running",
            "ENG_1.EngSpeed, which already feeds engine_speed_rad_s",
            "one input per signal",
        ),
    ],
)
def test_the_mapping_is_checked_as_a_whole(tmp_path, old, new, key, found, expected) -> None:
    error = load_error(write_config(tmp_path, old, new))
    assert error.key == key
    assert found in error.found
    assert expected in error.expected


def test_an_output_message_at_an_input_id_is_refused(tmp_path) -> None:
    """A DBC whose TQC_1 sits at ENG_1's ID (0x100) loads in cantools; the contract refuses it."""
    dbc = tmp_path / "moved.dbc"
    dbc.write_text(re.sub(r"\b768\b", "256", DBC.read_text()), encoding="ascii")  # 0x300 -> 0x100
    error = load_error(write_config(tmp_path, dbc=dbc))
    assert error.key == "contract.outputs.c_hat"
    assert "message TQC_1 (ID 0x100), the ID of input message ENG_1" in error.found
