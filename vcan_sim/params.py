"""The plant's parameter set: a mid-size P2 hybrid, SI units.

Starts from the estimator's nominal driveline (`firmware_py.vehicle.VehicleParams`) and adds what the
plant needs beyond it (vehicle, losses, clutches, engine map, actuators). `docs/vehicle.md` gives the
source of every number or marks it as an assumption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_py.topology import CONVENTIONAL
from firmware_py.vehicle import VehicleParams
from vcan_sim.converter import ConverterParams

GRAVITY_M_S2 = 9.81
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
#: Mesh efficiency per gear of the reference gearbox (assumption; 5th is the direct gear).
_GEAR_EFFICIENCIES = (0.98, 0.98, 0.98, 0.98, 0.99, 0.98)


@dataclass(frozen=True, slots=True)
class EngineParams:
    """Engine: nominal map parts (eq. 4), start/stop, actuator lag.

    Attributes:
        displacement_l: swept volume, litres (documentation only).
        full_load_peak_nm: peak of the full-load indicated torque, N·m.
        full_load_peak_speed_rad_s: speed of that peak, rad/s.
        full_load_curvature_nm_s2: parabola coefficient a of
            T_ind_full(ω) = peak - a (ω - ω_peak)², N·m·s²/rad².
        friction_nm: constant part of friction f0, N·m.
        friction_linear_nm_s: linear part f1, N·m·s/rad.
        friction_quadratic_nm_s2: quadratic part f2, N·m·s²/rad².
        friction_fade_speed_rad_s: below this speed friction fades linearly to 0 (stopped engine), rad/s.
        demand_time_constant_s: first-order lag from demand command to effective demand
            (manifold filling), s.
        idle_speed_rad_s: idle speed target, rad/s.
        fuel_on_speed_rad_s: cranking speed above which fuel is injected, rad/s.
        isg_crank_torque_nm: ISG/starter torque at the crankshaft while cranking, N·m.
        max_speed_rad_s: rev limit (demand cut above), rad/s.
    """

    displacement_l: float = 1.999
    full_load_peak_nm: float = 218.0
    full_load_peak_speed_rad_s: float = 4500.0 / RPM_PER_RAD_S
    full_load_curvature_nm_s2: float = 4.0e-4
    friction_nm: float = 12.0
    friction_linear_nm_s: float = 0.02
    friction_quadratic_nm_s2: float = 3.0e-5
    friction_fade_speed_rad_s: float = 5.0
    demand_time_constant_s: float = 0.08
    idle_speed_rad_s: float = 800.0 / RPM_PER_RAD_S
    fuel_on_speed_rad_s: float = 600.0 / RPM_PER_RAD_S
    isg_crank_torque_nm: float = 45.0
    max_speed_rad_s: float = 6500.0 / RPM_PER_RAD_S


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Everything the plant integrates with, SI units.

    Attributes:
        nominal: the estimator's nominal driveline values (shared with the estimator's configuration).
        crank_inertia_kg_m2: crankshaft, flywheel primary side, J_e1, kg·m².
        disc_inertia_kg_m2: damper secondary side and clutch disc, J_c, kg·m²
            (J_e1 + J_c = the nominal J_e).
        damper_stiffness_nm_per_rad: torsional damper between crank and disc, k_d, N·m/rad.
        damper_damping_nm_s_per_rad: its damping c_d, N·m·s/rad.
        motor_inertia_kg_m2: rotor, clutch drum, gearbox input, J_m, kg·m².
        gearset_inertia_kg_m2: gear train referred to the gearbox output, J_g, kg·m².
        shaft_stiffness_nm_per_rad: output shaft k_o at the gearbox output, N·m/rad.
        shaft_damping_nm_s_per_rad: its damping c_o, N·m·s/rad.
        gear_ratios: i_t for gears 1..6.
        gear_efficiencies: load-dependent mesh efficiency per gear (1.0 = no mesh loss).
        gearbox_drag_nm: spin loss at the gearbox input, constant part, N·m.
        gearbox_drag_linear_nm_s: spin loss at the gearbox input, per rad/s of input speed, N·m·s/rad.
        final_drive_ratio: i_f.
        final_drive_efficiency: load-dependent efficiency of the final drive.
        wheel_radius_m: dynamic rolling radius, m.
        wheel_inertia_kg_m2: one wheel with tyre and brake disc, kg·m².
        wheel_count: wheels rolling with the vehicle.
        mass_kg: test mass of the vehicle with driver (payload added by the scenario), kg.
        drag_coefficient: Cd.
        frontal_area_m2: A, m².
        rolling_resistance: c_rr.
        air_density_kg_m3: ρ, kg/m³.
        engine_clutch_capacity_max_nm: engine-clutch torque capacity at full command, N·m.
        gearbox_clutch_capacity_max_nm: gearbox-clutch capacity at full command, N·m (gearbox input).
        static_friction_ratio: static over kinetic capacity of both clutches.
        clutch_time_constant_s: first-order lag of both clutch actuators, s.
        lock_capacity_min_nm: below this capacity a clutch cannot lock (and a locked one opens), N·m.
        motor_torque_max_nm: motor torque limit, N·m.
        motor_power_max_w: motor power limit, W.
        motor_time_constant_s: motor torque response, first-order lag, s.
        brake_torque_max_nm: service brakes, all wheels together, N·m.
        brake_speed_eps_rad_s: wheel speed below which brake torque fades linearly (standstill), rad/s.
        rolling_speed_eps_rad_s: wheel speed below which rolling resistance fades linearly, rad/s.
        loss_speed_eps_rad_s: speed below which gearbox and final-drive losses fade linearly, rad/s.
        engine: the engine's parameters.
        converter: the torque converter of a conventional powertrain (`vcan_sim.converter`):
            its fluid acts between the disc node (the pump) and the motor node (the turbine), in
            parallel with the engine clutch (the lock-up clutch). None: a P2 hybrid, no converter.
    """

    nominal: VehicleParams = field(default_factory=VehicleParams)
    crank_inertia_kg_m2: float = 0.12
    disc_inertia_kg_m2: float = 0.03
    damper_stiffness_nm_per_rad: float = 600.0
    damper_damping_nm_s_per_rad: float = 2.0
    motor_inertia_kg_m2: float = 0.05
    gearset_inertia_kg_m2: float = 0.02
    shaft_stiffness_nm_per_rad: float = 1500.0
    shaft_damping_nm_s_per_rad: float = 6.0
    gear_ratios: tuple[float, ...] = (4.21, 2.64, 1.80, 1.39, 1.00, 0.77)
    gear_efficiencies: tuple[float, ...] = _GEAR_EFFICIENCIES
    gearbox_drag_nm: float = 1.5
    gearbox_drag_linear_nm_s: float = 0.004
    final_drive_ratio: float = 3.20
    final_drive_efficiency: float = 0.98
    wheel_radius_m: float = 0.336
    wheel_inertia_kg_m2: float = 0.815
    wheel_count: int = 4
    mass_kg: float = 1900.0
    drag_coefficient: float = 0.30
    frontal_area_m2: float = 2.732
    rolling_resistance: float = 0.008
    air_density_kg_m3: float = 1.225
    engine_clutch_capacity_max_nm: float = 400.0
    gearbox_clutch_capacity_max_nm: float = 600.0
    static_friction_ratio: float = 1.1
    clutch_time_constant_s: float = 0.03
    lock_capacity_min_nm: float = 1.0
    motor_torque_max_nm: float = 205.0
    motor_power_max_w: float = 38000.0
    motor_time_constant_s: float = 0.005
    brake_torque_max_nm: float = 6000.0
    brake_speed_eps_rad_s: float = 0.05
    rolling_speed_eps_rad_s: float = 0.3
    loss_speed_eps_rad_s: float = 1.0
    engine: EngineParams = field(default_factory=EngineParams)
    converter: ConverterParams | None = None

    @classmethod
    def from_nominal(cls, nominal: VehicleParams, **overrides: object) -> PlantParams:
        """A parameter set whose shared values are taken from `nominal`; `overrides` replace others."""
        je_split = 0.2  # share of the nominal J_e on the damper's secondary side and disc (assumption)
        base: dict[str, object] = {
            "nominal": nominal,
            "crank_inertia_kg_m2": nominal.engine_inertia_kg_m2 * (1.0 - je_split),
            "disc_inertia_kg_m2": nominal.engine_inertia_kg_m2 * je_split,
            "motor_inertia_kg_m2": nominal.motor_inertia_kg_m2,
            "shaft_stiffness_nm_per_rad": nominal.output_shaft_stiffness_nm_per_rad,
            "shaft_damping_nm_s_per_rad": nominal.output_shaft_damping_nm_s_per_rad,
            "gear_ratios": nominal.gear_ratios,
            "final_drive_ratio": nominal.final_drive_ratio,
            "wheel_radius_m": nominal.wheel_radius_m,
        }
        if len(nominal.gear_ratios) != len(_GEAR_EFFICIENCIES):
            base["gear_efficiencies"] = (0.98,) * len(nominal.gear_ratios)
        if nominal.topology == CONVENTIONAL:
            # the crank turns J_e, the disc node is the converter's pump, the motor node its
            # turbine (with no motor torque), the engine clutch the lock-up clutch
            base["crank_inertia_kg_m2"] = nominal.engine_inertia_kg_m2
            base["disc_inertia_kg_m2"] = nominal.pump_inertia_kg_m2
            base["motor_inertia_kg_m2"] = nominal.turbine_inertia_kg_m2
            base["converter"] = ConverterParams()
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    def gear_ratio(self, gear: int) -> float:
        """i_t of `gear` (1-based); ValueError for neutral or an unknown gear."""
        if not 1 <= gear <= len(self.gear_ratios):
            raise ValueError(f"no gear {gear}")
        return self.gear_ratios[gear - 1]

    def wheel_node_inertia_kg_m2(self, payload_kg: float = 0.0) -> float:
        """Vehicle mass and all wheels referred to the wheel axis, J_v = m r² + n J_w, kg·m²."""
        r = self.wheel_radius_m
        return (self.mass_kg + payload_kg) * r * r + self.wheel_count * self.wheel_inertia_kg_m2

    def check(self) -> None:
        """ValueError when a value is outside its physical range."""
        positive = (
            "crank_inertia_kg_m2",
            "disc_inertia_kg_m2",
            "motor_inertia_kg_m2",
            "gearset_inertia_kg_m2",
            "damper_stiffness_nm_per_rad",
            "shaft_stiffness_nm_per_rad",
            "final_drive_ratio",
            "wheel_radius_m",
            "mass_kg",
            "clutch_time_constant_s",
            "motor_time_constant_s",
        )
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive")
        if len(self.gear_efficiencies) != len(self.gear_ratios):
            raise ValueError("gear_efficiencies needs one value per gear")
        for eta in (*self.gear_efficiencies, self.final_drive_efficiency):
            if not 0.5 <= eta <= 1.0:
                raise ValueError("efficiencies must lie in [0.5, 1]")
        if self.shaft_damping_nm_s_per_rad < 0.0 or self.damper_damping_nm_s_per_rad < 0.0:
            raise ValueError("damping must not be negative")


def default_params() -> PlantParams:
    """The reference vehicle: `PlantParams.from_nominal(VehicleParams())`."""
    return PlantParams.from_nominal(VehicleParams())
