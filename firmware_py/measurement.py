"""The measurement record: every quantity the estimator reads, in SI units.

One instance is allocated at start-up and updated in place by the frame codec
(`firmware_py.codec`) or, on the ideal sensor tier, by the plant simulator. The
laws read it; nothing on the hot path allocates a new one.
"""

from __future__ import annotations

import math

# Engine-clutch states as the hybrid controller reports them (DBC enumeration
# HCU_1.EngClutchState and the mapping's `engine_clutch_state`).
CLUTCH_OPEN = 0
CLUTCH_SLIPPING = 1
CLUTCH_LOCKED = 2
CLUTCH_FAULT = 3
#: Their names, indexed by code.
CLUTCH_STATE_NAMES = ("OPEN", "SLIPPING", "LOCKED", "FAULT")

#: Names of the quantities a signal mapping may supply, with their SI unit.
QUANTITY_UNITS: dict[str, str] = {
    "engine_speed_rad_s": "rad/s",
    "engine_torque_nominal_nm": "N.m",
    "engine_torque_indicated_nm": "N.m",
    "engine_torque_friction_nm": "N.m",
    "isg_torque_nm": "N.m",
    "engine_running": "1",
    "motor_speed_rad_s": "rad/s",
    "motor_torque_nm": "N.m",
    "gear": "1",
    "shift_in_progress": "1",
    "gearbox_clutch_engaged": "1",
    "input_shaft_speed_rad_s": "rad/s",
    "wheel_speed_fl_rad_s": "rad/s",
    "wheel_speed_fr_rad_s": "rad/s",
    "wheel_speed_rl_rad_s": "rad/s",
    "wheel_speed_rr_rad_s": "rad/s",
    "engine_clutch_state": "1",
    #: A reference torque other signals are a fraction of (a mapping's `times`), N·m.
    "engine_torque_reference_nm": "N.m",
}

#: Quantities given as integers (enumerations, flags); all others are floats.
INTEGER_QUANTITIES = frozenset(
    {"engine_running", "gear", "shift_in_progress", "gearbox_clutch_engaged", "engine_clutch_state"}
)


#: Sample-time attributes: quantity prefix -> attribute written by the codec with the frame's time.
SAMPLE_TIMES: dict[str, str] = {
    "engine_speed_t_s": "engine_speed_",
    "engine_torque_t_s": "engine_torque_nominal_",
    "motor_speed_t_s": "motor_speed_",
    "motor_torque_t_s": "motor_torque_",
    "input_shaft_speed_t_s": "input_shaft_speed_",
    "wheel_speed_t_s": "wheel_speed_",
}


class Measurement:
    """Latest accepted value of each quantity, SI units, updated in place.

    Attributes (all floats unless noted):
        engine_speed_rad_s: crankshaft speed ω_e, rad/s.
        engine_torque_nominal_nm: the ECU's nominal engine net torque T'_e_net, N·m
            (reported directly, or combined from its parts by the codec).
        engine_torque_indicated_nm: combustion (indicated) torque T_e, N·m.
        engine_torque_friction_nm: friction torque T_e_fric (positive = loss), N·m.
        isg_torque_nm: ISG / starter torque T_ISG, N·m.
        engine_running: int, 1 when the ECU reports the engine running.
        motor_speed_rad_s: motor speed ω_m = gearbox input speed ω_t, rad/s.
        motor_torque_nm: motor torque T_m, N·m.
        gear: int, engaged gear (1..n), 0 neutral.
        shift_in_progress: int, 1 while the gearbox shifts.
        gearbox_clutch_engaged: int, 1 when the gearbox clutch transmits torque.
        input_shaft_speed_rad_s: gearbox input-shaft speed, rad/s.
        wheel_speed_*_rad_s: wheel speeds (fl, fr, rl, rr), rad/s.
        engine_clutch_state: int, one of CLUTCH_OPEN/SLIPPING/LOCKED/FAULT.
        engine_torque_reference_nm: a reference torque that other signals are a fraction of
            (Hyundai/Kia's TQ_STND: a mapping's `times`), N·m; the estimator does not read it.
        t_s: timestamp of the latest accepted frame, s (clock of the loop).
        engine_speed_t_s, engine_torque_t_s, motor_speed_t_s, motor_torque_t_s,
            input_shaft_speed_t_s, wheel_speed_t_s: receive time of the frame that carried that
            quantity (for the wheels, the latest frame with a wheel speed; for a net torque the
            codec combines from parts, the frame with the parts), s (clock of the loop); NaN when
            unknown (signals not from frames, as on the ideal tier). Different ECUs sample at
            different instants: the loop aligns the inputs with them (`align`), and the default
            law follows the motor-vs-wheel difference.
    """

    __slots__ = (*QUANTITY_UNITS, *SAMPLE_TIMES, "t_s")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Zero every quantity (the state before any frame has arrived)."""
        for name in QUANTITY_UNITS:
            setattr(self, name, 0 if name in INTEGER_QUANTITIES else 0.0)
        for name in SAMPLE_TIMES:
            setattr(self, name, math.nan)
        self.t_s = 0.0

    # Declarations for type checkers; values are set in reset().
    engine_speed_rad_s: float
    engine_torque_nominal_nm: float
    engine_torque_indicated_nm: float
    engine_torque_friction_nm: float
    isg_torque_nm: float
    engine_running: int
    motor_speed_rad_s: float
    motor_torque_nm: float
    gear: int
    shift_in_progress: int
    gearbox_clutch_engaged: int
    input_shaft_speed_rad_s: float
    wheel_speed_fl_rad_s: float
    wheel_speed_fr_rad_s: float
    wheel_speed_rl_rad_s: float
    wheel_speed_rr_rad_s: float
    engine_clutch_state: int
    engine_torque_reference_nm: float
    engine_speed_t_s: float
    engine_torque_t_s: float
    motor_speed_t_s: float
    motor_torque_t_s: float
    input_shaft_speed_t_s: float
    wheel_speed_t_s: float
    t_s: float
