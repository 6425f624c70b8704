"""The torque converter of a conventional powertrain: the fluid's torques on pump and turbine. Pure.

A hydrodynamic converter between the pump (on the crank) and the turbine (on the gearbox input),
with the lock-up clutch in parallel (the plant's engine-clutch node pair, `vcan_sim.plant`). The
fluid's torque follows the usual capacity-factor model (e.g. Kotwicki, "Dynamic models for torque
converter equipped vehicles", SAE 820393; the shape, not its fitted numbers):

    T_p = φ(ν) (ω_p / K)²,   T_t = μ(ν) T_p,   ν = ω_t / ω_p  (speed ratio)

- K (`ConverterParams.k_factor`): the capacity factor at stall, (rad/s)/√(N·m); the pump absorbs
  (ω_p/K)² up to the coupling point.
- μ(ν): the torque ratio, `stall_torque_ratio` at ν = 0 falling linearly to 1 at the coupling
  point ν_c (`coupling_speed_ratio`), 1 above it (the stator freewheels).
- φ(ν): 1 up to ν_c, then falling linearly to 0 at ν = 1: at equal speeds the fluid transmits
  nothing, so a locked lock-up clutch carries the whole torque.

Driving backwards (the turbine faster than the pump: coasting, engine braking) the roles swap
with μ = 1. The efficiency ν μ(ν) stays at most 1 (at most ν_c on the slope).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ConverterParams:
    """A torque converter, SI units (assumed values of a mid-size car's converter).

    Attributes:
        k_factor: capacity factor K at stall, (rad/s)/√(N·m): 15 absorbs 200 N·m at about
            2000 rpm with the turbine held.
        stall_torque_ratio: torque ratio μ at stall (ν = 0).
        coupling_speed_ratio: speed ratio ν_c where μ reaches 1.
    """

    k_factor: float = 15.0
    stall_torque_ratio: float = 2.0
    coupling_speed_ratio: float = 0.87

    def __post_init__(self) -> None:
        if not (math.isfinite(self.k_factor) and self.k_factor > 0.0):
            raise ValueError("k_factor must be positive")
        if not 1.0 <= self.stall_torque_ratio <= 4.0:
            raise ValueError("stall_torque_ratio must lie in [1, 4]")
        if not 0.5 <= self.coupling_speed_ratio < 1.0:
            raise ValueError("coupling_speed_ratio must lie in [0.5, 1)")


def fluid_torques(c: ConverterParams, pump_rad_s: float, turbine_rad_s: float) -> tuple[float, float]:
    """(T_p, T_t), N·m: the torque the fluid takes from the pump, and the torque it gives the
    turbine, at pump speed `pump_rad_s` and turbine speed `turbine_rad_s` (rad/s). Both are
    negative when the turbine drives the pump; zero at equal speeds."""
    wp = pump_rad_s if pump_rad_s > 0.0 else 0.0
    wt = turbine_rad_s if turbine_rad_s > 0.0 else 0.0
    if wp == wt:
        return 0.0, 0.0
    forward = wp > wt
    fast, slow = (wp, wt) if forward else (wt, wp)
    nu = slow / fast
    nu_c = c.coupling_speed_ratio
    phi = 1.0 if nu <= nu_c else (1.0 - nu) / (1.0 - nu_c)
    capacity = phi * (fast / c.k_factor) ** 2
    if not forward:  # the turbine drives the pump as a coupling
        return -capacity, -capacity
    ratio = c.stall_torque_ratio + (1.0 - c.stall_torque_ratio) * nu / nu_c if nu < nu_c else 1.0
    return capacity, ratio * capacity
