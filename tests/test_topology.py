"""Powertrain topology as configuration: a conventional car (automatic gearbox, torque converter
with a lock-up clutch, no motor) is mapped by what it has, and the model follows it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cantools
import pytest
from test_estimator_driveline import SYNTHETIC_LAW, VEHICLE, SyntheticDriveline

from firmware_py.codec import FrameCodec
from firmware_py.config import Config, load_config
from firmware_py.errors import ConfigError
from firmware_py.estimator import Estimator
from firmware_py.integrity import get_profile
from firmware_py.laws.params import EstimatorParams
from firmware_py.layout import BitField, keep_mask
from firmware_py.measurement import CLUTCH_LOCKED
from firmware_py.replay import run_replay
from firmware_py.topology import ABSENT_INPUTS, CONVENTIONAL, REQUIRED_INPUTS
from firmware_py.vehicle import VehicleParams
from tests.conftest import ROOT

CONVENTIONAL_TOML = ROOT / "dbc" / "torquecomp_conv.toml"
#: The shipped conventional configuration's converter (assumed values, dbc/torquecomp_conv.toml).
CONVENTIONAL_VEHICLE = dataclasses.replace(
    VEHICLE, topology=CONVENTIONAL, pump_inertia_kg_m2=0.08, turbine_inertia_kg_m2=0.04
)


@pytest.fixture(scope="module")
def conventional() -> Config:
    return load_config(CONVENTIONAL_TOML)


def test_a_conventional_vehicle_has_a_converter_and_a_p2_hybrid_none() -> None:
    v = CONVENTIONAL_VEHICLE
    assert v.engine_side_inertia_kg_m2 == pytest.approx(0.15 + 0.08)
    assert v.input_side_inertia_kg_m2 == 0.04  # the turbine, not the (absent) motor
    assert VEHICLE.input_side_inertia_kg_m2 == VEHICLE.motor_inertia_kg_m2
    assert VEHICLE.engine_side_inertia_kg_m2 == VEHICLE.engine_inertia_kg_m2
    with pytest.raises(ValueError, match="pump_inertia_kg_m2: must lie in"):
        VehicleParams(topology=CONVENTIONAL, turbine_inertia_kg_m2=0.04)
    with pytest.raises(ValueError, match="only a conventional powertrain has a torque converter"):
        VehicleParams(pump_inertia_kg_m2=0.08)
    with pytest.raises(ValueError, match="topology: must be one of"):
        VehicleParams(topology="series_hybrid")


def test_the_conventional_mapping_has_no_motor_no_isg_no_engine_clutch(conventional: Config) -> None:
    inputs = set(conventional.contract.inputs)
    assert set(REQUIRED_INPUTS[CONVENTIONAL]) <= inputs
    assert not inputs & ABSENT_INPUTS[CONVENTIONAL]
    assert {"turbine_speed_rad_s", "lockup_clutch_state"} <= inputs


def _frame(
    db: cantools.database.Database, config: Config, name: str, values: dict[str, float]
) -> tuple[int, bytes]:
    message = db.get_message_by_name(name)
    full = {s.name: 0 for s in message.signals} | values
    data = bytearray(message.encode(full, strict=False))
    keep = keep_mask(8, BitField.of(message.get_signal_by_name("Checksum"), 8))
    full["Checksum"] = get_profile(config.contract.profile).checksum(message.frame_id, False, data, keep)
    return message.frame_id, bytes(message.encode(full, strict=False))


def test_turbine_speed_and_lockup_state_are_the_models_gearbox_input(conventional: Config) -> None:
    codec = FrameCodec.from_contract(conventional.contract, conventional.vehicle)
    db = cantools.database.load_file(str(conventional.contract.dbc), strict=True)
    m = codec.measurement
    assert m.gearbox_clutch_engaged == 1  # an automatic in gear transmits torque but while shifting
    key, data = _frame(
        db, conventional, "TCU_1", {"GearCurrent": 3, "TurbineSpeed": 2000.0, "LockupState": 2}
    )
    assert codec.decode(key, data, 1.0)
    assert m.motor_speed_rad_s == pytest.approx(2000.0 * 2 * 3.141592653589793 / 60)
    assert m.engine_clutch_state == CLUTCH_LOCKED and m.gear == 3
    assert m.motor_torque_nm == 0.0 and m.isg_torque_nm == 0.0  # no motor, no ISG: nothing mapped
    never = codec.inputs_never_seen()
    assert "turbine_speed_rad_s" not in never and "engine_speed_rad_s" in never  # the mapping's names


_TURBINE = 'turbine_speed_rad_s = { message = "TCU_1", signal = "TurbineSpeed", unit = "rpm" }\n'
_MOTOR_TORQUE = 'motor_torque_nm = { message = "ENG_1", signal = "EngTrqNetNom", unit = "Nm" }\n'


@pytest.mark.parametrize(
    ("replacement", "expected"),
    [
        (_MOTOR_TORQUE + _TURBINE, "an input a conventional powertrain does not have"),  # not taken as 0
        ("", r"turbine_speed_rad_s: found nothing \(quantity not mapped\)"),
    ],
    ids=["motor-torque-mapped", "turbine-missing"],
)
def test_a_conventional_mapping_is_checked_by_its_topology(
    tmp_path: Path, replacement: str, expected: str
) -> None:
    text = CONVENTIONAL_TOML.read_text().replace(
        'dbc = "torquecomp_conv.dbc"', f'dbc = "{ROOT / "dbc" / "torquecomp_conv.dbc"}"'
    )
    assert _TURBINE in text
    path = tmp_path / "c.toml"
    path.write_text(text.replace(_TURBINE, replacement))
    config = load_config(path)
    with pytest.raises(ConfigError, match=expected):
        FrameCodec.from_contract(config.contract, config.vehicle)


def test_a_p2_mapping_cannot_name_a_turbine(tmp_path: Path, shipped_config: Config) -> None:
    contract = dataclasses.replace(
        shipped_config.contract,
        inputs={
            **shipped_config.contract.inputs,
            "turbine_speed_rad_s": shipped_config.contract.inputs["motor_speed_rad_s"],
        },
    )
    with pytest.raises(ConfigError, match="an input a p2_hybrid powertrain does not have"):
        FrameCodec.from_contract(contract, shipped_config.vehicle)


def test_lock_detection_by_state_needs_a_lockup_state(tmp_path: Path) -> None:
    text = CONVENTIONAL_TOML.read_text().replace(
        'dbc = "torquecomp_conv.dbc"', f'dbc = "{ROOT / "dbc" / "torquecomp_conv.dbc"}"'
    )
    text = text.replace(
        'lockup_clutch_state = { message = "TCU_1", signal = "LockupState", unit = "1" }\n', ""
    )
    path = tmp_path / "c.toml"
    path.write_text(text)  # lock_detection = "both"
    with pytest.raises(ConfigError, match="without a lockup_clutch_state input"):
        load_config(path)
    path.write_text(text.replace('lock_detection = "both"', 'lock_detection = "sync"'))
    assert load_config(path).estimator.lock_detection == "sync"


@pytest.mark.parametrize("c_true", [0.85, 1.1])
def test_the_estimator_learns_c_on_a_locked_conventional_driveline(c_true: float) -> None:
    """Eq. 5 with T_m = 0 and the converter's inertias (ideal signals): Ĉ within 0.001; the same
    data through the P2 vehicle's inertias (no pump, the motor's J_m for the turbine) end more
    than twice as far off, so the topology's inertias are what the model uses."""
    plant = SyntheticDriveline(c_true, vehicle=CONVENTIONAL_VEHICLE, motor=False)
    right = Estimator(CONVENTIONAL_VEHICLE, EstimatorParams(), SYNTHETIC_LAW)
    wrong = Estimator(VEHICLE, EstimatorParams(), SYNTHETIC_LAW)
    for _, m in plant.run():
        assert m.motor_torque_nm == 0.0
        right.step(m, 0.01, True, True, True)
        wrong.step(m, 0.01, True, True, True)
    assert abs(right.c_hat - c_true) <= 0.001
    assert abs(wrong.c_hat - c_true) > 2 * abs(right.c_hat - c_true) + 0.001


def test_a_conventional_log_replays(tmp_path: Path, conventional: Config) -> None:
    """Frames of the conventional contract through the whole loop: it runs, and says what it misses."""
    db = cantools.database.load_file(str(conventional.contract.dbc), strict=True)
    lines = []
    for k in range(300):
        t = 1.0 + 0.01 * k
        for name, values in (
            ("ENG_1", {"EngSpeed": 2000.0, "EngTrqNetNom": 60.0, "EngRunning": 1}),
            ("TCU_1", {"GearCurrent": 3, "TurbineSpeed": 2000.0, "LockupState": 2}),
        ):
            values = values | {"AliveCounter": k % 16}
            key, data = _frame(db, conventional, name, values)
            lines.append(f"({t:.6f}) can0 {key:03X}#{data.hex().upper()}")
    log = tmp_path / "conv.log"
    log.write_text("\n".join(lines) + "\n")
    result = run_replay(conventional, log)
    assert result.summary()["steps"] > 250
    assert set(result.summary()["inputs_never_seen"].values()) == {"ABS_1", "ENG_2"}
