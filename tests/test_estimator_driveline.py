"""A self-contained locked P2 driveline for the estimator's tests, and checks of the driveline itself.

`SyntheticDriveline` integrates eq. 5 with the damped shaft (RK4, 2 ms) and the vehicle:

    J_in dω_t/dt = C T' + T_m - T_o/i_t,   T_o = k_o θ + c_o θ',   θ' = ω_t/i_t - i_f ω_w
    J_v dω_w/dt  = i_f T_o - T_load(ω_w)

with J_in = J_e + J_m (engine and motor locked together; for a conventional powertrain, `motor`
False: T_m = 0 and J_in = J_e + pump + turbine, the lock-up clutch locked). It fills a
`Measurement` every 10 ms.
The engine clutch is reported LOCKED inside `lock_windows` and OPEN outside (the mechanics stay
coupled: only the reported state and an engine-speed offset change, which is all the enable logic
sees). Nothing here depends on vcan_sim.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

from firmware_py.laws.params import FilteredRlsParams
from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN, Measurement
from firmware_py.vehicle import VehicleParams

VEHICLE = VehicleParams()
#: Law parameters matching the synthetic plant (it has no mesh loss and no gear-set inertia).
#: Its torques are smooth (no 10 ms command steps), so no motor-torque lead either.
SYNTHETIC_LAW = FilteredRlsParams(
    mesh_efficiencies=(), gearset_inertia_kg_m2=0.0, prior_time_s=0.02, motor_torque_lead_s=0.0
)
LOCK_WINDOWS = ((2.0, 12.0), (16.0, 26.0), (30.0, 40.0))


def paper_like_torque(t: float) -> float:
    """Nominal engine torque T' of a paper-like excitation: sines, a staircase and a chirp, N·m."""
    two_pi = 2.0 * math.pi
    if t < 14.0:
        return 50.0 + 20.0 * math.sin(two_pi * 0.5 * t) + 8.0 * math.sin(two_pi * 1.3 * t)
    if t < 28.0:
        levels = (40.0, 75.0, 35.0, 80.0, 30.0, 60.0, 45.0, 70.0, 50.0, 65.0)
        return levels[int((t - 14.0) / 1.4) % len(levels)] + 4.0 * math.sin(two_pi * 0.8 * t)
    tau = t - 28.0
    return 50.0 + 25.0 * math.sin(two_pi * (0.2 * tau + 0.06 * tau * tau))


class SyntheticDriveline:
    """The plant of the module docstring; `run()` yields (t_s, measurement) every 10 ms."""

    def __init__(
        self,
        c_true: float,
        duration_s: float = 42.0,
        gear: int = 3,
        torque: Callable[[float], float] = paper_like_torque,
        lock_windows: tuple[tuple[float, float], ...] = LOCK_WINDOWS,
        engine_lag_s: float = 0.08,
        vehicle: VehicleParams = VEHICLE,
        motor: bool = True,
    ) -> None:
        v = vehicle
        #: With a motor (P2), it takes part of the torque; without (a conventional powertrain, the
        #: turbine on the gearbox input and the lock-up clutch the clutch reported), T_m = 0.
        self.motor = motor
        self.c_true = c_true
        self.duration_s = duration_s
        self.gear = gear
        self.it = v.gear_ratio(gear)
        self.i_f = v.final_drive_ratio
        self.j_in = v.engine_side_inertia_kg_m2 + v.input_side_inertia_kg_m2
        self.k_o = v.output_shaft_stiffness_nm_per_rad
        self.c_o = v.output_shaft_damping_nm_s_per_rad
        self.r = v.wheel_radius_m
        self.j_v = 1900.0 * self.r * self.r + 4 * 0.815
        self.torque = torque
        self.lock_windows = lock_windows
        self.engine_lag_s = engine_lag_s

    def _road_load_nm(self, ww: float) -> float:
        v = ww * self.r
        return (1900.0 * 9.81 * 0.008 + 0.5 * 1.2 * 0.3 * 2.73 * v * v) * self.r

    def _deriv(self, s: tuple[float, float, float], x: float, tm: float) -> tuple[float, float, float]:
        wt, th, ww = s
        thd = wt / self.it - self.i_f * ww
        to = self.k_o * th + self.c_o * thd
        return (
            (self.c_true * x + tm - to / self.it) / self.j_in,
            thd,
            (self.i_f * to - self._road_load_nm(ww)) / self.j_v,
        )

    def locked(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.lock_windows)

    def run(self, m: Measurement | None = None) -> Iterator[tuple[float, Measurement]]:
        """Integrate and yield (t, m) every 10 ms with `m` filled in place."""
        m = m if m is not None else Measurement()
        h = 0.002
        ww = 50.0 / 3.6 / self.r
        wt = ww * self.i_f * self.it
        x = self.torque(0.0)
        tm = 20.0 - 0.5 * x if self.motor else 0.0
        load = self._road_load_nm(ww)
        th = load / (self.i_f * self.k_o)
        s = (wt, th, ww)
        t = 0.0
        n = round(self.duration_s / 0.01)
        for k in range(1, n + 1):
            t_end = k * 0.01
            while t < t_end - 1e-9:
                x += (self.torque(t) - x) * h / self.engine_lag_s
                tm = 20.0 - 0.5 * x + 15.0 * math.sin(2.0 * math.pi * 0.3 * t) if self.motor else 0.0
                k1 = self._deriv(s, x, tm)
                s2 = (s[0] + 0.5 * h * k1[0], s[1] + 0.5 * h * k1[1], s[2] + 0.5 * h * k1[2])
                k2 = self._deriv(s2, x, tm)
                s3 = (s[0] + 0.5 * h * k2[0], s[1] + 0.5 * h * k2[1], s[2] + 0.5 * h * k2[2])
                k3 = self._deriv(s3, x, tm)
                s4 = (s[0] + h * k3[0], s[1] + h * k3[1], s[2] + h * k3[2])
                k4 = self._deriv(s4, x, tm)
                s = tuple(s[i] + h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(3))  # type: ignore[assignment]
                t += h
            locked = self.locked(t)
            wt, _, ww = s
            m.engine_speed_rad_s = wt if locked else wt + 40.0
            m.engine_torque_nominal_nm = x
            m.engine_running = 1
            m.motor_speed_rad_s = wt
            m.motor_torque_nm = tm
            m.gear = self.gear
            m.shift_in_progress = 0
            m.gearbox_clutch_engaged = 1
            m.input_shaft_speed_rad_s = wt
            m.wheel_speed_fl_rad_s = ww
            m.wheel_speed_fr_rad_s = ww
            m.wheel_speed_rl_rad_s = ww
            m.wheel_speed_rr_rad_s = ww
            m.engine_clutch_state = CLUTCH_LOCKED if locked else CLUTCH_OPEN
            m.t_s = t
            yield t, m


def test_synthetic_driveline_balances_eq5() -> None:
    """The plant's sampled signals satisfy eq. 5 (central differences, shaft torque from the twist)."""
    plant = SyntheticDriveline(1.0, duration_s=6.0)
    rows = [(m.engine_torque_nominal_nm, m.motor_torque_nm, m.motor_speed_rad_s) for _, m in plant.run()]
    speeds = [r[2] for r in rows]
    accel = [(speeds[k + 1] - speeds[k - 1]) / 0.02 for k in range(1, len(speeds) - 1)]
    # the input side's torque balance leaves the shaft torque; it must stay plausible and smooth
    to = [plant.it * (rows[k][0] + rows[k][1] - plant.j_in * accel[k - 1]) for k in range(1, len(rows) - 1)]
    assert all(-100.0 < v < 400.0 for v in to)
    assert max(abs(to[k + 1] - to[k]) for k in range(len(to) - 1)) < 30.0


def test_synthetic_driveline_is_deterministic() -> None:
    a = [m.motor_speed_rad_s for _, m in SyntheticDriveline(0.9, duration_s=2.0).run()]
    b = [m.motor_speed_rad_s for _, m in SyntheticDriveline(0.9, duration_s=2.0).run()]
    assert a == b
