"""When the compensator may adapt: the enable conditions and the reason why not. Pure numerics.

`EnableLogic.update` runs once per loop period and returns the first condition that fails, as an
`EstReason` (NONE when adaptation may run), checked in this order:

==================  ==================================================================
INPUT_STALE         a needed input timed out
INPUT_INVALID       a needed input failed its checks (checksum, counter, range)
IMPLAUSIBLE         a value is not finite or negative where it cannot be
ENGINE_OFF          the ECU does not report the engine running, or it turns too slowly
NO_GEAR             neutral or a gear the vehicle does not have
GBX_CLUTCH_OPEN     the gearbox clutch does not transmit torque
SHIFT               a shift is under way, or ended (or the gear or gearbox clutch changed)
                    less than `shift_settle_time_s` ago
CLUTCH_NOT_LOCKED   the engine clutch does not count as locked (`lock_detection`)
CLUTCH_SETTLING     it is locked, but for less than `min_lock_time_s`
IMPLAUSIBLE         the output shaft's twist rate |ω_m/i_t - i_f ω_w| is beyond
                    `ratio_tolerance_rad_s` (slip, a wrong gear, a bad wheel speed)
==================  ==================================================================

The excitation condition (LOW_EXCITATION) belongs to the law, which computes the figure; the
estimator reports it when the law declines to update. Timers run every period whatever fails
first, so a lock that began during a shift counts from its start; invalid or stale inputs reset
them.

The engine clutch counts as locked per `EstimatorParams.lock_detection`: "state" trusts the HCU's
state signal (LOCKED), "sync" the speeds (the low-passed engine-minus-motor speed within
`sync_tolerance_rad_s`), "both" needs the two, "either" one of them. On a conventional powertrain
(`firmware_py.topology`) the same conditions apply to the lock-up clutch: its state and the
turbine speed are what the measurement holds as the engine clutch's state and the motor speed.
"""

from __future__ import annotations

from .laws.base import WheelSelection
from .laws.params import EstimatorParams
from .measurement import CLUTCH_LOCKED, Measurement
from .states import EstReason
from .vehicle import VehicleParams

# Members bound once: attribute access on an Enum class costs about 0.2 µs, a large part of a step.
_R_CLUTCH_NOT_LOCKED = EstReason.CLUTCH_NOT_LOCKED
_R_CLUTCH_SETTLING = EstReason.CLUTCH_SETTLING
_R_ENGINE_OFF = EstReason.ENGINE_OFF
_R_GBX_CLUTCH_OPEN = EstReason.GBX_CLUTCH_OPEN
_R_IMPLAUSIBLE = EstReason.IMPLAUSIBLE
_R_INPUT_INVALID = EstReason.INPUT_INVALID
_R_INPUT_STALE = EstReason.INPUT_STALE
_R_NONE = EstReason.NONE
_R_NO_GEAR = EstReason.NO_GEAR
_R_SHIFT = EstReason.SHIFT
_R_STARTUP = EstReason.STARTUP

_LOCK_STATE = 1
_LOCK_SYNC = 2
_LOCK_MODES = {"state": _LOCK_STATE, "sync": _LOCK_SYNC, "both": _LOCK_STATE | _LOCK_SYNC, "either": 0}


class EnableLogic:
    """The enable conditions (see the module docstring).

    Attributes:
        reason: the latest result of `update` (an `EstReason`).
        allowed: True when `reason` is NONE.
        lock_time_s: how long the engine clutch has counted as locked, s.
        settle_time_s: time since the last shift, gear change or gearbox-clutch engagement, s.
        speed_difference_rad_s: the low-passed engine-minus-motor speed, rad/s.
        synchronised: whether that difference is within the tolerance.
    """

    __slots__ = (
        "_gbx",
        "_gear",
        "_lock_mode",
        "_primed",
        "allowed",
        "i_f",
        "lock_time_s",
        "params",
        "reason",
        "settle_time_s",
        "speed_difference_rad_s",
        "synchronised",
        "vehicle",
        "wheels",
    )

    def __init__(self, vehicle: VehicleParams, params: EstimatorParams) -> None:
        self.vehicle = vehicle
        self.params = params
        self.wheels = WheelSelection(vehicle.driven_wheels)
        self.i_f = vehicle.final_drive_ratio
        self._lock_mode = _LOCK_MODES[params.lock_detection]
        self.reset()

    def reset(self) -> None:
        """Forget the timers and filters (as after invalid inputs)."""
        self.reason = _R_STARTUP
        self.allowed = False
        self.lock_time_s = 0.0
        self.settle_time_s = 0.0
        self.speed_difference_rad_s = 0.0
        self.synchronised = False
        self._gear = -1
        self._gbx = -1
        self._primed = False

    def update(self, m: Measurement, dt_s: float, inputs_valid: bool, inputs_fresh: bool) -> EstReason:
        """Advance the timers by `dt_s` (s) and return the first failing condition (NONE: adapt)."""
        reason = self._evaluate(m, dt_s, inputs_valid, inputs_fresh)
        self.reason = reason
        self.allowed = reason is _R_NONE
        return reason

    def _evaluate(self, m: Measurement, dt_s: float, inputs_valid: bool, inputs_fresh: bool) -> EstReason:
        p = self.params
        if not inputs_fresh:
            self.reset()
            return _R_INPUT_STALE
        if not inputs_valid:
            self.reset()
            return _R_INPUT_INVALID
        we = m.engine_speed_rad_s
        wm = m.motor_speed_rad_s
        ww = self.wheels.mean(m)
        x = m.engine_torque_nominal_nm
        tm = m.motor_torque_nm
        # one test for all six: a NaN or an infinity in the sum makes its product with 0 a NaN
        # (the decoded values are bounded by their DBC ranges, so a finite sum cannot overflow)
        if not ((we + wm + ww + x + tm + m.input_shaft_speed_rad_s) * 0.0 == 0.0 and we >= 0.0):
            self.reset()
            return _R_IMPLAUSIBLE
        # timers and filters, whatever fails below
        gear = m.gear
        gbx = m.gearbox_clutch_engaged
        if not self._primed:
            # first valid sample: no shift seen yet, the speed filter starts at the present value
            self.speed_difference_rad_s = we - wm
            self._gear = gear
            self._gbx = gbx
            self.settle_time_s = p.shift_settle_time_s
            self._primed = True
        else:
            self.speed_difference_rad_s += (we - wm - self.speed_difference_rad_s) * (
                dt_s / (p.sync_filter_time_s + dt_s)
            )
        d = self.speed_difference_rad_s
        self.synchronised = (d if d >= 0.0 else -d) <= p.sync_tolerance_rad_s
        state_locked = m.engine_clutch_state == CLUTCH_LOCKED
        mode = self._lock_mode
        if mode == 0:
            locked = state_locked or self.synchronised
        else:
            locked = (state_locked or not mode & _LOCK_STATE) and (self.synchronised or not mode & _LOCK_SYNC)
        running = m.engine_running != 0 and we >= p.min_engine_speed_rad_s
        self.lock_time_s = self.lock_time_s + dt_s if (locked and running) else 0.0
        if m.shift_in_progress or gear != self._gear or gbx != self._gbx or not gbx:
            self.settle_time_s = 0.0
        else:
            self.settle_time_s += dt_s
        self._gear = gear
        self._gbx = gbx
        # the conditions, in order
        if not running:
            return _R_ENGINE_OFF
        it = self.vehicle.gear_ratio(gear)
        if it == 0.0:
            return _R_NO_GEAR
        if not gbx:
            return _R_GBX_CLUTCH_OPEN
        if m.shift_in_progress or self.settle_time_s < p.shift_settle_time_s:
            return _R_SHIFT
        if not locked:
            return _R_CLUTCH_NOT_LOCKED
        if self.lock_time_s < p.min_lock_time_s:
            return _R_CLUTCH_SETTLING
        rate = wm / it - self.i_f * ww
        if (rate if rate >= 0.0 else -rate) > p.ratio_tolerance_rad_s:
            return _R_IMPLAUSIBLE
        return _R_NONE
