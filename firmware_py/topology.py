"""Powertrain topologies (`[vehicle] topology`): which inputs a mapping supplies, and what they are
in the model.

The model (docs/laws.md section 1) has a gearbox input node ω_t and, between it and the engine, a
clutch whose lock enables adaptation:

- ``p2_hybrid`` (the shipped contract): the motor sits on the gearbox input (ω_t = motor speed,
  T_m its torque); the engine clutch joins the engine to it. An ISG may act on the crank.
- ``conventional``: an automatic gearbox behind a torque converter with a lock-up clutch, and no
  motor, no ISG, no engine clutch. The turbine is the gearbox input (ω_t = turbine speed); the
  lock-up clutch joins the engine (and the converter's pump) to it. With it locked the converter
  transmits no torque of its own, and eq. 5 holds with T_m = 0.

A mapping names a conventional car's inputs by what they are (`turbine_speed_rad_s`,
`lockup_clutch_state`); the codec writes them where the model reads the gearbox input speed and
the state of the clutch in front of it (`Measurement.motor_speed_rad_s`, `engine_clutch_state`).
Inputs a topology does not have are refused in its mapping, not faked: the motor torque of a
conventional car is no signal, it is zero.
"""

from __future__ import annotations

from collections.abc import Mapping

P2_HYBRID = "p2_hybrid"
CONVENTIONAL = "conventional"
TOPOLOGIES = (P2_HYBRID, CONVENTIONAL)

#: Per topology: the inputs its mapping must supply, in the order a missing one is reported (the
#: nominal net torque may instead come from its parts; the driven wheels are the vehicle's).
#:
#: A conventional car may leave out the gearbox clutch (unmapped: engaged), the lock-up state
#: (then `lock_detection = "sync"`) and the shift flag, which its TCU often does not send (opendbc's
#: Toyota and Hyundai/Kia powertrain DBCs document none). Without the flag (0), a gear change
#: restarts the settling time, and the output shaft's ratio check (|ω_t/i_t - i_f ω_w| within
#: `ratio_tolerance_rad_s`) holds adaptation while the ratio is between two gears; an automatic
#: gearbox releases its lock-up clutch to shift, so the lock condition fails as well.
REQUIRED_INPUTS: Mapping[str, tuple[str, ...]] = {
    P2_HYBRID: (
        "engine_speed_rad_s",
        "engine_running",
        "motor_speed_rad_s",
        "motor_torque_nm",
        "gear",
        "shift_in_progress",
        "gearbox_clutch_engaged",
        "engine_clutch_state",
    ),
    CONVENTIONAL: (
        "engine_speed_rad_s",
        "engine_running",
        "gear",
        "turbine_speed_rad_s",
    ),
}

#: Per topology: the inputs it does not have (refused in its mapping).
ABSENT_INPUTS: Mapping[str, frozenset[str]] = {
    P2_HYBRID: frozenset({"turbine_speed_rad_s", "lockup_clutch_state"}),
    CONVENTIONAL: frozenset(
        {
            "motor_speed_rad_s",
            "motor_torque_nm",
            "isg_torque_nm",
            "engine_clutch_state",
            "input_shaft_speed_rad_s",
        }
    ),
}

#: A conventional car's input names -> the `Measurement` attribute the model reads them as.
CONVENTIONAL_SLOTS: Mapping[str, str] = {
    "turbine_speed_rad_s": "motor_speed_rad_s",
    "lockup_clutch_state": "engine_clutch_state",
}

#: The SI units of the input names that are not `Measurement` attributes themselves.
EXTRA_INPUT_UNITS: Mapping[str, str] = {"turbine_speed_rad_s": "rad/s", "lockup_clutch_state": "1"}

#: Parts of the nominal net torque per topology (indicated + ISG - friction; no ISG without one).
NET_TORQUE_PARTS: Mapping[str, tuple[str, ...]] = {
    P2_HYBRID: ("engine_torque_indicated_nm", "engine_torque_friction_nm", "isg_torque_nm"),
    CONVENTIONAL: ("engine_torque_indicated_nm", "engine_torque_friction_nm"),
}


def slot(topology: str, name: str) -> str:
    """The `Measurement` attribute that the input `name` of a `topology` mapping is written to."""
    return CONVENTIONAL_SLOTS.get(name, name) if topology == CONVENTIONAL else name
