"""The bench's ideal sensor tier (Measurement filled from the plant) and the per-sample truth."""

from __future__ import annotations

import math

import pytest

from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN, QUANTITY_UNITS, Measurement
from firmware_py.vehicle import VehicleParams
from vcan_sim import CProfile, ScenarioConfig, Truth, build_simulation, fill_measurement, fill_truth
from vcan_sim.ideal import TRUTH_COLUMNS, truth_row
from vcan_sim.params import default_params


def _poisoned() -> Measurement:
    m = Measurement()
    for name in (*QUANTITY_UNITS, "t_s"):
        setattr(m, name, -12345 if isinstance(getattr(m, name), int) else math.nan)
    return m


def test_fill_measurement_writes_every_quantity_from_the_plant() -> None:
    sim = build_simulation(ScenarioConfig("paper", c_true=CProfile(0.8, 0.8, 60.0)))
    sim.advance_to(9.0)  # inside the first locked period
    m = _poisoned()
    fill_measurement(sim, m)
    for name in (*QUANTITY_UNITS, "t_s"):
        v = getattr(m, name)
        assert v != -12345 and not (isinstance(v, float) and math.isnan(v)), name
    p = sim.plant
    assert m.t_s == 9.0
    assert m.engine_speed_rad_s == p.engine_speed_rad_s
    assert m.motor_speed_rad_s == m.input_shaft_speed_rad_s == p.motor_speed_rad_s
    assert m.wheel_speed_fl_rad_s == m.wheel_speed_rr_rad_s == p.wheel_speed_rad_s
    assert m.motor_torque_nm == p.motor_torque_nm
    assert m.engine_clutch_state == CLUTCH_LOCKED
    assert (m.gear, m.shift_in_progress, m.gearbox_clutch_engaged, m.engine_running) == (3, 0, 1, 1)
    net = m.engine_torque_indicated_nm + m.isg_torque_nm - m.engine_torque_friction_nm
    assert m.engine_torque_nominal_nm == pytest.approx(net, abs=1e-12)
    assert m.engine_torque_nominal_nm > 20.0


def test_fill_measurement_engine_off() -> None:
    sim = build_simulation(ScenarioConfig("ev-only"))
    sim.advance_to(1.0)
    m = Measurement()
    fill_measurement(sim, m)
    assert m.engine_running == 0 and m.engine_clutch_state == CLUTCH_OPEN
    assert m.engine_speed_rad_s == 0.0 and m.engine_torque_nominal_nm == 0.0


def test_truth_holds_what_the_estimator_looks_for() -> None:
    sim = build_simulation(ScenarioConfig("paper", c_true=CProfile(0.77, 0.77, 60.0)))
    truth = Truth()
    locked_net = []
    for _ in range(1000):
        sim.advance(10)
        fill_truth(sim, truth)
        assert truth.t_s == sim.t_s
        assert truth.c_true == 0.77
        assert truth.engine_torque_net_nm == pytest.approx(0.77 * truth.engine_torque_nominal_nm, abs=1e-12)
        assert truth.shaft_torque_nm == sim.plant.shaft_torque_nm()
        if truth.engine_clutch_state == CLUTCH_LOCKED:
            locked_net.append(truth.engine_torque_net_nm)
    assert len(locked_net) > 300
    assert truth.engine_clutch_state == CLUTCH_LOCKED
    # locked, the clutch carries the engine's true torque less what accelerates the engine side
    assert truth.engine_clutch_torque_nm == pytest.approx(truth.engine_torque_net_nm, abs=3.0)


def test_truth_row_matches_the_columns() -> None:
    sim = build_simulation(ScenarioConfig("paper"))
    sim.advance_to(5.0)
    row = truth_row(sim).rstrip("\n").split(",")
    assert len(row) == len(TRUTH_COLUMNS)
    values = dict(zip(TRUTH_COLUMNS, row, strict=True))
    assert float(values["t_s"]) == 5.0
    assert float(values["shaft_torque_nm"]) == pytest.approx(sim.plant.shaft_torque_nm(), abs=1e-6)
    assert int(values["gear_1"]) == 3
    assert all(c.endswith(("_s", "_rad_s", "_m_s", "_nm", "_rad", "_1")) for c in TRUTH_COLUMNS)


def test_plant_parameters_start_from_the_estimators_nominal_values() -> None:
    nominal = VehicleParams()
    p = default_params()
    assert p.crank_inertia_kg_m2 + p.disc_inertia_kg_m2 == pytest.approx(nominal.engine_inertia_kg_m2)
    assert p.motor_inertia_kg_m2 == nominal.motor_inertia_kg_m2
    assert p.shaft_stiffness_nm_per_rad == nominal.output_shaft_stiffness_nm_per_rad
    assert p.shaft_damping_nm_s_per_rad == nominal.output_shaft_damping_nm_s_per_rad
    assert p.gear_ratios == nominal.gear_ratios
    assert p.final_drive_ratio == nominal.final_drive_ratio
    assert p.wheel_radius_m == nominal.wheel_radius_m
