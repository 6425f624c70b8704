"""The bench's ideal sensor tier and the plant's truth: no CAN, no quantisation, no noise.

`fill_measurement` writes the plant's true signals into the estimator's `Measurement` in place, so
a bench can run plant and estimator in one loop (`sim.advance(...)`, `fill_measurement(sim, m)`,
estimator step). `fill_truth` writes what the estimator tries to find (true shaft torque, true
engine net torque, true C, true clutch state) into a `Truth` record; `TRUTH_COLUMNS` and
`truth_row` are the same truth as CSV columns for `--truth`.
"""

from __future__ import annotations

from firmware_py.measurement import Measurement
from vcan_sim.simulation import Simulation


def fill_measurement(sim: Simulation, m: Measurement) -> None:
    """Write the simulation's true sensor values into `m` (SI units), with `m.t_s` the time now."""
    plant = sim.plant
    ems = sim.ems
    tcu = sim.tcu
    w_wheel = plant.wheel_speed_rad_s
    m.engine_speed_rad_s = plant.engine_speed_rad_s
    m.engine_torque_nominal_nm = plant.engine_torque_nominal_nm()
    m.engine_torque_indicated_nm = plant.engine_torque_indicated_nm()
    m.engine_torque_friction_nm = plant.engine_torque_friction_nm()
    m.isg_torque_nm = plant.isg_torque_nm
    m.engine_running = 1 if ems.running else 0
    m.motor_speed_rad_s = plant.motor_speed_rad_s
    m.motor_torque_nm = plant.motor_torque_nm
    m.gear = tcu.gear
    m.shift_in_progress = 1 if tcu.shift_in_progress else 0
    m.gearbox_clutch_engaged = 1 if plant.gearbox_clutch_locked and not tcu.shift_in_progress else 0
    m.input_shaft_speed_rad_s = plant.motor_speed_rad_s
    m.wheel_speed_fl_rad_s = w_wheel
    m.wheel_speed_fr_rad_s = w_wheel
    m.wheel_speed_rl_rad_s = w_wheel
    m.wheel_speed_rr_rad_s = w_wheel
    m.engine_clutch_state = plant.engine_clutch_state()
    m.engine_torque_reference_nm = 0.0  # the contract sends torques in N·m, not as fractions of one
    m.t_s = sim.t_s


class Truth:
    """The plant's true values at one instant, SI units, updated in place by `fill_truth`.

    Attributes:
        t_s: time, s.
        shaft_torque_nm: true output-shaft torque T_o, N·m.
        shaft_twist_rad: output-shaft twist θ_o, rad.
        engine_torque_net_nm: true engine net torque C·T'_e_net, N·m.
        engine_torque_nominal_nm: the map value T'_e_net, N·m.
        c_true: the true torque constant C.
        engine_clutch_state: true state, 0 OPEN, 1 SLIPPING, 2 LOCKED.
        engine_clutch_torque_nm: torque through the engine clutch (engine to motor side), N·m.
        gearbox_clutch_state: true state, 0 OPEN, 1 SLIPPING, 2 LOCKED.
        gearbox_loss_nm: gearbox losses at its output, N·m.
    """

    __slots__ = (
        "c_true",
        "engine_clutch_state",
        "engine_clutch_torque_nm",
        "engine_torque_net_nm",
        "engine_torque_nominal_nm",
        "gearbox_clutch_state",
        "gearbox_loss_nm",
        "shaft_torque_nm",
        "shaft_twist_rad",
        "t_s",
    )

    def __init__(self) -> None:
        self.t_s = 0.0
        self.shaft_torque_nm = 0.0
        self.shaft_twist_rad = 0.0
        self.engine_torque_net_nm = 0.0
        self.engine_torque_nominal_nm = 0.0
        self.c_true = 1.0
        self.engine_clutch_state = 0
        self.engine_clutch_torque_nm = 0.0
        self.gearbox_clutch_state = 0
        self.gearbox_loss_nm = 0.0


def fill_truth(sim: Simulation, truth: Truth) -> None:
    """Write the simulation's true values now into `truth`."""
    plant = sim.plant
    truth.t_s = sim.t_s
    truth.shaft_torque_nm = plant.shaft_torque_nm()
    truth.shaft_twist_rad = plant.shaft_twist_rad
    nominal = plant.engine_torque_nominal_nm()
    truth.engine_torque_nominal_nm = nominal
    truth.engine_torque_net_nm = plant.c_true * nominal
    truth.c_true = plant.c_true
    truth.engine_clutch_state = plant.engine_clutch_state()
    truth.engine_clutch_torque_nm = plant.engine_clutch_torque_nm
    truth.gearbox_clutch_state = plant.gearbox_clutch_state()
    truth.gearbox_loss_nm = plant.gearbox_loss_nm


#: Columns of the truth CSV; each name ends in its unit (``_1`` for dimensionless).
TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s",
    "engine_speed_rad_s",
    "disc_speed_rad_s",
    "motor_speed_rad_s",
    "gearbox_output_speed_rad_s",
    "wheel_speed_rad_s",
    "vehicle_speed_m_s",
    "shaft_torque_nm",
    "shaft_twist_rad",
    "damper_twist_rad",
    "engine_torque_net_true_nm",
    "engine_torque_nominal_nm",
    "c_true_1",
    "motor_torque_nm",
    "engine_clutch_state_1",
    "engine_clutch_state_reported_1",
    "engine_clutch_torque_nm",
    "engine_clutch_capacity_nm",
    "gearbox_clutch_state_1",
    "gearbox_clutch_torque_nm",
    "gearbox_loss_nm",
    "gear_1",
    "gear_ratio_1",
    "shift_in_progress_1",
    "engine_running_1",
    "hybrid_mode_1",
    "brake_torque_nm",
    "grade_rad",
)


_TRUTH_FORMAT = (
    "%.3f,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%.9f,%.9f,%.6f,%.6f,%.6f,%.6f,%d,%d,%.6f,%.6f,%d,%.6f,%.6f,"
    "%d,%.4f,%d,%d,%d,%.3f,%.6f\n"
)


def truth_row(sim: Simulation) -> str:
    """The truth CSV line (with newline) for the simulation's state now, columns as TRUTH_COLUMNS."""
    p = sim.plant
    nominal = p.engine_torque_nominal_nm()
    return _TRUTH_FORMAT % (
        sim.t_s,
        p.engine_speed_rad_s,
        p.disc_speed_rad_s,
        p.motor_speed_rad_s,
        p.gearset_speed_rad_s,
        p.wheel_speed_rad_s,
        p.vehicle_speed_m_s(),
        p.shaft_torque_nm(),
        p.shaft_twist_rad,
        p.damper_twist_rad,
        p.c_true * nominal,
        nominal,
        p.c_true,
        p.motor_torque_nm,
        p.engine_clutch_state(),
        sim.supervisor.clutch_state_reported,
        p.engine_clutch_torque_nm,
        p.engine_clutch_capacity_nm,
        p.gearbox_clutch_state(),
        p.gearbox_clutch_torque_nm,
        p.gearbox_loss_nm,
        sim.tcu.gear,
        p.gear_ratio,
        sim.tcu.shift_in_progress,
        sim.ems.running,
        sim.supervisor.hybrid_mode,
        p.brake_torque_cmd_nm,
        p.grade_rad,
    )
