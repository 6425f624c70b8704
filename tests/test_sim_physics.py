"""Physics sanity of the plant: road load, clutch torque balance, shaft twist, damping, step size."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from firmware_py.measurement import CLUTCH_LOCKED as LOCKED
from firmware_py.measurement import CLUTCH_SLIPPING as SLIPPING
from vcan_sim.params import GRAVITY_M_S2, PlantParams, default_params
from vcan_sim.plant import Plant
from vcan_sim.profiles import GradeProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation


def _lossless() -> PlantParams:
    p = default_params()
    return replace(
        p,
        gearbox_drag_nm=0.0,
        gearbox_drag_linear_nm_s=0.0,
        gear_efficiencies=(1.0,) * len(p.gear_ratios),
        final_drive_efficiency=1.0,
    )


@pytest.mark.parametrize("grade_percent", [0.0, 3.0])
def test_coast_down_follows_the_road_load_equation(grade_percent: float) -> None:
    """Neutral, no losses: m_eff dv/dt = -(m g (c_rr cos α + sin α) + ½ ρ Cd A v²), solved in closed form."""
    p = _lossless()
    plant = Plant(p)
    alpha = math.atan(grade_percent / 100.0)
    plant.set_grade(alpha)
    v0 = 100.0 / 3.6
    plant.set_steady_cruise(v0, 5)
    plant.gearbox_clutch_locked = False
    plant.gearbox_clutch_capacity_nm = plant.gearbox_clutch_capacity_cmd_nm = 0.0
    plant.motor_torque_nm = plant.motor_torque_cmd_nm = 0.0
    plant.shaft_twist_rad = 0.0
    t_end = 30.0
    plant.integrate(round(t_end / plant.dt_s))
    r = p.wheel_radius_m
    m_eff = (p.wheel_node_inertia_kg_m2() + p.gearset_inertia_kg_m2 * p.final_drive_ratio**2) / r**2
    a = p.mass_kg * GRAVITY_M_S2 * (p.rolling_resistance * math.cos(alpha) + math.sin(alpha))
    b = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2
    k = math.sqrt(a / b)
    v_exact = k * math.tan(math.atan(v0 / k) - math.sqrt(a * b) * t_end / m_eff)
    v = plant.vehicle_speed_m_s()
    assert v < v0 - 5.0  # the test is sensitive: the vehicle lost a lot of speed
    assert v == pytest.approx(v_exact, abs=0.001)


def _running_engine(plant: Plant, speed_rad_s: float, demand: float) -> None:
    plant.engine_speed_rad_s = plant.disc_speed_rad_s = speed_rad_s
    plant.fuel_on = True
    plant.demand = plant.demand_cmd = demand


def test_slipping_clutch_transmits_its_capacity_and_conserves_momentum() -> None:
    """Engine slower than the motor, capacity 30 N·m: the clutch carries exactly -30 N·m (kinetic) and
    the engine side gains momentum at T_e,true + 30 N·m."""
    p = default_params()
    plant = Plant(p)
    plant.set_steady_cruise(50.0 / 3.6, 3)
    _running_engine(plant, 100.0, 0.1)
    plant.c_true = 0.9
    cap = 30.0
    plant.engine_clutch_capacity_nm = plant.engine_clutch_capacity_cmd_nm = cap
    plant.integrate(100)
    jc, je = p.disc_inertia_kg_m2, p.crank_inertia_kg_m2
    h0 = je * plant.engine_speed_rad_s + jc * plant.disc_speed_rad_s
    impulse = 0.0
    for _ in range(200):
        impulse += (plant.engine_torque_net_true_nm() + cap) * plant.dt_s
        plant.integrate(1)
        assert plant.engine_clutch_state() == SLIPPING
        assert plant.engine_clutch_torque_nm == -cap
    h1 = je * plant.engine_speed_rad_s + jc * plant.disc_speed_rad_s
    assert h1 - h0 == pytest.approx(impulse, rel=1e-3)
    assert plant.engine_speed_rad_s < plant.motor_speed_rad_s


def test_engine_locks_when_speeds_meet_and_the_lock_is_a_transient() -> None:
    """The slipping clutch drags the engine up to motor speed, locks, and the lock excites the shuffle."""
    plant = Plant(default_params())
    plant.set_steady_cruise(50.0 / 3.6, 3)
    _running_engine(plant, 150.0, 0.12)
    plant.engine_clutch_capacity_nm = plant.engine_clutch_capacity_cmd_nm = 30.0
    shaft = []
    for _ in range(1500):
        plant.integrate(1)
        shaft.append(plant.shaft_torque_nm())
        if plant.engine_clutch_locked:
            break
    assert plant.engine_clutch_state() == LOCKED
    assert plant.engine_speed_rad_s == pytest.approx(plant.motor_speed_rad_s, abs=2.0)  # damper twist only
    assert plant.disc_speed_rad_s == plant.motor_speed_rad_s
    before = shaft[-1]
    after = []
    for _ in range(300):
        plant.integrate(1)
        after.append(plant.shaft_torque_nm())
    assert max(after) - min(after) > 10.0  # a real transient on the output shaft
    assert abs(plant.engine_clutch_torque_nm) <= plant.params.static_friction_ratio * 30.0
    assert before != after[0]


def test_locked_clutch_torque_balance() -> None:
    """Locked: the clutch carries T_e - J_e α, and T_e + T_m - (T_o + T_loss)/i_t = J_total α."""
    p = default_params()
    plant = Plant(p)
    plant.set_steady_cruise(50.0 / 3.6, 3)
    w = plant.motor_speed_rad_s
    _running_engine(plant, w, 0.3)
    plant.engine_clutch_locked = True
    plant.engine_clutch_capacity_nm = plant.engine_clutch_capacity_cmd_nm = 400.0
    plant.motor_torque_cmd_nm = -10.0
    plant.integrate(3000)  # let the shuffle die out
    assert plant.engine_clutch_locked
    it = plant.gear_ratio
    dt = plant.dt_s
    n = 50
    w0 = plant.motor_speed_rad_s
    te = plant.engine_torque_net_true_nm()
    plant.integrate(n)
    alpha = (plant.motor_speed_rad_s - w0) / (n * dt)
    j_engine = p.crank_inertia_kg_m2 + p.disc_inertia_kg_m2
    j_total = j_engine + p.motor_inertia_kg_m2 + p.gearset_inertia_kg_m2 / it**2
    assert te > 40.0 and alpha > 1.0
    assert plant.engine_clutch_torque_nm == pytest.approx(te - j_engine * alpha, abs=0.02)
    lhs = te + plant.motor_torque_nm - (plant.shaft_torque_nm() + plant.gearbox_loss_nm) / it
    assert lhs == pytest.approx(j_total * alpha, abs=0.02)


def test_locked_clutch_breaks_away_above_static_capacity() -> None:
    plant = Plant(default_params())
    plant.set_steady_cruise(50.0 / 3.6, 3)
    _running_engine(plant, plant.motor_speed_rad_s, 0.5)
    plant.engine_clutch_locked = True
    plant.engine_clutch_capacity_nm = plant.engine_clutch_capacity_cmd_nm = 20.0  # engine makes ~90 N·m
    plant.integrate(50)
    assert plant.engine_clutch_state() == SLIPPING
    assert plant.engine_speed_rad_s > plant.motor_speed_rad_s


@pytest.mark.parametrize(("grade_percent", "payload_kg"), [(0.0, 0.0), (2.0, 300.0)])
def test_steady_shaft_twist_is_torque_over_stiffness(grade_percent: float, payload_kg: float) -> None:
    """At steady cruise θ_o = T_o / k_o, and T_o is the road load through the final drive."""
    config = ScenarioConfig("ev-only", duration_s=30.0, grade=_grade(grade_percent), payload_kg=payload_kg)
    sim = build_simulation(config)
    sim.advance(30_000)
    plant = sim.plant
    p = plant.params
    t_o = plant.shaft_torque_nm()
    assert plant.shaft_twist_rad == pytest.approx(t_o / p.shaft_stiffness_nm_per_rad, rel=1e-3)
    v = plant.vehicle_speed_m_s()
    assert v == pytest.approx(50.0 / 3.6, abs=0.05)
    expected = p.wheel_radius_m * plant.road_load_n(v) / (p.final_drive_ratio * p.final_drive_efficiency)
    assert t_o == pytest.approx(expected, rel=0.01)
    # the motor also covers the gearbox losses: mesh (1 - η)|T_o| and spin drag at the input speed
    it = plant.gear_ratio
    drag_in = p.gearbox_drag_nm + p.gearbox_drag_linear_nm_s * plant.motor_speed_rad_s
    loss_out = (1.0 - p.gear_efficiencies[2]) * t_o + it * drag_in
    assert plant.motor_torque_nm == pytest.approx((t_o + loss_out) / it, rel=0.003)
    assert loss_out > 0.05 * t_o


def _grade(percent: float) -> GradeProfile:
    return GradeProfile(((0.0, percent),))


def _shuffle(c_o: float) -> tuple[float, float]:
    """(frequency Hz, damping ratio) of the shaft oscillation after a 30 N·m motor step, engine off."""
    p = replace(default_params(), shaft_damping_nm_s_per_rad=c_o)
    plant = Plant(p)
    plant.set_steady_cruise(50.0 / 3.6, 3)
    plant.integrate(500)
    plant.motor_torque_cmd_nm += 30.0
    x = []
    for _ in range(3000):
        plant.integrate(1)
        x.append(plant.shaft_torque_nm())
    mean = sum(x[-500:]) / 500.0
    y = [v - mean for v in x]
    peaks = [i for i in range(1, len(y) - 1) if y[i] > y[i - 1] and y[i] >= y[i + 1] and y[i] > 0.0][:5]
    period_s = (peaks[4] - peaks[0]) / 4.0 * plant.dt_s
    dec = math.log(y[peaks[0]] / y[peaks[2]]) / 2.0
    return 1.0 / period_s, dec / math.sqrt(4.0 * math.pi**2 + dec**2)


def test_shaft_damping_is_present_and_as_specified() -> None:
    """The shuffle decays at the damping ratio k_o, c_o and the two reflected inertias give; without
    c_o it barely decays at all."""
    p = default_params()
    it, i_f = p.gear_ratio(3), p.final_drive_ratio
    j1 = (p.motor_inertia_kg_m2 + p.gearset_inertia_kg_m2 / it**2) * it**2
    j2 = p.wheel_node_inertia_kg_m2() / i_f**2
    k, c = p.shaft_stiffness_nm_per_rad, p.shaft_damping_nm_s_per_rad
    j_eff = 1.0 / (1.0 / j1 + 1.0 / j2)
    zeta = c / (2.0 * math.sqrt(k * j_eff))
    f_d = math.sqrt(k / j_eff) * math.sqrt(1.0 - zeta**2) / (2.0 * math.pi)
    f, z = _shuffle(c)
    assert z == pytest.approx(zeta, rel=0.05)
    assert f == pytest.approx(f_d, rel=0.02)
    _, z0 = _shuffle(0.0)
    assert z0 < 0.05 * zeta


def test_one_millisecond_step_is_converged() -> None:
    """The paper scenario at 1 ms and at 0.25 ms ends in the same state (within 0.5 %)."""
    out = []
    for dt in (0.001, 0.00025):
        sim = build_simulation(ScenarioConfig("paper", duration_s=8.0), dt_s=dt)
        sim.advance_to(8.0)
        out.append((sim.plant.vehicle_speed_m_s(), sim.plant.motor_speed_rad_s, sim.plant.shaft_torque_nm()))
    (v1, w1, t1), (v2, w2, t2) = out
    assert v1 == pytest.approx(v2, rel=1e-3)
    assert w1 == pytest.approx(w2, rel=1e-3)
    assert t1 == pytest.approx(t2, rel=0.005, abs=0.3)


def test_engine_delivers_c_times_the_map() -> None:
    plant = Plant(default_params())
    plant.set_steady_cruise(50.0 / 3.6, 3)
    _running_engine(plant, 200.0, 0.3)
    plant.c_true = 0.77
    plant.integrate(10)
    assert plant.engine_torque_net_true_nm() == pytest.approx(
        0.77 * plant.engine_torque_nominal_nm(), rel=1e-12
    )
    nominal = plant.engine_torque_nominal_nm()
    parts = plant.engine_torque_indicated_nm() + plant.isg_torque_nm - plant.engine_torque_friction_nm()
    assert nominal == parts
