"""The engine, transmission and motor controllers as the plant's actuators see them. Pure numerics.

Each `update` takes the control period dt (s) and the plant, and writes the plant's commands. The
hybrid supervisor (`vcan_sim.supervisor`) sets their requests before.
"""

from __future__ import annotations

from vcan_sim import engine_map
from vcan_sim.params import RPM_PER_RAD_S, PlantParams
from vcan_sim.plant import Plant

# Engine ECU states.
ENGINE_OFF = 0
ENGINE_CRANK = 1
ENGINE_RUN = 2

# Engine ECU request modes while running.
MODE_IDLE = 0  #: speed control to the idle speed
MODE_SPEED = 1  #: speed control to `speed_target_rad_s`
MODE_TORQUE = 2  #: nominal net torque `torque_request_nm`

_STALL_SPEED_RAD_S = 300.0 / RPM_PER_RAD_S


class EngineEcu:
    """Start/stop, idle and speed control, and the torque request turned into a demand via the map.

    Requests (set by the supervisor): `run_request`, `mode`, `torque_request_nm` (nominal net torque,
    N·m, MODE_TORQUE), `speed_target_rad_s` (MODE_SPEED). The ECU knows only its nominal map, so the
    engine delivers C times what it was asked for.
    """

    #: Speed-controller gains: N·m per rad/s, N·m per rad.
    KP_NM_S = 1.5
    KI_NM = 6.0
    #: Largest rate of change of the speed setpoint, rad/s².
    SETPOINT_RATE_RAD_S2 = 300.0

    def __init__(self, params: PlantParams) -> None:
        self.engine = params.engine
        self.state = ENGINE_OFF
        self.run_request = False
        self.mode = MODE_IDLE
        self.torque_request_nm = 0.0
        self.speed_target_rad_s = self.engine.idle_speed_rad_s
        self._integral_nm = 0.0
        self._setpoint_rad_s = 0.0

    @property
    def running(self) -> bool:
        """True while fuelled (the DBC's EngRunning)."""
        return self.state == ENGINE_RUN

    def update(self, dt_s: float, plant: Plant) -> None:
        """Advance the start/stop logic and write fuel, demand and ISG commands to `plant`."""
        e = self.engine
        w = plant.engine_speed_rad_s
        if not self.run_request:
            self.state = ENGINE_OFF
        elif self.state == ENGINE_OFF:
            self.state = ENGINE_RUN if w >= e.fuel_on_speed_rad_s else ENGINE_CRANK
            self._integral_nm = 0.0
            self._setpoint_rad_s = w
        elif self.state == ENGINE_CRANK and w >= e.fuel_on_speed_rad_s:
            self.state = ENGINE_RUN
            self._setpoint_rad_s = w
        elif self.state == ENGINE_RUN and w < _STALL_SPEED_RAD_S:
            self.state = ENGINE_CRANK  # stalled: crank again
        if self.state == ENGINE_OFF:
            plant.fuel_on = False
            plant.demand_cmd = 0.0
            plant.isg_torque_nm = 0.0
            return
        if self.state == ENGINE_CRANK:
            plant.fuel_on = False
            plant.demand_cmd = 0.0
            plant.isg_torque_nm = e.isg_crank_torque_nm
            return
        plant.fuel_on = True
        plant.isg_torque_nm = 0.0
        if self.mode == MODE_TORQUE:
            net = self.torque_request_nm
            self._integral_nm = 0.0
        else:
            target = e.idle_speed_rad_s if self.mode == MODE_IDLE else self.speed_target_rad_s
            # the setpoint moves at a bounded rate, so a large step does not make the engine flare
            step = self.SETPOINT_RATE_RAD_S2 * dt_s
            sp = self._setpoint_rad_s
            sp = target if abs(target - sp) <= step else sp + (step if target > sp else -step)
            self._setpoint_rad_s = sp
            err = sp - w
            net = self.KP_NM_S * err + self._integral_nm
            full = engine_map.max_net_nm(e, w)
            floor = -engine_map.friction_nm(e, w)
            if floor < net < full or (net >= full and err < 0.0) or (net <= floor and err > 0.0):
                self._integral_nm += self.KI_NM * err * dt_s  # no wind-up against the map's limits
            net = self.KP_NM_S * err + self._integral_nm
        if self.mode == MODE_TORQUE:
            self._setpoint_rad_s = w
        plant.demand_cmd = engine_map.demand_for_net_nm(e, net, w, 0.0)


# Transmission controller shift phases.
SHIFT_NONE = 0
SHIFT_RELEASE = 1  #: gearbox-clutch capacity ramps down, torque taken off
SHIFT_SYNC = 2  #: clutch open, new ratio selected, input speed brought to the new gear's speed
SHIFT_ENGAGE = 3  #: clutch capacity ramps up until it locks


class Tcu:
    """Gear, shift sequence (torque interruption) and gearbox-clutch capacity command.

    The supervisor calls `request_gear`; `phase`, `sync_target_rad_s` (motor speed wanted during
    SHIFT_SYNC) and `shift_in_progress` tell it what the torque sources must do.
    """

    RELEASE_S = 0.15
    SYNC_TIMEOUT_S = 0.8
    SYNC_TOLERANCE_RAD_S = 20.0 / RPM_PER_RAD_S
    ENGAGE_S = 0.12
    ENGAGE_TIMEOUT_S = 1.0
    ENGAGE_FRACTION = 0.3
    MIN_INTERVAL_S = 1.5

    def __init__(self, params: PlantParams, gear: int) -> None:
        self.params = params
        self.gear = gear
        self.target_gear = gear
        self.phase = SHIFT_NONE
        self.sync_target_rad_s = 0.0
        self._phase_time_s = 0.0
        self._since_shift_s = self.MIN_INTERVAL_S
        self._cap_max = params.gearbox_clutch_capacity_max_nm

    @property
    def shift_in_progress(self) -> bool:
        """True from the start of the release to the lock of the gearbox clutch."""
        return self.phase != SHIFT_NONE

    def request_gear(self, gear: int) -> None:
        """Ask for `gear` (1..n); ignored during a shift or too soon after the last one."""
        if (
            self.phase == SHIFT_NONE
            and gear != self.gear
            and self._since_shift_s >= self.MIN_INTERVAL_S
            and 1 <= gear <= len(self.params.gear_ratios)
        ):
            self.target_gear = gear
            self.phase = SHIFT_RELEASE
            self._phase_time_s = 0.0

    def update(self, dt_s: float, plant: Plant) -> None:
        """Advance the shift sequence and write the gearbox-clutch capacity command and ratio."""
        self._phase_time_s += dt_s
        self._since_shift_s += dt_s
        cap = self._cap_max
        if self.phase == SHIFT_RELEASE:
            x = 1.0 - self._phase_time_s / self.RELEASE_S
            cap = self._cap_max * (x if x > 0.0 else 0.0)
            if x <= 0.0 and not plant.gearbox_clutch_locked:
                plant.set_gear(self.target_gear)
                self.gear = self.target_gear
                self.phase = SHIFT_SYNC
                self._phase_time_s = 0.0
                cap = 0.0
        if self.phase == SHIFT_SYNC:
            cap = 0.0
            self.sync_target_rad_s = plant.gearset_speed_rad_s * plant.gear_ratio
            err = plant.motor_speed_rad_s - self.sync_target_rad_s
            if abs(err) < self.SYNC_TOLERANCE_RAD_S or self._phase_time_s >= self.SYNC_TIMEOUT_S:
                self.phase = SHIFT_ENGAGE
                self._phase_time_s = 0.0
        if self.phase == SHIFT_ENGAGE:
            self.sync_target_rad_s = plant.gearset_speed_rad_s * plant.gear_ratio
            x = self._phase_time_s / self.ENGAGE_S
            cap = self._cap_max * self.ENGAGE_FRACTION * (x if x < 1.0 else 1.0)
            if plant.gearbox_clutch_locked or self._phase_time_s >= self.ENGAGE_TIMEOUT_S:
                self.phase = SHIFT_NONE
                self._since_shift_s = 0.0
                cap = self._cap_max
        plant.gearbox_clutch_capacity_cmd_nm = cap


def motor_torque_limit_nm(params: PlantParams, motor_speed_rad_s: float) -> float:
    """The motor's torque limit at `motor_speed_rad_s`: min(T_max, P_max / |ω|), N·m."""
    w = abs(motor_speed_rad_s)
    t_max = params.motor_torque_max_nm
    if w * t_max > params.motor_power_max_w:
        return params.motor_power_max_w / w
    return t_max


def limit_motor_torque(params: PlantParams, torque_nm: float, motor_speed_rad_s: float) -> float:
    """`torque_nm` saturated to the motor's limit at `motor_speed_rad_s`, N·m."""
    lim = motor_torque_limit_nm(params, motor_speed_rad_s)
    return lim if torque_nm > lim else -lim if torque_nm < -lim else torque_nm
