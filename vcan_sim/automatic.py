"""The conventional car's controller on the drive cycles: engine, lock-up clutch, shifts. Pure.

What `CycleSupervisor` is for the P2 hybrid, for an automatic gearbox behind a torque converter
(`vcan_sim.converter`; the plant's engine clutch is the lock-up clutch, its motor node the
turbine, no motor torque). The engine runs throughout; the driver (`SpeedDriver`) asks for a wheel
torque, which the engine delivers through the converter (divided by its torque ratio at the
current speed ratio) or, locked, directly; a negative wheel torque is the friction brakes' (the
engine at zero torque, its drag and the converter's coasting torque still act).

- **Shifts** on turbine speed (up above `UPSHIFT_RAD_S`, down below `DOWNSHIFT_RAD_S`), always
  with the lock-up clutch open: a shift waits for its release. The transmission controller's
  sequence (`ecus.Tcu`: release, synchronise, engage) runs with the engine at zero torque while
  the gearbox clutch opens and on speed control to the new gear's turbine speed (with the
  converter's slip) while it synchronises.
- **Lock-up** in gear `LOCKUP_MIN_GEAR` and above, with the turbine above `LOCKUP_ON_RAD_S`, the
  driver asking for traction and no shift for `LOCKUP_DELAY_S`: the `lockup` scenario's
  slip-controlled engagement and release (`vcan_sim.lockup.LockupClutch`); released below
  `LOCKUP_OFF_RAD_S`, when the driver brakes or lifts for `LIFT_RELEASE_S`, or for a shift.
- **Standstill**: the brakes hold the car, first gear, the engine idling (the converter creeps).

The gearbox controller reports the lock-up state as the `lockup` scenario does
(`reported_clutch_state`, after `LOCK_DEBOUNCE_S`). All take the control period dt (s) and the
time t (s) as arguments.
"""

from __future__ import annotations

from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN
from vcan_sim import ecus, engine_map
from vcan_sim.converter import fluid_torques
from vcan_sim.driver import SpeedDriver
from vcan_sim.lockup import LU_OPEN, LockupClutch
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.plant import Plant
from vcan_sim.supervisor import SpeedReference, reported_clutch_state


class AutomaticCycleSupervisor:
    """Engine torque, lock-up clutch and shift schedule of a conventional car on a drive cycle
    (module docstring).

    Attributes for the bus (TCU_1.LockupState): `clutch_state_reported`; `clutch_capacity_cmd_nm`
    (N·m) and `hybrid_mode` (always 0) for the truth file.
    """

    UPSHIFT_RAD_S = 2300.0 / RPM_PER_RAD_S
    DOWNSHIFT_RAD_S = 1250.0 / RPM_PER_RAD_S
    LOCKUP_MIN_GEAR = 2
    LOCKUP_ON_RAD_S = 1300.0 / RPM_PER_RAD_S
    LOCKUP_OFF_RAD_S = 1050.0 / RPM_PER_RAD_S
    LOCKUP_DELAY_S = 1.0
    LIFT_RELEASE_S = 1.5
    LOCK_DEBOUNCE_S = 0.03
    HOLD_BRAKE_NM = 1500.0
    #: While a shift synchronises, the engine's speed target is the new gear's turbine speed plus
    #: this (the converter's slip at light load), rad/s.
    SYNC_SLIP_RAD_S = 30.0
    FULL_LOAD_FRACTION = 0.95
    #: Below idle speed with the lock-up open, a request under this is left to the idle
    #: controller, which keeps the engine turning while the car crawls, N·m.
    CRAWL_TORQUE_NM = 5.0

    def __init__(self, plant: Plant, ems: ecus.EngineEcu, tcu: ecus.Tcu, reference: SpeedReference) -> None:
        if plant.params.converter is None:
            raise ValueError(
                "an automatic gearbox needs a torque converter (a conventional car's parameters)"
            )
        self.plant = plant
        self.ems = ems
        self.tcu = tcu
        self.reference = reference
        self.driver = SpeedDriver(plant)
        self.clutch = LockupClutch(plant.params.engine_clutch_capacity_max_nm)
        self.clutch_capacity_cmd_nm = 0.0
        self.clutch_state_reported = CLUTCH_OPEN
        self.hybrid_mode = 0
        self._locked_time_s = 0.0
        self._traction_s = 0.0  # how long the driver has asked for traction without a shift
        self._lift_s = 0.0  # how long the driver has asked for none
        ems.run_request = True
        ems.mode = ecus.MODE_IDLE

    def _torque_ratio(self) -> float:
        """The converter's torque ratio at the current speeds (1 when locked or coasting)."""
        plant = self.plant
        converter = plant.params.converter
        assert converter is not None
        pump, turbine = fluid_torques(converter, plant.engine_speed_rad_s, plant.motor_speed_rad_s)
        return turbine / pump if pump > 1e-6 else 1.0

    def update(self, t_s: float, dt_s: float) -> None:
        """One control period at time `t_s` (s) of length `dt_s` (s)."""
        plant = self.plant
        p = plant.params
        tcu = self.tcu
        ems = self.ems
        v = plant.vehicle_speed_m_s()
        wt = plant.motor_speed_rad_s  # the turbine
        v_ref, a_ref = self.reference(t_s)
        wheel_nm = self.driver.update(dt_s, v_ref, a_ref, v, tcu.shift_in_progress)
        standstill = v_ref < 0.05 and v < 0.5
        k = p.final_drive_ratio * plant.gear_ratio
        input_nm = wheel_nm / k
        traction = input_nm > 0.0 and not standstill
        self._traction_s = self._traction_s + dt_s if traction and not tcu.shift_in_progress else 0.0
        self._lift_s = 0.0 if traction else self._lift_s + dt_s
        # shift schedule on turbine speed, with the lock-up clutch open
        wanted = tcu.gear
        if not tcu.shift_in_progress:
            if wt > self.UPSHIFT_RAD_S and tcu.gear < len(p.gear_ratios):
                wanted = tcu.gear + 1
            elif wt < self.DOWNSHIFT_RAD_S and tcu.gear > 1:
                wanted = tcu.gear - 1
            if standstill and tcu.gear != 1:
                wanted = 1
        shift_wanted = wanted != tcu.gear
        # lock-up clutch
        clutch = self.clutch
        clutch.tick(dt_s)
        release = (
            shift_wanted
            or tcu.shift_in_progress
            or wt < self.LOCKUP_OFF_RAD_S
            or self._lift_s >= self.LIFT_RELEASE_S
            or (not traction and wheel_nm < 0.0)
        )
        if release:
            clutch.release()
        clutch.update(
            input_nm,
            self.clutch_state_reported == CLUTCH_LOCKED,
            plant.engine_clutch_locked,
            lambda: (
                not release
                and tcu.gear >= self.LOCKUP_MIN_GEAR
                and wt > self.LOCKUP_ON_RAD_S
                and self._traction_s >= self.LOCKUP_DELAY_S
            ),
        )
        self.clutch_capacity_cmd_nm = clutch.capacity_cmd_nm
        if shift_wanted and clutch.phase == LU_OPEN and not plant.engine_clutch_locked:
            tcu.request_gear(wanted)
        # engine: idle at standstill, zero torque while the gearbox clutch opens, speed control to
        # the new gear while it synchronises, else the driver's torque through the converter
        brake_nm = -wheel_nm if wheel_nm < 0.0 else 0.0
        if standstill:
            ems.mode = ecus.MODE_IDLE
            brake_nm = max(brake_nm, self.HOLD_BRAKE_NM)
        elif tcu.phase == ecus.SHIFT_RELEASE:
            ems.mode = ecus.MODE_TORQUE
            ems.torque_request_nm = 0.0
        elif tcu.phase == ecus.SHIFT_SYNC:
            ems.mode = ecus.MODE_SPEED
            idle = p.engine.idle_speed_rad_s
            target = tcu.sync_target_rad_s + self.SYNC_SLIP_RAD_S
            ems.speed_target_rad_s = target if target > idle else idle
        else:
            ems.mode = ecus.MODE_TORQUE
            locked = plant.engine_clutch_locked
            request = input_nm if locked else input_nm / self._torque_ratio()
            full = self.FULL_LOAD_FRACTION * engine_map.max_net_nm(p.engine, plant.engine_speed_rad_s)
            request = 0.0 if request < 0.0 else full if request > full else request
            if (
                not locked
                and plant.engine_speed_rad_s < p.engine.idle_speed_rad_s
                and request < self.CRAWL_TORQUE_NM
            ):
                ems.mode = ecus.MODE_IDLE  # crawling: the idle controller keeps the engine turning
            ems.torque_request_nm = request
        ems.run_request = True
        plant.engine_clutch_capacity_cmd_nm = self.clutch_capacity_cmd_nm
        plant.motor_torque_cmd_nm = 0.0
        plant.brake_torque_cmd_nm = brake_nm if brake_nm < p.brake_torque_max_nm else p.brake_torque_max_nm
        self._report(dt_s)

    def _report(self, dt_s: float) -> None:
        plant = self.plant
        self._locked_time_s = self._locked_time_s + dt_s if plant.engine_clutch_locked else 0.0
        self.clutch_state_reported = reported_clutch_state(plant, self._locked_time_s, self.LOCK_DEBOUNCE_S)
