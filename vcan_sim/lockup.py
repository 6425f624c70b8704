"""The conventional car's controller for the `lockup` scenario: lock-up clutch and engine torque. Pure.

What `PaperSupervisor` is for the P2 hybrid, for an automatic gearbox behind a torque converter
(`vcan_sim.converter`; the plant's engine clutch is the lock-up clutch). Third gear and the gearbox
clutch stay engaged throughout; the engine alone drives, its torque request is the driver's
(`SpeedDriver`, holding 50 km/h) plus, while locked, the paper's excitation about its mean. The
lock-up clutch is released at `RELEASE_FIRST_S` (converter drive) and engaged three times, from
`STARTS_S`, each for `LOCKED_S` locked:

- ENGAGE: a slip-controlled engagement, the capacity ramping up to the engine's torque plus
  `SLIP_MARGIN_NM` until the slip crosses zero and the plant locks;
- LOCKED: full capacity, the excitation on;
- RELEASE: the capacity ramps to 0 and the converter takes the torque again.

The gearbox controller reports the lock-up state as the HCU does the engine clutch's: LOCKED after
`LOCK_DEBOUNCE_S` of lock, SLIPPING while it has capacity, else OPEN (`clutch_state_reported`).
All take the control period dt (s) and the time t (s) as arguments.
"""

from __future__ import annotations

from firmware_py.measurement import CLUTCH_LOCKED
from vcan_sim import ecus
from vcan_sim.driver import SpeedDriver
from vcan_sim.plant import Plant
from vcan_sim.supervisor import SpeedReference, paper_excitation_nm, reported_clutch_state

# Lock-up phases.
LU_LOCKED = 0
LU_RELEASE = 1
LU_OPEN = 2
LU_ENGAGE = 3

#: The paper excitation's mean, N·m: the part of it the driver's request already holds.
_EXCITATION_MEAN_NM = 50.0


class LockupSupervisor:
    """Engine torque and lock-up clutch for the `lockup` scenario (module docstring).

    Attributes for the bus (TCU_1.LockupState): `clutch_state_reported`; `clutch_capacity_cmd_nm`
    (N·m) and `hybrid_mode` (always 0: there is no hybrid mode) for the truth file.
    """

    RELEASE_FIRST_S = 0.5
    STARTS_S = (2.0, 21.0, 40.0)
    LOCKED_S = 11.0
    ENGAGE_RAMP_S = 0.6
    SLIP_MARGIN_NM = 15.0
    LOCKUP_RAMP_S = 0.3
    RELEASE_S = 0.4
    LOCK_DEBOUNCE_S = 0.03

    def __init__(self, plant: Plant, ems: ecus.EngineEcu, tcu: ecus.Tcu, reference: SpeedReference) -> None:
        self.plant = plant
        self.ems = ems
        self.tcu = tcu
        self.reference = reference
        self.driver = SpeedDriver(plant)
        self.phase = LU_LOCKED
        self.phase_time_s = 0.0
        self.period = -1
        self._next = 0
        self._cap_max = plant.params.engine_clutch_capacity_max_nm
        self._release_from_nm = self._cap_max
        self.clutch_capacity_cmd_nm = self._cap_max
        self.clutch_state_reported = CLUTCH_LOCKED
        self.hybrid_mode = 0
        self._locked_time_s = self.LOCK_DEBOUNCE_S
        self.locked_time_s = 0.0
        ems.run_request = True
        ems.mode = ecus.MODE_TORQUE

    def _enter(self, phase: int) -> None:
        self.phase = phase
        self.phase_time_s = 0.0

    def _report(self, dt_s: float) -> None:
        plant = self.plant
        self._locked_time_s = self._locked_time_s + dt_s if plant.engine_clutch_locked else 0.0
        self.clutch_state_reported = reported_clutch_state(plant, self._locked_time_s, self.LOCK_DEBOUNCE_S)

    def update(self, t_s: float, dt_s: float) -> None:
        """One control period at time `t_s` (s) of length `dt_s` (s)."""
        plant = self.plant
        self.phase_time_s += dt_s
        tau = self.phase_time_s
        v_ref, a_ref = self.reference(t_s)
        wheel_nm = self.driver.update(dt_s, v_ref, a_ref, plant.vehicle_speed_m_s(), False)
        engine_nm = wheel_nm / (plant.params.final_drive_ratio * plant.gear_ratio)
        if self.phase == LU_LOCKED and (
            (self.period < 0 and t_s >= self.RELEASE_FIRST_S)
            or (self.period >= 0 and self.locked_time_s >= self.LOCKED_S)
        ):
            self._release_from_nm = self.clutch_capacity_cmd_nm
            self._enter(LU_RELEASE)
            tau = 0.0
        if self.phase == LU_RELEASE:
            x = tau / self.RELEASE_S
            self.clutch_capacity_cmd_nm = self._release_from_nm * (1.0 - x) if x < 1.0 else 0.0
            if x >= 1.0 and not plant.engine_clutch_locked:
                self._enter(LU_OPEN)
        if self.phase == LU_OPEN:
            self.clutch_capacity_cmd_nm = 0.0
            if self._next < len(self.STARTS_S) and t_s >= self.STARTS_S[self._next] - self.ENGAGE_RAMP_S:
                self.period = self._next
                self._next += 1
                self._enter(LU_ENGAGE)
                tau = 0.0
        if self.phase == LU_ENGAGE:
            x = tau / self.ENGAGE_RAMP_S
            target = max(engine_nm, 0.0) + self.SLIP_MARGIN_NM
            self.clutch_capacity_cmd_nm = target * (x if x < 1.0 else 1.0)
            if self.clutch_state_reported == CLUTCH_LOCKED:
                self._enter(LU_LOCKED)
                self.locked_time_s = 0.0
                self._release_from_nm = self.clutch_capacity_cmd_nm
                tau = 0.0
        if self.phase == LU_LOCKED:
            if self.period >= 0:
                self.locked_time_s += dt_s
                x = tau / self.LOCKUP_RAMP_S
                start = self._release_from_nm
                self.clutch_capacity_cmd_nm = start + (self._cap_max - start) * (x if x < 1.0 else 1.0)
                engine_nm += paper_excitation_nm(self.period, self.locked_time_s) - _EXCITATION_MEAN_NM
            else:
                self.clutch_capacity_cmd_nm = self._cap_max
        plant.engine_clutch_capacity_cmd_nm = self.clutch_capacity_cmd_nm
        plant.motor_torque_cmd_nm = 0.0
        plant.brake_torque_cmd_nm = 0.0
        self.ems.run_request = True
        self.ems.mode = ecus.MODE_TORQUE
        self.ems.torque_request_nm = engine_nm
        self._report(dt_s)
