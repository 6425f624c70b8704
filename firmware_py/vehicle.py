"""Nominal driveline parameters the estimator uses (the `[vehicle]` configuration table).

Values default to the project's reference mid-size P2 hybrid; `docs/vehicle.md`
gives the source of each number or marks it as an assumption. The plant simulator
(`vcan_sim`) starts from the same nominal values.
"""

from __future__ import annotations

from dataclasses import dataclass

from .topology import CONVENTIONAL, P2_HYBRID, TOPOLOGIES

#: What a road vehicle's driveline can have, SI units: wide enough for a small car's and a heavy
#: truck's, narrow enough that a wrong unit (mm for m, rpm for rad/s) or an inf/1e308 is refused
#: instead of silently freezing the estimator. docs/vehicle.md has the reference values.
PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    "engine_inertia_kg_m2": (0.02, 10.0),
    "motor_inertia_kg_m2": (0.005, 5.0),
    "output_shaft_stiffness_nm_per_rad": (50.0, 1e6),
    "output_shaft_damping_nm_s_per_rad": (0.0, 1e4),
    "gear_ratios": (0.2, 20.0),
    "final_drive_ratio": (1.0, 15.0),
    "wheel_radius_m": (0.15, 1.0),
}
#: The torque converter's pump and turbine inertias (`conventional` only; 0 for a P2 hybrid), kg·m².
CONVERTER_INERTIA_RANGE = (0.005, 5.0)


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Driveline parameters, SI units.

    Attributes:
        engine_inertia_kg_m2: J_e, crankshaft and flywheel, kg·m².
        motor_inertia_kg_m2: J_m, motor rotor, clutch drum and gearbox input, kg·m².
        output_shaft_stiffness_nm_per_rad: k_o, torsional stiffness of the output
            shaft (gearbox output side of the final drive), N·m/rad.
        output_shaft_damping_nm_s_per_rad: c_o, its damping, N·m·s/rad.
        gear_ratios: i_t for gears 1..n (index 0 is first gear), dimensionless.
        final_drive_ratio: i_f, dimensionless.
        wheel_radius_m: dynamic rolling radius, m (converts km/h wheel speeds).
        driven_wheels: which wheel speeds belong to the driven axle ("fl", "fr",
            "rl", "rr"); their mean is the wheel speed ω_w of the model.
        topology: the powertrain, one of `firmware_py.topology.TOPOLOGIES`: "p2_hybrid" (the
            motor on the gearbox input behind an engine clutch) or "conventional" (an automatic
            gearbox behind a torque converter with a lock-up clutch; no motor).
        pump_inertia_kg_m2: the converter's pump (impeller, cover and its fluid), which turns with
            the crank, kg·m² (conventional only; 0 for a P2 hybrid).
        turbine_inertia_kg_m2: the turbine, lock-up clutch hub and gearbox input, which turn at the
            turbine speed ω_t, kg·m² (conventional only, in place of J_m; 0 for a P2 hybrid).
    """

    engine_inertia_kg_m2: float = 0.15
    motor_inertia_kg_m2: float = 0.05
    output_shaft_stiffness_nm_per_rad: float = 1500.0
    output_shaft_damping_nm_s_per_rad: float = 6.0
    gear_ratios: tuple[float, ...] = (4.21, 2.64, 1.80, 1.39, 1.00, 0.77)
    final_drive_ratio: float = 3.20
    wheel_radius_m: float = 0.336
    driven_wheels: tuple[str, ...] = ("fl", "fr")
    topology: str = P2_HYBRID
    pump_inertia_kg_m2: float = 0.0
    turbine_inertia_kg_m2: float = 0.0

    @property
    def engine_side_inertia_kg_m2(self) -> float:
        """Everything that turns at the engine speed ω_e: J_e, plus the pump of a converter, kg·m²."""
        return self.engine_inertia_kg_m2 + self.pump_inertia_kg_m2

    @property
    def input_side_inertia_kg_m2(self) -> float:
        """Everything that turns at the gearbox input speed ω_t: the motor J_m of a P2 hybrid, the
        turbine of a conventional powertrain, kg·m²."""
        return self.turbine_inertia_kg_m2 if self.topology == CONVENTIONAL else self.motor_inertia_kg_m2

    def __post_init__(self) -> None:
        if self.topology not in TOPOLOGIES:
            raise ValueError(f"topology: must be one of {', '.join(TOPOLOGIES)}, got {self.topology!r}")
        lo, hi = CONVERTER_INERTIA_RANGE
        for name in ("pump_inertia_kg_m2", "turbine_inertia_kg_m2"):
            value = getattr(self, name)
            if self.topology == CONVENTIONAL and not lo <= value <= hi:
                raise ValueError(
                    f"{name}: must lie in [{lo:g}, {hi:g}] for a conventional powertrain, got {value!r}"
                )
            if self.topology != CONVENTIONAL and value != 0.0:
                raise ValueError(f"{name}: only a conventional powertrain has a torque converter (must be 0)")
        for name, (lo, hi) in PLAUSIBLE_RANGES.items():
            if name == "gear_ratios":
                continue
            value = getattr(self, name)
            if not lo <= value <= hi:  # NaN fails too
                raise ValueError(f"{name}: must lie in [{lo:g}, {hi:g}] (a road vehicle's), got {value!r}")
        lo, hi = PLAUSIBLE_RANGES["gear_ratios"]
        if not self.gear_ratios or not all(lo <= r <= hi for r in self.gear_ratios):
            raise ValueError(f"gear_ratios: must be a non-empty array of ratios in [{lo:g}, {hi:g}]")
        if not self.driven_wheels or not set(self.driven_wheels) <= {"fl", "fr", "rl", "rr"}:
            raise ValueError('driven_wheels: must be a non-empty subset of "fl", "fr", "rl", "rr"')

    def gear_ratio(self, gear: int) -> float:
        """i_t of `gear` (1-based); 0.0 for neutral or an unknown gear."""
        if 1 <= gear <= len(self.gear_ratios):
            return self.gear_ratios[gear - 1]
        return 0.0
