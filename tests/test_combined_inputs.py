"""A torque sent as a percentage of a reference torque that a multiplexed message carries
(Hyundai/Kia's TQI_ACOR × TQ_STND): multiplexed inputs and quantities computed from two signals."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from firmware_py.codec import FrameCodec
from firmware_py.config import load_config
from firmware_py.errors import ConfigError
from firmware_py.integrity import get_profile
from firmware_py.layout import BitField, keep_mask
from tests.conftest import ROOT, SHIPPED_TOML

DBC = ROOT / "dbc" / "torquecomp_p2.dbc"

#: Two messages in the layout of opendbc's hyundai_kia_generic.dbc (EMS11 0x316 TQI_ACOR, 0.390625 %
#: per bit; EMS12 0x329 multiplexed by MUL_CODE 6|2, TQ_STND m3 at 0|6, 10 N·m per bit), with
#: no checksum or counter, as there.
EXTRA = """
BO_ 790 EMS11: 8 EMS
 SG_ TQI_ACOR : 8|8@1+ (0.390625,0) [0|99.609375] "%" TQC

BO_ 809 EMS12: 8 EMS
 SG_ MUL_CODE M : 6|2@1+ (1,0) [0|3] "" TQC
 SG_ TQ_STND m3 : 0|6@1+ (10,0) [0|630] "Nm" TQC
 SG_ OTHER_THING m1 : 0|6@1+ (1,0) [0|63] "" TQC
"""


@pytest.fixture
def hyundai_style(tmp_path: Path) -> Path:
    dbc = tmp_path / "p2_percent.dbc"
    text = DBC.read_text()
    cut = text.index("\nCM_ ") if "\nCM_ " in text else len(text)
    dbc.write_text(text[:cut] + EXTRA + text[cut:])
    toml = SHIPPED_TOML.read_text().replace('dbc = "torquecomp_p2.dbc"', f'dbc = "{dbc}"')
    old = 'engine_torque_nominal_nm = { message = "ENG_1", signal = "EngTrqNetNom", unit = "Nm" }'
    assert old in toml
    new = (
        'engine_torque_nominal_nm = { message = "EMS11", signal = "TQI_ACOR", unit = "%", '
        'times = "engine_torque_reference_nm" }\n'
        'engine_torque_reference_nm = { message = "EMS12", signal = "TQ_STND", unit = "Nm" }'
    )
    config = tmp_path / "percent.toml"
    rules = (
        '\n[contract.messages.EMS11]\nprofile = "none"\ncycle_time_s = 0.01\n'
        '\n[contract.messages.EMS12]\nprofile = "none"\ncycle_time_s = 0.1\n'
    )
    config.write_text(toml.replace(old, new) + rules)
    return config


def _frames(config_path: Path) -> tuple[FrameCodec, object]:
    config = load_config(config_path)
    codec = FrameCodec.from_contract(config.contract, config.vehicle)
    return codec, cantools.database.load_file(str(config.contract.dbc), strict=True)


def test_the_torque_is_the_percentage_times_the_reference(hyundai_style: Path) -> None:
    codec, db = _frames(hyundai_style)
    m = codec.measurement
    ems11, ems12 = db.get_message_by_name("EMS11"), db.get_message_by_name("EMS12")
    pct = ems11.encode({"TQI_ACOR": 25.0})  # 64 LSB: exactly 25 %
    assert codec.decode(ems11.frame_id, pct, 1.00)
    assert m.engine_torque_nominal_nm == 0.0  # no reference yet: its message is not fresh either
    assert m.engine_torque_t_s == 1.00
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 3, "TQ_STND": 400.0}), 1.005)
    assert m.engine_torque_reference_nm == 400.0
    assert m.engine_torque_nominal_nm == pytest.approx(100.0)  # recomputed when the reference came
    assert m.engine_torque_t_s == 1.00  # the percentage's frame is the torque's sample
    assert codec.decode(ems11.frame_id, ems11.encode({"TQI_ACOR": 50.0}), 1.01)
    assert m.engine_torque_nominal_nm == pytest.approx(200.0) and m.engine_torque_t_s == 1.01


def test_a_frame_of_another_multiplexer_value_leaves_the_reference(hyundai_style: Path) -> None:
    codec, db = _frames(hyundai_style)
    m = codec.measurement
    ems11, ems12 = db.get_message_by_name("EMS11"), db.get_message_by_name("EMS12")
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 3, "TQ_STND": 300.0}), 1.0)
    assert codec.decode(ems11.frame_id, ems11.encode({"TQI_ACOR": 50.0}), 1.001)
    assert m.engine_torque_nominal_nm == pytest.approx(150.0)
    # MUL_CODE 1 carries OTHER_THING on the same bits: not a reference torque of 630 N·m
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 1, "OTHER_THING": 63}), 1.1)
    assert m.engine_torque_reference_nm == 300.0 and m.engine_torque_nominal_nm == pytest.approx(150.0)
    assert codec.decode(ems11.frame_id, ems11.encode({"TQI_ACOR": 25.0}), 1.11)
    assert m.engine_torque_nominal_nm == pytest.approx(75.0)
    # and the generated decoder says so in its own code
    assert "sel" in codec.rx[ems12.frame_id].source and " == 3:" in codec.rx[ems12.frame_id].source


@pytest.mark.parametrize(
    ("replacement", "error"),
    [
        ('times = "engine_torque_nominal_nm"', "another mapped input quantity"),  # itself
        ('times = "gearbox_ratio"', "another mapped input quantity"),  # no input of that name
        ('times = "wheel_speed_fl_rad_s", plus = "gear"', "not together with plus"),
    ],
)
def test_combinations_that_make_no_sense_are_refused(
    hyundai_style: Path, tmp_path: Path, replacement: str, error: str
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(hyundai_style.read_text().replace('times = "engine_torque_reference_nm"', replacement))
    with pytest.raises(ConfigError, match=error):
        _frames(bad)


def test_a_chain_of_combinations_is_refused(hyundai_style: Path, tmp_path: Path) -> None:
    text = hyundai_style.read_text()
    old = 'engine_torque_reference_nm = { message = "EMS12", signal = "TQ_STND", unit = "Nm" }'
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, old[:-2] + ', plus = "motor_torque_nm" }'))
    with pytest.raises(ConfigError, match="itself combined"):
        _frames(bad)


def test_a_multiplexed_signal_for_a_sampled_quantity_is_refused(hyundai_style: Path, tmp_path: Path) -> None:
    """The loop aligns the engine speed by its frame's time: a frame without it is no sample."""
    text = hyundai_style.read_text()
    old = 'engine_speed_rad_s = { message = "ENG_1", signal = "EngSpeed", unit = "rpm" }'
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(
        text.replace(old, 'engine_speed_rad_s = { message = "EMS12", signal = "OTHER_THING", unit = "rpm" }')
    )
    with pytest.raises(ConfigError, match="sampled every frame"):
        _frames(bad)


def test_a_sum_of_two_signals(hyundai_style: Path, tmp_path: Path) -> None:
    """`plus`: the nominal torque as ENG_1's value plus another signal's (here the reference, as
    a stand-in for an offset a DBC sends apart), recomputed by either message's frame."""
    text = hyundai_style.read_text().replace(
        'engine_torque_nominal_nm = { message = "EMS11", signal = "TQI_ACOR", unit = "%", '
        'times = "engine_torque_reference_nm" }',
        'engine_torque_nominal_nm = { message = "ENG_1", signal = "EngTrqNetNom", unit = "Nm", '
        'plus = "engine_torque_reference_nm" }',
    )
    path = tmp_path / "sum.toml"
    path.write_text(text)
    codec, db = _frames(path)
    m = codec.measurement
    config = load_config(path)
    ems12 = db.get_message_by_name("EMS12")
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 3, "TQ_STND": 20.0}), 1.0)
    eng = db.get_message_by_name("ENG_1")
    values = {s.name: 0 for s in eng.signals} | {"EngTrqNetNom": 55.5, "EngSpeed": 1000.0}
    data = bytearray(eng.encode(values, strict=False))
    checksum = eng.get_signal_by_name(config.contract.checksum_signal)
    keep = keep_mask(8, BitField.of(checksum, 8))
    values["Checksum"] = get_profile(config.contract.profile).checksum(eng.frame_id, False, data, keep)
    assert codec.decode(eng.frame_id, eng.encode(values, strict=False), 1.01)
    assert m.engine_torque_nominal_nm == pytest.approx(75.5)
    assert codec.decode(ems12.frame_id, ems12.encode({"MUL_CODE": 3, "TQ_STND": 10.0}), 1.1)
    assert m.engine_torque_nominal_nm == pytest.approx(65.5)
