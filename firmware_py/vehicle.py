"""Nominal driveline parameters the estimator uses (the `[vehicle]` configuration table).

Values default to the project's reference mid-size P2 hybrid; `docs/vehicle.md`
gives the source of each number or marks it as an assumption. The plant simulator
(`vcan_sim`) starts from the same nominal values.
"""

from __future__ import annotations

from dataclasses import dataclass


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
    """

    engine_inertia_kg_m2: float = 0.15
    motor_inertia_kg_m2: float = 0.05
    output_shaft_stiffness_nm_per_rad: float = 1500.0
    output_shaft_damping_nm_s_per_rad: float = 6.0
    gear_ratios: tuple[float, ...] = (4.21, 2.64, 1.80, 1.39, 1.00, 0.77)
    final_drive_ratio: float = 3.20
    wheel_radius_m: float = 0.336
    driven_wheels: tuple[str, ...] = ("fl", "fr")

    def __post_init__(self) -> None:
        for name in (
            "engine_inertia_kg_m2",
            "motor_inertia_kg_m2",
            "output_shaft_stiffness_nm_per_rad",
            "final_drive_ratio",
            "wheel_radius_m",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be a positive number")
        if not self.output_shaft_damping_nm_s_per_rad >= 0.0:
            raise ValueError("output_shaft_damping_nm_s_per_rad: must not be negative")
        if not self.gear_ratios or not all(r > 0.0 for r in self.gear_ratios):
            raise ValueError("gear_ratios: must be a non-empty array of positive ratios")
        if not self.driven_wheels or not set(self.driven_wheels) <= {"fl", "fr", "rl", "rr"}:
            raise ValueError('driven_wheels: must be a non-empty subset of "fl", "fr", "rl", "rr"')

    def gear_ratio(self, gear: int) -> float:
        """i_t of `gear` (1-based); 0.0 for neutral or an unknown gear."""
        if 1 <= gear <= len(self.gear_ratios):
            return self.gear_ratios[gear - 1]
        return 0.0
