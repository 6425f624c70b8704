"""The hybrid supervisor (HCU): engine start, clutch engagement, torque split, mode strategy. Pure numerics.

`EngineClutchSequencer` runs one engagement: start the engine (ISG cranking, then idle), bring it to
the motor's speed by slipping the engine clutch under a capacity command, lock, raise the capacity to
full, and later release and stop. The strategies decide when:

- `PaperSupervisor`: the paper's case. One gear, gearbox clutch locked throughout, the motor holds the
  speed, three engagements each locked for about 12 s with the engine torque varied by sines, steps
  and a chirp. Variants: no engagement at all (`ev-only`) and engagements that slip but never lock
  (`slip-only`).
- `CycleSupervisor`: drive cycles. EV below a power and speed threshold, engine on above, a shift
  schedule on motor speed, regenerative braking blended with the friction brakes.

All take the control period dt (s) and the time t (s) as arguments.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN, CLUTCH_SLIPPING
from vcan_sim import ecus, engine_map
from vcan_sim.driver import SpeedDriver
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.plant import Plant

# Sequencer phases.
SEQ_OFF = 0
SEQ_START = 1
SEQ_SYNC = 2
SEQ_LOCKUP = 3
SEQ_LOCKED = 4
SEQ_RELEASE = 5
SEQ_STOP = 6

# DBC HCU_1.HybridMode.
MODE_EV = 0
MODE_HEV = 1
MODE_ENGINE_CHARGE = 2
MODE_REGEN = 3
MODE_ENGINE_START = 4

#: A reference speed profile: t (s) -> (speed m/s, acceleration m/s²).
SpeedReference = Callable[[float], tuple[float, float]]


def _ramp(x: float) -> float:
    return 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else x


def reported_clutch_state(plant: Plant, locked_time_s: float, debounce_s: float) -> int:
    """The engine clutch's (or lock-up clutch's) state as its controller reports it: LOCKED once the
    lock has lasted `debounce_s` (s; `locked_time_s` so far), SLIPPING while it is locked for less or
    has capacity, else OPEN."""
    if locked_time_s >= debounce_s:
        return CLUTCH_LOCKED
    if plant.engine_clutch_locked or plant.engine_clutch_capacity_nm >= plant.params.lock_capacity_min_nm:
        return CLUTCH_SLIPPING
    return CLUTCH_OPEN


class EngineClutchSequencer:
    """One engine-clutch engagement and release, driving the engine ECU and the capacity command.

    The strategy calls `engage()` / `release()` and, while LOCKUP or LOCKED, sets `locked_torque_nm`
    (nominal net torque wanted from the engine, N·m). With `hold_slip` the SYNC phase never locks: the
    engine is speed-controlled `slip_offset_rad_s` above the motor and the capacity follows
    `slip_capacity_nm`.
    """

    SYNC_CAPACITY_NM = 30.0
    SYNC_TORQUE_NM = 20.0
    SYNC_RAMP_S = 0.2
    SYNC_TIMEOUT_S = 3.0
    LOCKUP_S = 0.3
    TORQUE_RAMP_S = 0.5
    RELEASE_TORQUE_S = 0.4
    RELEASE_CAPACITY_S = 0.3
    STOPPED_SPEED_RAD_S = 10.0

    def __init__(self, plant: Plant, ems: ecus.EngineEcu) -> None:
        self._plant = plant
        self._ems = ems
        self._cap_max = plant.params.engine_clutch_capacity_max_nm
        self.phase = SEQ_OFF
        self.phase_time_s = 0.0
        self.locked_time_s = 0.0
        self.capacity_cmd_nm = 0.0
        self.engine_request_nm = 0.0
        self.locked_torque_nm = 0.0
        self.hold_slip = False
        self.slip_offset_rad_s = 300.0 / RPM_PER_RAD_S
        self.slip_capacity_nm = 20.0
        #: Time the clutch has been slipping under `hold_slip`, s.
        self.slip_time_s = 0.0
        self._release_from_nm = 0.0
        self._release_cap_from_nm = 0.0

    @property
    def engine_on(self) -> bool:
        """True from the start request to the end of the release."""
        return self.phase not in (SEQ_OFF, SEQ_STOP)

    def _enter(self, phase: int) -> None:
        self.phase = phase
        self.phase_time_s = 0.0
        self.slip_time_s = 0.0

    def engage(self) -> None:
        """Start the engine and engage (from OFF or STOP; ignored otherwise)."""
        if self.phase in (SEQ_OFF, SEQ_STOP):
            self._enter(SEQ_START)

    def release(self) -> None:
        """Take the engine torque off, open the clutch, stop the engine."""
        if self.phase in (SEQ_START, SEQ_SYNC, SEQ_LOCKUP, SEQ_LOCKED):
            self._release_from_nm = self.engine_request_nm if self._ems.mode == ecus.MODE_TORQUE else 0.0
            self._release_cap_from_nm = self.capacity_cmd_nm
            self._enter(SEQ_RELEASE)

    def update(self, dt_s: float, locked_reported: bool) -> None:
        """Advance one control period; `locked_reported` is the HCU's (debounced) lock flag."""
        self.phase_time_s += dt_s
        ems = self._ems
        plant = self._plant
        tau = self.phase_time_s
        if self.phase == SEQ_START:
            ems.run_request = True
            ems.mode = ecus.MODE_IDLE
            self.capacity_cmd_nm = 0.0
            if ems.running and plant.engine_speed_rad_s >= 0.9 * plant.params.engine.idle_speed_rad_s:
                self._enter(SEQ_SYNC)
                tau = 0.0
        if self.phase == SEQ_SYNC:
            if self.hold_slip:
                # run the engine up above the motor with the clutch open, then slip it: never a zero crossing
                ems.mode = ecus.MODE_SPEED
                ems.speed_target_rad_s = plant.motor_speed_rad_s + self.slip_offset_rad_s
                if self.slip_time_s > 0.0 or plant.engine_speed_rad_s > (
                    plant.motor_speed_rad_s + 0.5 * self.slip_offset_rad_s
                ):
                    self.slip_time_s += dt_s
                self.capacity_cmd_nm = self.slip_capacity_nm * _ramp(self.slip_time_s / self.SYNC_RAMP_S)
            else:
                ems.mode = ecus.MODE_TORQUE
                self.engine_request_nm = self.SYNC_TORQUE_NM
                self.capacity_cmd_nm = self.SYNC_CAPACITY_NM * _ramp(tau / self.SYNC_RAMP_S)
                if locked_reported:
                    self._enter(SEQ_LOCKUP)
                    tau = 0.0
                elif tau >= self.SYNC_TIMEOUT_S:
                    self.release()
        if self.phase == SEQ_LOCKUP:
            x = _ramp(tau / self.LOCKUP_S)
            self.capacity_cmd_nm = self.SYNC_CAPACITY_NM + (self._cap_max - self.SYNC_CAPACITY_NM) * x
            y = _ramp(tau / self.TORQUE_RAMP_S)
            self.engine_request_nm = self.SYNC_TORQUE_NM + (self.locked_torque_nm - self.SYNC_TORQUE_NM) * y
            ems.mode = ecus.MODE_TORQUE
            if tau >= max(self.LOCKUP_S, self.TORQUE_RAMP_S):
                self._enter(SEQ_LOCKED)
                self.locked_time_s = 0.0
        elif self.phase == SEQ_LOCKED:
            self.locked_time_s += dt_s
            self.capacity_cmd_nm = self._cap_max
            self.engine_request_nm = self.locked_torque_nm
            ems.mode = ecus.MODE_TORQUE
        if self.phase == SEQ_RELEASE and self.hold_slip:
            # open the slipping clutch first, the engine still speed-controlled above the motor
            ems.mode = ecus.MODE_SPEED
            ems.speed_target_rad_s = plant.motor_speed_rad_s + self.slip_offset_rad_s
            y = _ramp(tau / self.RELEASE_CAPACITY_S)
            self.capacity_cmd_nm = self._release_cap_from_nm * (1.0 - y)
            if y >= 1.0 and not plant.engine_clutch_locked:
                self._enter(SEQ_STOP)
        elif self.phase == SEQ_RELEASE:
            x = _ramp(tau / self.RELEASE_TORQUE_S)
            ems.mode = ecus.MODE_TORQUE
            self.engine_request_nm = self._release_from_nm * (1.0 - x)
            y = _ramp((tau - self.RELEASE_TORQUE_S) / self.RELEASE_CAPACITY_S)
            self.capacity_cmd_nm = self._release_cap_from_nm * (1.0 - y)
            if y >= 1.0 and not plant.engine_clutch_locked:
                self._enter(SEQ_STOP)
        if self.phase == SEQ_STOP:
            ems.run_request = False
            self.capacity_cmd_nm = 0.0
            if plant.engine_speed_rad_s < self.STOPPED_SPEED_RAD_S:
                self._enter(SEQ_OFF)
        if self.phase == SEQ_OFF:
            ems.run_request = False
            self.capacity_cmd_nm = 0.0
        ems.torque_request_nm = self.engine_request_nm
        plant.engine_clutch_capacity_cmd_nm = self.capacity_cmd_nm


class HybridSupervisor:
    """What every strategy shares: the HCU's clutch-state report, the hybrid mode, the torque split.

    Attributes for the bus (HCU_1): `clutch_state_reported` (OPEN/SLIPPING/LOCKED), `hybrid_mode`,
    `clutch_capacity_cmd_nm` (N·m). The lock is reported after it has lasted `LOCK_DEBOUNCE_S`; its
    loss is reported at once.
    """

    LOCK_DEBOUNCE_S = 0.03

    def __init__(self, plant: Plant, ems: ecus.EngineEcu, tcu: ecus.Tcu, reference: SpeedReference) -> None:
        self.plant = plant
        self.ems = ems
        self.tcu = tcu
        self.reference = reference
        self.driver = SpeedDriver(plant)
        self.sequencer = EngineClutchSequencer(plant, ems)
        self.clutch_state_reported = CLUTCH_OPEN
        self.hybrid_mode = MODE_EV
        self.clutch_capacity_cmd_nm = 0.0
        self._locked_time_s = 0.0
        #: Fraction of the engine's reported torque the motor takes off while the clutch is locked.
        self.engine_feedforward = 1.0

    def _report_clutch(self, dt_s: float) -> bool:
        plant = self.plant
        if plant.engine_clutch_locked:
            self._locked_time_s += dt_s
        else:
            self._locked_time_s = 0.0
        self.clutch_state_reported = reported_clutch_state(plant, self._locked_time_s, self.LOCK_DEBOUNCE_S)
        return self.clutch_state_reported == CLUTCH_LOCKED

    def _engine_reported_nm(self) -> float:
        """The engine ECU's nominal net torque as the HCU reads it, N·m."""
        return self.plant.engine_torque_nominal_nm() if self.ems.state != ecus.ENGINE_OFF else 0.0

    def _motor_command(self, input_torque_nm: float) -> float:
        """Motor torque that makes the gearbox input see `input_torque_nm`, N·m (before limiting).

        While locked the engine's reported torque is taken off (times `engine_feedforward`); while
        slipping, the clutch's commanded capacity in the direction of the slip.
        """
        plant = self.plant
        seq = self.sequencer
        if plant.engine_clutch_locked or seq.phase in (SEQ_LOCKUP, SEQ_LOCKED):
            return input_torque_nm - self.engine_feedforward * self._engine_reported_nm()
        slip = plant.engine_speed_rad_s - plant.motor_speed_rad_s
        clutch_nm = self.clutch_capacity_cmd_nm if slip > 0.0 else -self.clutch_capacity_cmd_nm
        return input_torque_nm - clutch_nm

    def _finish(self, dt_s: float, motor_nm: float, brake_nm: float) -> None:
        plant = self.plant
        p = plant.params
        plant.motor_torque_cmd_nm = ecus.limit_motor_torque(p, motor_nm, plant.motor_speed_rad_s)
        b = brake_nm if brake_nm > 0.0 else 0.0
        plant.brake_torque_cmd_nm = b if b < p.brake_torque_max_nm else p.brake_torque_max_nm
        self.clutch_capacity_cmd_nm = self.sequencer.capacity_cmd_nm
        seq = self.sequencer
        if seq.phase in (SEQ_START, SEQ_SYNC, SEQ_LOCKUP):
            self.hybrid_mode = MODE_ENGINE_START
        elif seq.phase in (SEQ_LOCKED, SEQ_RELEASE):
            self.hybrid_mode = MODE_ENGINE_CHARGE if plant.motor_torque_cmd_nm < 0.0 else MODE_HEV
        elif plant.motor_torque_cmd_nm < 0.0:
            self.hybrid_mode = MODE_REGEN
        else:
            self.hybrid_mode = MODE_EV

    def update(self, t_s: float, dt_s: float) -> None:
        """One control period at time `t_s` (s) of length `dt_s` (s)."""
        raise NotImplementedError


def paper_excitation_nm(period: int, tau_s: float) -> float:
    """Nominal engine net torque wanted `tau_s` (s) into locked period `period` (0, 1, 2), N·m.

    Period 0: sine of 20 N·m at 0.5 Hz, then steps to 70 and 30 N·m, then a 15 N·m sine at 1.2 Hz.
    Period 1: a staircase of 1.5 s steps between 30 and 80 N·m with a 5 N·m ripple at 0.8 Hz.
    Period 2: a chirp of 25 N·m from 0.2 Hz rising at 0.16 Hz/s about 50 N·m.
    """
    two_pi = 2.0 * math.pi
    if period == 0:
        if tau_s < 5.0:
            return 45.0 + 20.0 * math.sin(two_pi * 0.5 * tau_s)
        if tau_s < 7.0:
            return 70.0
        if tau_s < 9.0:
            return 30.0
        return 55.0 + 15.0 * math.sin(two_pi * 1.2 * (tau_s - 9.0))
    if period == 1:
        levels = (45.0, 75.0, 35.0, 80.0, 30.0, 60.0, 40.0, 70.0, 50.0)
        k = int(tau_s / 1.5)
        level = levels[k if k < len(levels) else len(levels) - 1]
        return level + 5.0 * math.sin(two_pi * 0.8 * tau_s)
    return 50.0 + 25.0 * math.sin(two_pi * (0.2 * tau_s + 0.08 * tau_s * tau_s))


class PaperSupervisor(HybridSupervisor):
    """The paper's scenario: third gear, motor drives, three engine-clutch engagements.

    `engagements` False: the engine never starts (`ev-only`). `hold_slip` True: each engagement slips
    for the locked period's length and never locks (`slip-only`).
    """

    STARTS_S = (2.0, 21.0, 40.0)
    LOCKED_S = 11.0
    FEEDFORWARD = 0.5

    def __init__(
        self,
        plant: Plant,
        ems: ecus.EngineEcu,
        tcu: ecus.Tcu,
        reference: SpeedReference,
        engagements: bool = True,
        hold_slip: bool = False,
    ) -> None:
        super().__init__(plant, ems, tcu, reference)
        self.engagements = engagements
        self.sequencer.hold_slip = hold_slip
        self.engine_feedforward = self.FEEDFORWARD
        self.period = -1
        self._next = 0

    def update(self, t_s: float, dt_s: float) -> None:
        plant = self.plant
        seq = self.sequencer
        v_ref, a_ref = self.reference(t_s)
        wheel_nm = self.driver.update(dt_s, v_ref, a_ref, plant.vehicle_speed_m_s(), False)
        if self.engagements:
            if seq.phase == SEQ_OFF and self._next < len(self.STARTS_S) and t_s >= self.STARTS_S[self._next]:
                self.period = self._next
                self._next += 1
                seq.engage()
            if seq.phase in (SEQ_LOCKUP, SEQ_LOCKED):
                tau = seq.locked_time_s if seq.phase == SEQ_LOCKED else 0.0
                seq.locked_torque_nm = paper_excitation_nm(self.period, tau)
                if seq.phase == SEQ_LOCKED and seq.locked_time_s >= self.LOCKED_S:
                    seq.release()
            elif seq.phase == SEQ_SYNC and seq.hold_slip:
                tau = seq.slip_time_s
                seq.slip_capacity_nm = 20.0 + 8.0 * math.sin(2.0 * math.pi * 0.4 * tau)
                if tau >= self.LOCKED_S + 1.0:
                    seq.release()
        locked = self._report_clutch(dt_s)
        seq.update(dt_s, locked)
        k = plant.params.final_drive_ratio * plant.gear_ratio
        self._finish(dt_s, self._motor_command(wheel_nm / k), 0.0)


class CycleSupervisor(HybridSupervisor):
    """Drive-cycle strategy: EV/engine mode with hysteresis, shift schedule, blended braking."""

    ENGINE_ON_POWER_W = 18000.0
    ENGINE_OFF_POWER_W = 6000.0
    EV_SPEED_MAX_M_S = 80.0 / 3.6
    ENGAGE_MIN_RAD_S = 1100.0 / RPM_PER_RAD_S
    STALL_GUARD_RAD_S = 1000.0 / RPM_PER_RAD_S
    UPSHIFT_RAD_S = 2300.0 / RPM_PER_RAD_S
    DOWNSHIFT_RAD_S = 1250.0 / RPM_PER_RAD_S
    OFF_DELAY_S = 2.0
    MIN_ON_S = 4.0
    MIN_OFF_S = 2.0
    BRAKE_RELEASE_S = 1.0
    CHARGE_NM = 10.0
    REGEN_FULL_M_S = 4.0
    REGEN_ZERO_M_S = 1.0
    HOLD_BRAKE_NM = 1500.0
    SYNC_GAIN_NM_S = 4.0

    def __init__(self, plant: Plant, ems: ecus.EngineEcu, tcu: ecus.Tcu, reference: SpeedReference) -> None:
        super().__init__(plant, ems, tcu, reference)
        self._off_wish_s = 0.0
        self._braking_s = 0.0
        self._on_s = 0.0
        self._off_s = self.MIN_OFF_S

    def update(self, t_s: float, dt_s: float) -> None:
        plant = self.plant
        p = plant.params
        tcu = self.tcu
        seq = self.sequencer
        v = plant.vehicle_speed_m_s()
        wm = plant.motor_speed_rad_s
        v_ref, a_ref = self.reference(t_s)
        wheel_nm = self.driver.update(dt_s, v_ref, a_ref, v, tcu.shift_in_progress)
        standstill = v_ref < 0.05 and v < 0.5
        # shift schedule on motor (= gearbox input) speed
        if not tcu.shift_in_progress and seq.phase in (SEQ_OFF, SEQ_LOCKED, SEQ_STOP):
            g = tcu.gear
            if wm > self.UPSHIFT_RAD_S and g < len(p.gear_ratios):
                tcu.request_gear(g + 1)
            elif wm < self.DOWNSHIFT_RAD_S and g > 1:
                tcu.request_gear(g - 1)
        # engine on/off with hysteresis and minimum times
        power_w = wheel_nm * plant.wheel_speed_rad_s
        k = p.final_drive_ratio * plant.gear_ratio
        input_nm = wheel_nm / k
        limit_nm = ecus.motor_torque_limit_nm(p, wm)
        want_on = power_w > self.ENGINE_ON_POWER_W or v > self.EV_SPEED_MAX_M_S or input_nm > 0.9 * limit_nm
        calm = power_w < self.ENGINE_OFF_POWER_W and v < self.EV_SPEED_MAX_M_S - 10.0 / 3.6
        self._braking_s = self._braking_s + dt_s if wheel_nm < 0.0 else 0.0
        if seq.engine_on:
            self._on_s += dt_s
            self._off_s = 0.0
            self._off_wish_s = self._off_wish_s + dt_s if calm else 0.0
            if seq.phase == SEQ_LOCKED and not tcu.shift_in_progress:
                if (
                    (self._off_wish_s >= self.OFF_DELAY_S and self._on_s >= self.MIN_ON_S)
                    or self._braking_s >= self.BRAKE_RELEASE_S
                    or wm < self.STALL_GUARD_RAD_S
                ):
                    seq.release()
            elif seq.phase in (SEQ_START, SEQ_SYNC) and (
                wm < 0.9 * self.ENGAGE_MIN_RAD_S or tcu.shift_in_progress
            ):
                seq.release()
        else:
            self._on_s = 0.0
            self._off_s += dt_s
            if (
                want_on
                and wm > self.ENGAGE_MIN_RAD_S
                and not tcu.shift_in_progress
                and self._off_s >= self.MIN_OFF_S
                and self._braking_s == 0.0
            ):
                seq.engage()
        # braking: regeneration first (fading out at low speed), friction brakes for the rest
        brake_nm = 0.0
        if input_nm < 0.0:
            blend = _ramp((v - self.REGEN_ZERO_M_S) / (self.REGEN_FULL_M_S - self.REGEN_ZERO_M_S))
            regen_nm = input_nm * blend
            if regen_nm < -0.9 * limit_nm:
                regen_nm = -0.9 * limit_nm
            brake_nm = (regen_nm - input_nm) * k
            input_nm = regen_nm
        if standstill:
            brake_nm = max(brake_nm, self.HOLD_BRAKE_NM)
            input_nm = 0.0
        # engine torque while locked: the demand plus a charging margin, within full load
        if seq.phase in (SEQ_LOCKUP, SEQ_LOCKED):
            if tcu.shift_in_progress or input_nm <= 0.0:
                seq.locked_torque_nm = 0.0
            else:
                full = 0.95 * engine_map.max_net_nm(p.engine, plant.engine_speed_rad_s)
                want = input_nm + self.CHARGE_NM
                seq.locked_torque_nm = want if want < full else full
        locked = self._report_clutch(dt_s)
        seq.update(dt_s, locked)
        # motor: torque split, or speed synchronisation during a shift
        if tcu.phase == ecus.SHIFT_RELEASE:
            motor_nm = self._motor_command(0.0)
        elif tcu.phase in (ecus.SHIFT_SYNC, ecus.SHIFT_ENGAGE):
            gain = self.SYNC_GAIN_NM_S if tcu.phase == ecus.SHIFT_SYNC else 0.5 * self.SYNC_GAIN_NM_S
            motor_nm = self._motor_command(gain * (tcu.sync_target_rad_s - wm))
        else:
            motor_nm = self._motor_command(input_nm)
        self._finish(dt_s, motor_nm, brake_nm)
