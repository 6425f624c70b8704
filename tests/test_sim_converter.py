"""The torque converter of a conventional powertrain: its fluid torques, and the plant with it."""

from __future__ import annotations

import pytest

from firmware_py.topology import CONVENTIONAL
from firmware_py.vehicle import VehicleParams
from vcan_sim.converter import ConverterParams, fluid_torques
from vcan_sim.params import PlantParams
from vcan_sim.plant import Plant

C = ConverterParams()


def test_stall_absorbs_the_capacity_and_multiplies_the_torque() -> None:
    tp, tt = fluid_torques(C, 200.0, 0.0)
    assert tp == pytest.approx((200.0 / C.k_factor) ** 2)
    assert tt == pytest.approx(C.stall_torque_ratio * tp)


def test_the_torque_ratio_falls_to_one_at_the_coupling_point_and_the_torque_to_zero_at_equal_speeds() -> None:
    wp = 250.0
    below = fluid_torques(C, wp, wp * (C.coupling_speed_ratio - 1e-9))
    at = fluid_torques(C, wp, wp * C.coupling_speed_ratio)
    assert below[1] / below[0] == pytest.approx(1.0, abs=1e-6) and at[1] == at[0]
    assert at[0] == pytest.approx((wp / C.k_factor) ** 2)  # full capacity up to the coupling point
    nearly = fluid_torques(C, wp, wp * 0.999)
    assert 0.0 < nearly[0] < 0.01 * at[0]
    assert fluid_torques(C, wp, wp) == (0.0, 0.0)


def test_the_turbine_drives_the_pump_when_faster() -> None:
    tp, tt = fluid_torques(C, 150.0, 200.0)
    assert tp == tt < 0.0
    assert tp == pytest.approx(
        -((200.0 / C.k_factor) ** 2) * min(1.0, (1 - 0.75) / (1 - C.coupling_speed_ratio))
    )


def test_the_converter_never_makes_power() -> None:
    for k in range(101):
        wt = 3.0 * k
        tp, tt = fluid_torques(C, 300.0, wt)
        assert tt * wt <= tp * 300.0 + 1e-9, wt
    for k in range(1, 101):  # backwards: the pump gets at most what the turbine gives
        wp = 3.0 * k
        tp, tt = fluid_torques(C, wp, 300.5)
        assert -tp * wp <= -tt * 300.5 + 1e-9


@pytest.mark.parametrize(
    ("field", "value"), [("k_factor", 0.0), ("stall_torque_ratio", 0.5), ("coupling_speed_ratio", 1.0)]
)
def test_nonsense_converters_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        ConverterParams(**{field: value})


def _conventional_plant() -> Plant:
    nominal = VehicleParams(topology=CONVENTIONAL, pump_inertia_kg_m2=0.08, turbine_inertia_kg_m2=0.04)
    params = PlantParams.from_nominal(nominal)
    assert (
        params.converter is not None
        and params.disc_inertia_kg_m2 == 0.08
        and params.motor_inertia_kg_m2 == 0.04
    )
    plant = Plant(params)
    plant.set_steady_cruise(0.0, 1)
    plant.gearbox_clutch_capacity_cmd_nm = plant.gearbox_clutch_capacity_nm = (
        params.gearbox_clutch_capacity_max_nm
    )
    plant.gearbox_clutch_locked = True
    plant.engine_clutch_locked = False
    plant.engine_clutch_capacity_cmd_nm = plant.engine_clutch_capacity_nm = 0.0
    plant.fuel_on = True
    plant.engine_speed_rad_s = plant.disc_speed_rad_s = 85.0  # idle
    return plant


def test_the_converter_drives_off_and_the_lockup_clutch_then_takes_over() -> None:
    plant = _conventional_plant()
    plant.demand_cmd = 0.35
    plant.integrate(3000)  # 3 s through the fluid alone
    assert plant.vehicle_speed_m_s() > 2.0
    assert plant.disc_speed_rad_s > plant.motor_speed_rad_s > 0.0  # the converter slips
    assert not plant.engine_clutch_locked
    plant.engine_clutch_capacity_cmd_nm = 400.0  # close the lock-up clutch
    plant.integrate(3000)
    assert plant.engine_clutch_locked and plant.disc_speed_rad_s == plant.motor_speed_rad_s
    assert fluid_torques(plant.params.converter or C, plant.disc_speed_rad_s, plant.motor_speed_rad_s) == (
        0.0,
        0.0,
    )
