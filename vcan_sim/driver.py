"""The driver: follows a reference speed with a wheel-torque request. Pure numerics.

Feedforward from the reference (inertia force at the reference acceleration plus the road load at the
reference speed) and a PI on the speed error; the integrator is frozen on request (during a shift's
torque interruption) and bounded.
"""

from __future__ import annotations

from vcan_sim.plant import Plant


class SpeedDriver:
    """Speed-following driver; `update` returns the wheel torque request, N·m (negative = braking)."""

    def __init__(self, plant: Plant, time_constant_s: float = 1.5, integral_time_s: float = 4.0) -> None:
        if not (time_constant_s > 0.0 and integral_time_s > 0.0):
            raise ValueError("driver time constants must be positive")
        r = plant.params.wheel_radius_m
        self._plant = plant
        self._mass_eff_kg = plant.wheel_node_inertia_kg_m2 / (r * r)
        #: Proportional gain, N·m at the wheels per m/s of speed error.
        self.kp_nm_s_per_m = self._mass_eff_kg * r / time_constant_s
        #: Integral gain, N·m at the wheels per m of integrated speed error.
        self.ki_nm_per_m = self.kp_nm_s_per_m / integral_time_s
        self._integral_nm = 0.0
        self._integral_limit_nm = 1500.0
        self.wheel_torque_request_nm = 0.0

    def preload(self, wheel_torque_nm: float, ref_speed_m_s: float) -> None:
        """Set the integrator so that the request is `wheel_torque_nm` (N·m) at `ref_speed_m_s` (m/s)."""
        r = self._plant.params.wheel_radius_m
        self._integral_nm = wheel_torque_nm - r * self._plant.road_load_n(ref_speed_m_s)

    def update(
        self, dt_s: float, ref_speed_m_s: float, ref_accel_m_s2: float, speed_m_s: float, hold: bool
    ) -> float:
        """Wheel torque request for the reference `ref_speed_m_s`/`ref_accel_m_s2` at `speed_m_s`, N·m."""
        plant = self._plant
        r = plant.params.wheel_radius_m
        ff = r * (self._mass_eff_kg * ref_accel_m_s2 + plant.road_load_n(ref_speed_m_s))
        err = ref_speed_m_s - speed_m_s
        if not hold:
            self._integral_nm += self.ki_nm_per_m * err * dt_s
            lim = self._integral_limit_nm
            if self._integral_nm > lim:
                self._integral_nm = lim
            elif self._integral_nm < -lim:
                self._integral_nm = -lim
        self.wheel_torque_request_nm = ff + self.kp_nm_s_per_m * err + self._integral_nm
        return self.wheel_torque_request_nm
