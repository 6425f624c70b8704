"""The enable logic: every condition blocks with its own reason, timers, lock detection modes."""

from __future__ import annotations

import math

import pytest

from firmware_py.enable import EnableLogic
from firmware_py.laws.params import EstimatorParams
from firmware_py.measurement import CLUTCH_FAULT, CLUTCH_LOCKED, CLUTCH_OPEN, CLUTCH_SLIPPING, Measurement
from firmware_py.states import EstReason
from firmware_py.vehicle import VehicleParams

VEHICLE = VehicleParams()
DT = 0.01


def good_measurement() -> Measurement:
    """Third gear, 50 km/h, engine locked to the motor, nothing wrong."""
    m = Measurement()
    ww = 50.0 / 3.6 / VEHICLE.wheel_radius_m
    wm = ww * VEHICLE.final_drive_ratio * VEHICLE.gear_ratio(3)
    m.engine_speed_rad_s = wm
    m.motor_speed_rad_s = wm
    m.input_shaft_speed_rad_s = wm
    m.engine_torque_nominal_nm = 60.0
    m.motor_torque_nm = 10.0
    m.engine_running = 1
    m.gear = 3
    m.gearbox_clutch_engaged = 1
    m.shift_in_progress = 0
    m.engine_clutch_state = CLUTCH_LOCKED
    for name in ("fl", "fr", "rl", "rr"):
        setattr(m, f"wheel_speed_{name}_rad_s", ww)
    return m


def settled(params: EstimatorParams | None = None) -> tuple[EnableLogic, Measurement]:
    logic = EnableLogic(VEHICLE, params or EstimatorParams())
    m = good_measurement()
    for _ in range(200):
        logic.update(m, DT, True, True)
    assert logic.reason is EstReason.NONE and logic.allowed
    return logic, m


def test_all_conditions_met_allows_adaptation() -> None:
    logic, m = settled()
    assert logic.update(m, DT, True, True) is EstReason.NONE


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda m: setattr(m, "engine_running", 0), EstReason.ENGINE_OFF),
        (lambda m: setattr(m, "engine_speed_rad_s", 10.0), EstReason.ENGINE_OFF),
        (lambda m: setattr(m, "gear", 0), EstReason.NO_GEAR),
        (lambda m: setattr(m, "gear", 7), EstReason.NO_GEAR),
        (lambda m: setattr(m, "gearbox_clutch_engaged", 0), EstReason.GBX_CLUTCH_OPEN),
        (lambda m: setattr(m, "shift_in_progress", 1), EstReason.SHIFT),
        (lambda m: setattr(m, "engine_clutch_state", CLUTCH_OPEN), EstReason.CLUTCH_NOT_LOCKED),
        (lambda m: setattr(m, "engine_clutch_state", CLUTCH_SLIPPING), EstReason.CLUTCH_NOT_LOCKED),
        (lambda m: setattr(m, "engine_clutch_state", CLUTCH_FAULT), EstReason.CLUTCH_NOT_LOCKED),
        (lambda m: setattr(m, "wheel_speed_fl_rad_s", m.wheel_speed_fl_rad_s + 5.0), EstReason.IMPLAUSIBLE),
        (lambda m: setattr(m, "motor_speed_rad_s", math.nan), EstReason.IMPLAUSIBLE),
        (lambda m: setattr(m, "engine_torque_nominal_nm", math.inf), EstReason.IMPLAUSIBLE),
        (lambda m: setattr(m, "engine_speed_rad_s", -1.0), EstReason.IMPLAUSIBLE),
    ],
)
def test_each_condition_blocks_with_its_reason(change: object, reason: EstReason) -> None:
    logic, m = settled()
    change(m)  # type: ignore[operator]
    assert logic.update(m, DT, True, True) is reason
    assert not logic.allowed


def test_stale_and_invalid_inputs() -> None:
    logic, m = settled()
    assert logic.update(m, DT, True, False) is EstReason.INPUT_STALE
    logic, m = settled()
    assert logic.update(m, DT, False, True) is EstReason.INPUT_INVALID
    # stale wins over invalid
    assert logic.update(m, DT, False, False) is EstReason.INPUT_STALE


def test_invalid_inputs_reset_the_timers() -> None:
    logic, m = settled()
    logic.update(m, DT, False, True)
    assert logic.lock_time_s == 0.0
    # after recovery, the settling timers must run again
    assert logic.update(m, DT, True, True) in (EstReason.SHIFT, EstReason.CLUTCH_SETTLING)


def test_priority_engine_off_before_clutch() -> None:
    logic, m = settled()
    m.engine_running = 0
    m.engine_clutch_state = CLUTCH_OPEN
    m.gearbox_clutch_engaged = 0
    assert logic.update(m, DT, True, True) is EstReason.ENGINE_OFF


def test_lock_must_be_held_for_the_minimum_time() -> None:
    params = EstimatorParams(min_lock_time_s=0.3)
    logic, m = settled(params)
    m.engine_clutch_state = CLUTCH_SLIPPING
    assert logic.update(m, DT, True, True) is EstReason.CLUTCH_NOT_LOCKED
    m.engine_clutch_state = CLUTCH_LOCKED
    reasons = [logic.update(m, DT, True, True) for _ in range(40)]
    settling = reasons.count(EstReason.CLUTCH_SETTLING)
    assert 28 <= settling <= 31
    assert reasons[:settling] == [EstReason.CLUTCH_SETTLING] * settling
    assert reasons[-1] is EstReason.NONE


def test_shift_settling_time() -> None:
    params = EstimatorParams(shift_settle_time_s=0.2)
    logic, m = settled(params)
    m.shift_in_progress = 1
    assert logic.update(m, DT, True, True) is EstReason.SHIFT
    m.shift_in_progress = 0
    m.gear = 4
    ww = m.wheel_speed_fl_rad_s
    m.motor_speed_rad_s = m.engine_speed_rad_s = m.input_shaft_speed_rad_s = ww * 3.2 * 1.39
    reasons = [logic.update(m, DT, True, True) for _ in range(30)]
    assert reasons[0] is EstReason.SHIFT
    assert reasons.count(EstReason.SHIFT) in (19, 20, 21)
    assert reasons[-1] is EstReason.NONE


def test_gear_change_without_shift_flag_also_settles() -> None:
    logic, m = settled()
    m.gear = 4
    ww = m.wheel_speed_fl_rad_s
    m.motor_speed_rad_s = m.engine_speed_rad_s = m.input_shaft_speed_rad_s = ww * 3.2 * 1.39
    assert logic.update(m, DT, True, True) is EstReason.SHIFT


def _desync(m: Measurement) -> None:
    m.engine_speed_rad_s = m.motor_speed_rad_s + 30.0


@pytest.mark.parametrize(
    ("mode", "state_locked", "synced", "locked"),
    [
        ("both", True, True, True),
        ("both", True, False, False),
        ("both", False, True, False),
        ("state", True, False, True),
        ("state", False, True, False),
        ("sync", False, True, True),
        ("sync", True, False, False),
        ("either", False, True, True),
        ("either", True, False, True),
        ("either", False, False, False),
    ],
)
def test_lock_detection_modes(mode: str, state_locked: bool, synced: bool, locked: bool) -> None:
    params = EstimatorParams(lock_detection=mode, min_lock_time_s=0.1)
    logic = EnableLogic(VEHICLE, params)
    m = good_measurement()
    m.engine_clutch_state = CLUTCH_LOCKED if state_locked else CLUTCH_SLIPPING
    if not synced:
        _desync(m)
    for _ in range(100):
        reason = logic.update(m, DT, True, True)
    assert (reason is EstReason.NONE) is locked
    if not locked:
        assert reason is EstReason.CLUTCH_NOT_LOCKED


def test_sync_filter_ignores_a_short_speed_spike() -> None:
    params = EstimatorParams(lock_detection="sync", sync_tolerance_rad_s=3.0, sync_filter_time_s=0.1)
    logic, m = settled(params)
    m.engine_speed_rad_s = m.motor_speed_rad_s + 8.0  # one sample of torsional-damper swing
    assert logic.update(m, DT, True, True) is EstReason.NONE
    m.engine_speed_rad_s = m.motor_speed_rad_s
    assert logic.update(m, DT, True, True) is EstReason.NONE


def test_sync_loss_is_detected() -> None:
    params = EstimatorParams(lock_detection="sync")
    logic, m = settled(params)
    _desync(m)
    reasons = [logic.update(m, DT, True, True) for _ in range(20)]
    assert reasons[-1] is EstReason.CLUTCH_NOT_LOCKED
    assert not logic.synchronised


def test_driven_wheels_come_from_the_vehicle() -> None:
    vehicle = VehicleParams(driven_wheels=("rl", "rr"))
    logic = EnableLogic(vehicle, EstimatorParams())
    m = good_measurement()
    m.wheel_speed_fl_rad_s += 20.0  # a front (non-driven) wheel spinning does not matter
    for _ in range(100):
        reason = logic.update(m, DT, True, True)
    assert reason is EstReason.NONE
    m.wheel_speed_rl_rad_s += 20.0
    assert logic.update(m, DT, True, True) is EstReason.IMPLAUSIBLE
