"""Sample alignment: every continuous input taken at one instant, from its own frames' receive times.

The ECUs sample at their own instants, and the loop steps on its own clock, so at a step the
latest engine torque, motor speed and wheel speeds are of different ages (0 to one cycle each),
and a frame arriving next to a step boundary is sometimes in, sometimes out. The driveline
equation needs them at one instant: a motor torque 10 ms out of step with the speeds moves C by
about 0.05 in a drive cycle, and ECUs that all transmit in one burst next to the step boundary
(a common task layout) moved Ĉ by +0.2 to +0.3.

`SampleAligner.align` writes, for the step at t_s, each aligned quantity at t_s - delay_s,
linearly interpolated between its last two samples (their frames' receive times, recorded by
the codec in the `Measurement`'s `*_t_s` attributes), and copies everything else. With
`delay_s` the longest cycle time of the messages carrying them (10 ms), the instant always lies
between a quantity's last two samples, up to the bus jitter (beyond it the latest sample is held,
never extrapolated). Interpolating between samples is what the trapezoid rule of the default law
assumes anyway. The aligned sample times are all t_s - delay_s; a quantity without a receive time
(NaN: the ideal tier, a value not from a frame) passes through unchanged, as does one whose last
two samples are more than `max_span_s` apart (a gap, or the first sample).

Pure numerics: no clock (the step's time is an argument), no allocation per step.
"""

from __future__ import annotations

from array import array

from .measurement import Measurement

#: (quantity, its sample-time attribute), in the order of the aligner's state arrays.
ALIGNED: tuple[tuple[str, str], ...] = (
    ("engine_speed_rad_s", "engine_speed_t_s"),
    ("engine_torque_nominal_nm", "engine_torque_t_s"),
    ("motor_speed_rad_s", "motor_speed_t_s"),
    ("motor_torque_nm", "motor_torque_t_s"),
    ("input_shaft_speed_rad_s", "input_shaft_speed_t_s"),
    ("wheel_speed_fl_rad_s", "wheel_speed_t_s"),
    ("wheel_speed_fr_rad_s", "wheel_speed_t_s"),
    ("wheel_speed_rl_rad_s", "wheel_speed_t_s"),
    ("wheel_speed_rr_rad_s", "wheel_speed_t_s"),
)

_NAN = float("nan")


class SampleAligner:
    """Evaluates the continuous inputs at t_s - `delay_s` (see the module docstring).

    Attributes:
        delay_s: how far behind the step the inputs are taken, s.
        max_span_s: two samples further apart than this are not interpolated between, s.
    """

    __slots__ = ("_cur_t", "_cur_v", "_prev_t", "_prev_v", "delay_s", "max_span_s")

    def __init__(self, delay_s: float, max_span_s: float = 0.1) -> None:
        if not 0.0 <= delay_s < max_span_s:
            raise ValueError("delay_s: must lie in [0, max_span_s)")
        self.delay_s = delay_s
        self.max_span_s = max_span_s
        n = len(ALIGNED)
        self._cur_v = array("d", bytes(8 * n))
        self._prev_v = array("d", bytes(8 * n))
        self._cur_t = array("d", [_NAN] * n)
        self._prev_t = array("d", [_NAN] * n)

    def reset(self) -> None:
        """Forget every sample (after the codec's measurement was reset)."""
        for k in range(len(ALIGNED)):
            self._cur_t[k] = self._prev_t[k] = _NAN
            self._cur_v[k] = self._prev_v[k] = 0.0

    def _at(self, k: int, value: float, time_s: float, t_s: float) -> float:
        """Quantity k at `t_s`, given its latest sample (`value` received at `time_s`)."""
        if time_s != self._cur_t[k]:
            if time_s != time_s:  # NaN: no receive time, nothing to align
                return value
            self._prev_v[k] = self._cur_v[k]
            self._prev_t[k] = self._cur_t[k]
            self._cur_v[k] = value
            self._cur_t[k] = time_s
        cur = self._cur_v[k]
        prev_t = self._prev_t[k]
        span = self._cur_t[k] - prev_t
        if not 0.0 < span <= self.max_span_s:  # also NaN: only one sample so far
            return cur
        w = (t_s - prev_t) / span
        if w >= 1.0:
            return cur
        prev = self._prev_v[k]
        if w <= 0.0:
            return prev
        return prev + w * (cur - prev)

    def align(self, src: Measurement, t_s: float, dst: Measurement) -> None:
        """Fill `dst` from `src` for the step at `t_s` (s, the loop's clock)."""
        t = t_s - self.delay_s
        # self._at(...) each time: a bound method kept in a local would be a new object per call
        dst.engine_speed_rad_s = self._at(0, src.engine_speed_rad_s, src.engine_speed_t_s, t)
        dst.engine_torque_nominal_nm = self._at(1, src.engine_torque_nominal_nm, src.engine_torque_t_s, t)
        dst.motor_speed_rad_s = self._at(2, src.motor_speed_rad_s, src.motor_speed_t_s, t)
        dst.motor_torque_nm = self._at(3, src.motor_torque_nm, src.motor_torque_t_s, t)
        dst.input_shaft_speed_rad_s = self._at(4, src.input_shaft_speed_rad_s, src.input_shaft_speed_t_s, t)
        tw = src.wheel_speed_t_s
        dst.wheel_speed_fl_rad_s = self._at(5, src.wheel_speed_fl_rad_s, tw, t)
        dst.wheel_speed_fr_rad_s = self._at(6, src.wheel_speed_fr_rad_s, tw, t)
        dst.wheel_speed_rl_rad_s = self._at(7, src.wheel_speed_rl_rad_s, tw, t)
        dst.wheel_speed_rr_rad_s = self._at(8, src.wheel_speed_rr_rad_s, tw, t)
        # sample times: the aligned instant where there was one to align
        dst.engine_speed_t_s = t if src.engine_speed_t_s == src.engine_speed_t_s else _NAN
        dst.engine_torque_t_s = t if src.engine_torque_t_s == src.engine_torque_t_s else _NAN
        dst.motor_speed_t_s = t if src.motor_speed_t_s == src.motor_speed_t_s else _NAN
        dst.motor_torque_t_s = t if src.motor_torque_t_s == src.motor_torque_t_s else _NAN
        dst.input_shaft_speed_t_s = t if src.input_shaft_speed_t_s == src.input_shaft_speed_t_s else _NAN
        dst.wheel_speed_t_s = t if tw == tw else _NAN
        # discrete states and the torque parts: as received
        dst.engine_torque_indicated_nm = src.engine_torque_indicated_nm
        dst.engine_torque_friction_nm = src.engine_torque_friction_nm
        dst.isg_torque_nm = src.isg_torque_nm
        dst.engine_running = src.engine_running
        dst.gear = src.gear
        dst.shift_in_progress = src.shift_in_progress
        dst.gearbox_clutch_engaged = src.gearbox_clutch_engaged
        dst.engine_clutch_state = src.engine_clutch_state
        dst.t_s = src.t_s
