"""The paper's law as published: variations over a period (eq. 6), gradient update (eq. 10).

Over a period [t1, t] (renewed every `PaperParams.period_s`):

    ΔT_o   = k_o ∫_{t1}^{t} (ω_t/i_t - i_f ω_w) dτ               eq. 3 integrated, no damping
    ΔT     = ΔT_o/i_t - ΔT_m + J_e Δ(dω_e/dt) + J_m Δ(dω_m/dt)    eq. 6 (signs corrected)
    ε      = ΔT - Ĉ ΔT'_e_net                                     eq. 9
    Ĉ     += γ ε ΔT'_e_net T_s                                    eq. 10, forward Euler at the period T_s

The choices the paper leaves open, as made here (docs/laws.md explains them): ω_t is the motor
speed, ω_w the mean of the driven wheels; accelerations are backward differences of consecutive
speed samples; the integral is the trapezoid rule over the samples; the reference is taken at the
first sample of a period and the next period starts at the sample that ends the previous one; Ĉ is
projected onto [c_min, c_max]; with `gain_guard` the effective gain keeps γ T_s (ΔT')² ≤ 1.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..measurement import Measurement
from ..vehicle import VehicleParams
from .base import Law, WheelSelection, check_dt
from .params import PAPER_LAW, EstimatorParams, PaperParams


class PaperLaw(Law):
    """Gradient law of eq. 10 on the variations of eq. 6 (see the module docstring).

    `converged` is True when Ĉ moved less than `converged_change` over the last complete period.
    State for persistence: [Ĉ, adapt_periods].
    """

    __slots__ = (
        "_acc_e_ref",
        "_acc_m_ref",
        "_c_period_start",
        "_dt",
        "_gear",
        "_have_prev",
        "_in_period",
        "_integral",
        "_period_time_s",
        "_prev_thd",
        "_prev_we",
        "_prev_wm",
        "_tm_ref",
        "_x_ref",
        "params",
        "wheels",
    )

    name = PAPER_LAW
    STATE_SIZE = 2

    def __init__(
        self,
        vehicle: VehicleParams,
        params: PaperParams | None = None,
        estimator: EstimatorParams | None = None,
    ) -> None:
        super().__init__(vehicle, params, estimator)
        self.params = params if params is not None else PaperParams()
        self.wheels = WheelSelection(vehicle.driven_wheels)
        self._reset_learning()
        self._restart()

    def _reset_learning(self) -> None:
        self._c_period_start = self.c_hat

    def _restart(self) -> None:
        self._have_prev = False
        self._in_period = False
        self._gear = 0
        self._dt = 0.0
        self._prev_we = 0.0
        self._prev_wm = 0.0
        self._prev_thd = 0.0
        self._x_ref = 0.0
        self._tm_ref = 0.0
        self._acc_e_ref = 0.0
        self._acc_m_ref = 0.0
        self._integral = 0.0
        self._period_time_s = 0.0

    def step(self, m: Measurement, dt_s: float, enabled: bool) -> None:
        check_dt(dt_s)
        if not enabled:
            if self._have_prev:
                self._restart()
            self._hold()
            return
        v = self.vehicle
        it = v.gear_ratio(m.gear)
        if it == 0.0 or m.gear != self._gear or dt_s != self._dt:
            self._restart()
            self._gear = m.gear
            self._dt = dt_s
        we = m.engine_speed_rad_s
        wm = m.motor_speed_rad_s
        thd = wm / it - v.final_drive_ratio * self.wheels.mean(m)
        if not self._have_prev:
            self._prev_we = we
            self._prev_wm = wm
            self._prev_thd = thd
            self._have_prev = True
            self.excitation = 0.0
            self._mark(False)
            return
        acc_e = (we - self._prev_we) / dt_s
        acc_m = (wm - self._prev_wm) / dt_s
        x = m.engine_torque_nominal_nm
        tm = m.motor_torque_nm
        updating = False
        if not self._in_period:
            self._start_period(x, tm, acc_e, acc_m)
            self.excitation = 0.0
        else:
            self._integral += 0.5 * (self._prev_thd + thd) * dt_s
            self._period_time_s += dt_s
            p = self.params
            dx = x - self._x_ref
            d_to = v.output_shaft_stiffness_nm_per_rad * self._integral
            d_net = (
                d_to / it
                - (tm - self._tm_ref)
                + v.engine_side_inertia_kg_m2 * (acc_e - self._acc_e_ref)
                + v.input_side_inertia_kg_m2 * (acc_m - self._acc_m_ref)
            )
            ex = (dx if dx >= 0.0 else -dx) / p.excitation_ref_nm
            self.excitation = ex if ex < 1.0 else 1.0
            if self.excitation >= self.excitation_threshold:
                eps = d_net - self.c_hat * dx
                gain = p.gamma_per_nm2_s * dt_s
                if p.gain_guard and gain * dx * dx > 1.0:
                    gain = 1.0 / (dx * dx)
                self.c_hat = self._project(self.c_hat + gain * eps * dx)
                updating = True
            if self._period_time_s >= p.period_s - 0.5 * dt_s:
                change = self.c_hat - self._c_period_start
                self.converged = (change if change >= 0.0 else -change) < p.converged_change
                self._start_period(x, tm, acc_e, acc_m)
        self._prev_we = we
        self._prev_wm = wm
        self._prev_thd = thd
        self._mark(updating)

    def _start_period(self, x: float, tm: float, acc_e: float, acc_m: float) -> None:
        self._in_period = True
        self._x_ref = x
        self._tm_ref = tm
        self._acc_e_ref = acc_e
        self._acc_m_ref = acc_m
        self._integral = 0.0
        self._period_time_s = 0.0
        self._c_period_start = self.c_hat

    def export_state(self) -> list[float]:
        return [self.c_hat, float(self.adapt_periods)]

    def import_state(self, values: Sequence[float]) -> None:
        c, periods = self._checked_values(values)
        if not (periods >= 0.0 and periods == int(periods)):
            raise ValueError("paper state: adapt_periods must be a whole number, not negative")
        self.c_hat = c
        self.adapt_periods = int(periods)
        self.converged = False
        self._c_period_start = c
        self._restart()
