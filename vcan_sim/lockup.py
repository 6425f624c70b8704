"""The conventional car's controller for the `lockup` scenario: lock-up clutch and engine torque. Pure.

What `PaperSupervisor` is for the P2 hybrid, for an automatic gearbox behind a torque converter
(`vcan_sim.converter`; the plant's engine clutch is the lock-up clutch). Third gear and the gearbox
clutch stay engaged throughout; the engine alone drives, its torque request is the driver's
(`SpeedDriver`, holding 50 km/h) plus, while locked, the paper's excitation about its mean. The
lock-up clutch is released at `RELEASE_FIRST_S` (converter drive) and engaged three times, from
`STARTS_S`, each for `LOCKED_S` locked:

- ENGAGE: a slip-controlled engagement, the capacity ramping up to the engine's torque plus
  `LockupClutch.SLIP_MARGIN_NM` until the slip crosses zero and the plant locks;
- LOCKED: full capacity, the excitation on;
- RELEASE: the capacity ramps to 0 and the converter takes the torque again.

`LockupClutch` runs those phases; the drive cycles' controller (`vcan_sim.automatic`) runs the
same one.

The gearbox controller reports the lock-up state as the HCU does the engine clutch's: LOCKED after
`LOCK_DEBOUNCE_S` of lock, SLIPPING while it has capacity, else OPEN (`clutch_state_reported`).
All take the control period dt (s) and the time t (s) as arguments.
"""

from __future__ import annotations

from collections.abc import Callable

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


class LockupClutch:
    """The lock-up clutch's capacity command through its phases, as both conventional controllers
    run it (this scenario's and the drive cycles', `vcan_sim.automatic`).

    OPEN: no capacity; `update`'s `engage` predicate, asked while open, starts an ENGAGE: the
    capacity ramps over `ENGAGE_RAMP_S` to the transmitted torque plus `SLIP_MARGIN_NM` until the
    gearbox controller reports the lock; LOCKED: from there to full capacity over `LOCKUP_RAMP_S`;
    RELEASE (`release()`, from ENGAGE or LOCKED): to zero over `RELEASE_S`, then OPEN once the
    plant has unlocked. Times in s, torques in N·m.
    """

    ENGAGE_RAMP_S = 0.6
    SLIP_MARGIN_NM = 15.0
    LOCKUP_RAMP_S = 0.3
    RELEASE_S = 0.4

    def __init__(self, capacity_max_nm: float, locked: bool = False) -> None:
        self.capacity_max_nm = capacity_max_nm
        self.phase = LU_LOCKED if locked else LU_OPEN
        self.phase_time_s = 0.0
        self.capacity_cmd_nm = capacity_max_nm if locked else 0.0
        self._from_nm = self.capacity_cmd_nm
        self._tau = 0.0

    def _enter(self, phase: int) -> None:
        self.phase = phase
        self.phase_time_s = 0.0
        self._tau = 0.0

    def tick(self, dt_s: float) -> None:
        """Start a control period of `dt_s` (s): the phase's clock advances."""
        self.phase_time_s += dt_s
        self._tau = self.phase_time_s

    def release(self) -> None:
        """Release from ENGAGE or LOCKED (a ramp down from the present capacity)."""
        if self.phase in (LU_ENGAGE, LU_LOCKED):
            self._from_nm = self.capacity_cmd_nm
            self._enter(LU_RELEASE)

    def update(
        self, torque_nm: float, reported_locked: bool, plant_locked: bool, engage: Callable[[], bool]
    ) -> bool:
        """The period's capacity command (`capacity_cmd_nm`) for a transmitted torque `torque_nm`;
        True when the clutch locked in this period (it enters LOCKED)."""
        tau = self._tau
        if self.phase == LU_RELEASE:
            x = tau / self.RELEASE_S
            self.capacity_cmd_nm = self._from_nm * (1.0 - x) if x < 1.0 else 0.0
            if x >= 1.0 and not plant_locked:
                self._enter(LU_OPEN)
        if self.phase == LU_OPEN:
            self.capacity_cmd_nm = 0.0
            if engage():
                self._enter(LU_ENGAGE)
        locked_now = False
        if self.phase == LU_ENGAGE:
            x = self._tau / self.ENGAGE_RAMP_S
            target = max(torque_nm, 0.0) + self.SLIP_MARGIN_NM
            self.capacity_cmd_nm = target * (x if x < 1.0 else 1.0)
            if reported_locked:
                self._from_nm = self.capacity_cmd_nm
                self._enter(LU_LOCKED)
                locked_now = True
        if self.phase == LU_LOCKED:
            x = self._tau / self.LOCKUP_RAMP_S
            start = self._from_nm
            self.capacity_cmd_nm = start + (self.capacity_max_nm - start) * (x if x < 1.0 else 1.0)
        return locked_now


class LockupSupervisor:
    """Engine torque and lock-up clutch for the `lockup` scenario (module docstring).

    Attributes for the bus (TCU_1.LockupState): `clutch_state_reported`; `clutch_capacity_cmd_nm`
    (N·m) and `hybrid_mode` (always 0: there is no hybrid mode) for the truth file.
    """

    RELEASE_FIRST_S = 0.5
    STARTS_S = (2.0, 21.0, 40.0)
    LOCKED_S = 11.0
    LOCK_DEBOUNCE_S = 0.03

    def __init__(self, plant: Plant, ems: ecus.EngineEcu, tcu: ecus.Tcu, reference: SpeedReference) -> None:
        self.plant = plant
        self.ems = ems
        self.tcu = tcu
        self.reference = reference
        self.driver = SpeedDriver(plant)
        self.clutch = LockupClutch(plant.params.engine_clutch_capacity_max_nm, locked=True)
        self.period = -1
        self._next = 0
        self.clutch_capacity_cmd_nm = self.clutch.capacity_cmd_nm
        self.clutch_state_reported = CLUTCH_LOCKED
        self.hybrid_mode = 0
        self._locked_time_s = self.LOCK_DEBOUNCE_S
        self.locked_time_s = 0.0
        ems.run_request = True
        ems.mode = ecus.MODE_TORQUE

    @property
    def phase(self) -> int:
        """The lock-up clutch's phase (LU_*)."""
        return self.clutch.phase

    def _report(self, dt_s: float) -> None:
        plant = self.plant
        self._locked_time_s = self._locked_time_s + dt_s if plant.engine_clutch_locked else 0.0
        self.clutch_state_reported = reported_clutch_state(plant, self._locked_time_s, self.LOCK_DEBOUNCE_S)

    def _start_due(self, t_s: float) -> bool:
        """Whether the next engagement is due at `t_s` (s); it then counts as started."""
        if self._next < len(self.STARTS_S) and t_s >= self.STARTS_S[self._next] - self.clutch.ENGAGE_RAMP_S:
            self.period = self._next
            self._next += 1
            return True
        return False

    def update(self, t_s: float, dt_s: float) -> None:
        """One control period at time `t_s` (s) of length `dt_s` (s)."""
        plant = self.plant
        clutch = self.clutch
        clutch.tick(dt_s)
        v_ref, a_ref = self.reference(t_s)
        wheel_nm = self.driver.update(dt_s, v_ref, a_ref, plant.vehicle_speed_m_s(), False)
        engine_nm = wheel_nm / (plant.params.final_drive_ratio * plant.gear_ratio)
        if clutch.phase == LU_LOCKED and (
            (self.period < 0 and t_s >= self.RELEASE_FIRST_S)
            or (self.period >= 0 and self.locked_time_s >= self.LOCKED_S)
        ):
            clutch.release()
        if clutch.update(
            engine_nm,
            self.clutch_state_reported == CLUTCH_LOCKED,
            plant.engine_clutch_locked,
            lambda: self._start_due(t_s),
        ):
            self.locked_time_s = 0.0
        if clutch.phase == LU_LOCKED:
            if self.period >= 0:
                self.locked_time_s += dt_s
                engine_nm += paper_excitation_nm(self.period, self.locked_time_s) - _EXCITATION_MEAN_NM
            else:
                clutch.capacity_cmd_nm = clutch.capacity_max_nm
        self.clutch_capacity_cmd_nm = clutch.capacity_cmd_nm
        plant.engine_clutch_capacity_cmd_nm = self.clutch_capacity_cmd_nm
        plant.motor_torque_cmd_nm = 0.0
        plant.brake_torque_cmd_nm = 0.0
        self.ems.run_request = True
        self.ems.mode = ecus.MODE_TORQUE
        self.ems.torque_request_nm = engine_nm
        self._report(dt_s)
