"""The driveline plant: five inertias, two compliances, two friction clutches, road load. Pure numerics.

Nodes (speeds, rad/s) and what joins them::

    crank J_e1 --damper k_d, c_d-- disc J_c --engine clutch-- motor J_m --gearbox clutch, i_t--
        gear set J_g (gearbox output) --output shaft k_o, c_o-- final drive i_f -- wheels + vehicle J_v

A conventional powertrain (`PlantParams.converter`) is the same chain with the disc as the torque
converter's pump, the motor node as its turbine (no motor torque) and the engine clutch as the
lock-up clutch; the converter's fluid torques (`vcan_sim.converter`) act between pump and turbine
while the lock-up clutch slips.

External torques: the engine's true net torque C·T'_e_net on the crank; the motor torque on J_m; the
gearbox losses (mesh efficiency and spin drag) on J_g; final-drive loss, brakes and road load (rolling
resistance, aerodynamic drag, grade) on the wheel node. The wheels roll without slip, so the vehicle
speed is r·ω_w and the wheel node carries J_v = m r² + n J_w.

Clutches are friction clutches with stick-slip. Slipping, a clutch transmits its kinetic capacity
against the slip direction (Coulomb). Locked, the two sides move as one body and the clutch carries
whatever torque that takes; it breaks away when that torque exceeds the static capacity
(`static_friction_ratio` × capacity). A slipping clutch locks when its slip speed crosses zero within a
step (the two speeds are merged conserving momentum) and its capacity is at least
`lock_capacity_min_nm`. Actuators (engine demand, motor torque, clutch capacities) follow their
commands with first-order lags.

Integration: fixed-step semi-implicit (symplectic) Euler. Each step evaluates all torques from the
state at the step's start, updates the speeds, then the two twist angles (damper, output shaft) from
the new speeds. The step is 1 ms by default; the stiffest mode (the gear set against the output shaft
with the gearbox clutch open, about 270 rad/s) has ω·dt ≈ 0.27, well inside the method's stability
limit of 2, and the driveline shuffle (about 50 rad/s) is reproduced with a frequency error below 0.1 %.
The step is deterministic: no randomness and no clock inside.

The hot loop (`integrate`) works on local float variables only; the commands set between calls stay
constant over the call.
"""

from __future__ import annotations

import math

from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN, CLUTCH_SLIPPING
from vcan_sim import engine_map
from vcan_sim.converter import fluid_torques
from vcan_sim.params import GRAVITY_M_S2, PlantParams


class Plant:
    """State, commands and the integrator of the driveline, SI units.

    State attributes:
        engine_speed_rad_s, disc_speed_rad_s, motor_speed_rad_s, gearset_speed_rad_s (gearbox output),
        wheel_speed_rad_s: node speeds, rad/s.
        damper_twist_rad, shaft_twist_rad: twist of the damper and of the output shaft, rad.
        demand: effective engine demand (0..1) after the manifold lag.
        motor_torque_nm: actual motor torque, N·m.
        engine_clutch_capacity_nm, gearbox_clutch_capacity_nm: actual clutch capacities, N·m.
        engine_clutch_locked, gearbox_clutch_locked: stick (True) or slip.
    Commands (set between calls to `integrate`):
        demand_cmd (0..1), fuel_on, isg_torque_nm (N·m at the crank), motor_torque_cmd_nm,
        engine_clutch_capacity_cmd_nm, gearbox_clutch_capacity_cmd_nm, brake_torque_cmd_nm (all
        wheels, N·m, not negative), c_true (the true torque constant C); gear and grade via
        `set_gear` and `set_grade`.
    Results of the latest step:
        engine_clutch_torque_nm (disc to motor), gearbox_clutch_torque_nm (motor to gear set, at the
        gearbox input), gearbox_loss_nm (at the gearbox output), all N·m.
    """

    def __init__(self, params: PlantParams, dt_s: float = 0.001, payload_kg: float = 0.0) -> None:
        if not dt_s > 0.0:
            raise ValueError("dt_s must be positive")
        if payload_kg < 0.0:
            raise ValueError("payload_kg must not be negative")
        params.check()
        self.params = params
        self.dt_s = dt_s
        self.payload_kg = payload_kg
        self.wheel_node_inertia_kg_m2 = params.wheel_node_inertia_kg_m2(payload_kg)
        self.mass_kg = params.mass_kg + payload_kg
        # state
        self.engine_speed_rad_s = 0.0
        self.disc_speed_rad_s = 0.0
        self.motor_speed_rad_s = 0.0
        self.gearset_speed_rad_s = 0.0
        self.wheel_speed_rad_s = 0.0
        self.damper_twist_rad = 0.0
        self.shaft_twist_rad = 0.0
        self.demand = 0.0
        self.motor_torque_nm = 0.0
        self.engine_clutch_capacity_nm = 0.0
        self.gearbox_clutch_capacity_nm = 0.0
        self.engine_clutch_locked = False
        self.gearbox_clutch_locked = False
        # commands
        self.demand_cmd = 0.0
        self.fuel_on = False
        self.isg_torque_nm = 0.0
        self.motor_torque_cmd_nm = 0.0
        self.engine_clutch_capacity_cmd_nm = 0.0
        self.gearbox_clutch_capacity_cmd_nm = 0.0
        self.brake_torque_cmd_nm = 0.0
        self.c_true = 1.0
        # results of the latest step
        self.engine_clutch_torque_nm = 0.0
        self.gearbox_clutch_torque_nm = 0.0
        self.gearbox_loss_nm = 0.0
        self.gear = 1
        self.gear_ratio = params.gear_ratio(1)
        self.gear_efficiency = params.gear_efficiencies[0]
        self.grade_rad = 0.0
        self._grade_sin = 0.0
        self._grade_cos = 1.0
        self._consts = self._constants()

    # --- configuration between steps -----------------------------------------------------------

    def set_gear(self, gear: int) -> None:
        """Select the ratio of `gear` (1-based); only while the gearbox clutch slips or is open."""
        if self.gearbox_clutch_locked and gear != self.gear:
            raise ValueError("cannot change the ratio while the gearbox clutch is locked")
        self.gear_ratio = self.params.gear_ratio(gear)
        self.gear_efficiency = self.params.gear_efficiencies[gear - 1]
        self.gear = gear
        self._consts = self._constants()

    def set_grade(self, grade_rad: float) -> None:
        """Road grade angle, rad (positive uphill)."""
        self.grade_rad = grade_rad
        self._grade_sin = math.sin(grade_rad)
        self._grade_cos = math.cos(grade_rad)
        self._consts = self._constants()

    def set_steady_cruise(self, vehicle_speed_m_s: float, gear: int) -> None:
        """Put the plant in steady cruise at `vehicle_speed_m_s` in `gear`, engine off and its clutch open.

        The gearbox clutch is locked, the motor torque and the shaft twist are those that hold the
        speed against the road load (with the current grade), so the run starts without a transient.
        """
        p = self.params
        self.gearbox_clutch_locked = False
        self.set_gear(gear)
        it = self.gear_ratio
        ww = vehicle_speed_m_s / p.wheel_radius_m
        wg = ww * p.final_drive_ratio
        wm = wg * it
        self.wheel_speed_rad_s = ww
        self.gearset_speed_rad_s = wg
        self.motor_speed_rad_s = wm
        self.disc_speed_rad_s = 0.0
        self.engine_speed_rad_s = 0.0
        self.damper_twist_rad = 0.0
        t_o = self.steady_shaft_torque_nm(vehicle_speed_m_s)
        self.shaft_twist_rad = t_o / p.shaft_stiffness_nm_per_rad
        t_loss = self._gearbox_loss_nm(t_o, wg)
        t_m = (t_o + t_loss) / it
        self.motor_torque_nm = t_m
        self.motor_torque_cmd_nm = t_m
        self.gearbox_clutch_capacity_nm = p.gearbox_clutch_capacity_max_nm
        self.gearbox_clutch_capacity_cmd_nm = p.gearbox_clutch_capacity_max_nm
        self.gearbox_clutch_locked = True
        self.engine_clutch_locked = False

    # --- derived quantities ----------------------------------------------------------------------

    def road_load_n(self, vehicle_speed_m_s: float) -> float:
        """Road load at `vehicle_speed_m_s` (m/s) with the current grade, N (rolling + aero + grade)."""
        p = self.params
        v = vehicle_speed_m_s
        s = v / (p.rolling_speed_eps_rad_s * p.wheel_radius_m)
        s = 1.0 if s > 1.0 else -1.0 if s < -1.0 else s
        mg = self.mass_kg * GRAVITY_M_S2
        aero = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2 * v * abs(v)
        return mg * (p.rolling_resistance * self._grade_cos * s + self._grade_sin) + aero

    def steady_shaft_torque_nm(self, vehicle_speed_m_s: float) -> float:
        """Output-shaft torque that holds `vehicle_speed_m_s` (m/s, forward) against the road load, N·m."""
        p = self.params
        wheel_nm = self.road_load_n(vehicle_speed_m_s) * p.wheel_radius_m
        eta = p.final_drive_efficiency
        # wheel node: i_f T_o - (1 - η) |i_f T_o| = r F (forward rolling)
        return wheel_nm / (p.final_drive_ratio * (eta if wheel_nm >= 0.0 else 2.0 - eta))

    def _gearbox_loss_nm(self, shaft_torque_nm: float, gearset_speed_rad_s: float) -> float:
        p = self.params
        s = gearset_speed_rad_s / p.loss_speed_eps_rad_s
        s = 1.0 if s > 1.0 else -1.0 if s < -1.0 else s
        it = self.gear_ratio
        drag_in = p.gearbox_drag_nm + p.gearbox_drag_linear_nm_s * abs(gearset_speed_rad_s) * it
        return s * ((1.0 - self.gear_efficiency) * abs(shaft_torque_nm) + it * drag_in)

    def shaft_torque_nm(self) -> float:
        """True output-shaft torque T_o = k_o θ_o + c_o (ω_g - i_f ω_w), N·m."""
        p = self.params
        rel = self.gearset_speed_rad_s - p.final_drive_ratio * self.wheel_speed_rad_s
        return p.shaft_stiffness_nm_per_rad * self.shaft_twist_rad + p.shaft_damping_nm_s_per_rad * rel

    def engine_torque_nominal_nm(self) -> float:
        """The map value T'_e_net at the current state, N·m."""
        return self.engine_torque_indicated_nm() + self.isg_torque_nm - self.engine_torque_friction_nm()

    def engine_torque_indicated_nm(self) -> float:
        """Nominal indicated torque T_ind at the current state, N·m (0 with fuel cut or over the limit)."""
        e = self.params.engine
        w = self.engine_speed_rad_s
        if not self.fuel_on or w > e.max_speed_rad_s:
            return 0.0
        return engine_map.indicated_nm(e, self.demand, w)

    def engine_torque_friction_nm(self) -> float:
        """Friction torque at the current engine speed, N·m, positive as a loss."""
        return engine_map.friction_nm(self.params.engine, self.engine_speed_rad_s)

    def engine_torque_net_true_nm(self) -> float:
        """The torque the engine really delivers, C·T'_e_net, N·m."""
        return self.c_true * self.engine_torque_nominal_nm()

    def engine_clutch_state(self) -> int:
        """True engine-clutch state: LOCKED, SLIPPING (capacity above the lock minimum) or OPEN."""
        if self.engine_clutch_locked:
            return CLUTCH_LOCKED
        return (
            CLUTCH_SLIPPING
            if self.engine_clutch_capacity_nm >= self.params.lock_capacity_min_nm
            else CLUTCH_OPEN
        )

    def gearbox_clutch_state(self) -> int:
        """True gearbox-clutch state: LOCKED, SLIPPING or OPEN."""
        if self.gearbox_clutch_locked:
            return CLUTCH_LOCKED
        return (
            CLUTCH_SLIPPING
            if self.gearbox_clutch_capacity_nm >= self.params.lock_capacity_min_nm
            else CLUTCH_OPEN
        )

    def vehicle_speed_m_s(self) -> float:
        """Vehicle speed r·ω_w, m/s."""
        return self.wheel_speed_rad_s * self.params.wheel_radius_m

    # --- the integrator --------------------------------------------------------------------------

    def _constants(self) -> tuple[float, ...]:
        """The integrator's constants for the current gear, grade and mass (rebuilt when they change)."""
        p = self.params
        e = p.engine
        dt = self.dt_s
        je_dt = dt / p.crank_inertia_kg_m2
        jc = p.disc_inertia_kg_m2
        jm = p.motor_inertia_kg_m2
        jg = p.gearset_inertia_kg_m2
        it = self.gear_ratio
        iit = 1.0 / it
        jg_in = jg * iit * iit
        jcm = jc + jm
        ij_c = 1.0 / jc
        ij_m = 1.0 / jm
        ij_g = 1.0 / jg
        ij_cm = 1.0 / jcm
        ij_mg = 1.0 / (jm + jg_in)
        ij_cmg = 1.0 / (jcm + jg_in)
        jv_dt = dt / self.wheel_node_inertia_kg_m2
        kd = p.damper_stiffness_nm_per_rad
        cd = p.damper_damping_nm_s_per_rad
        ko = p.shaft_stiffness_nm_per_rad
        co = p.shaft_damping_nm_s_per_rad
        i_f = p.final_drive_ratio
        lg = 1.0 - self.gear_efficiency
        lfd = 1.0 - p.final_drive_efficiency
        g0_out = p.gearbox_drag_nm * it
        g1_out = p.gearbox_drag_linear_nm_s * it * it
        inv_eps_loss = 1.0 / p.loss_speed_eps_rad_s
        inv_eps_brake = 1.0 / p.brake_speed_eps_rad_s
        inv_eps_roll = 1.0 / p.rolling_speed_eps_rad_s
        r = p.wheel_radius_m
        mg_r = self.mass_kg * GRAVITY_M_S2 * r
        k_roll = mg_r * p.rolling_resistance * self._grade_cos
        k_grade = mg_r * self._grade_sin
        k_aero = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2 * r * r * r
        s_fr = p.static_friction_ratio
        cap_min = p.lock_capacity_min_nm
        a_dem = dt / e.demand_time_constant_s
        a_mot = dt / p.motor_time_constant_s
        a_cl = dt / p.clutch_time_constant_s
        t_pk = e.full_load_peak_nm
        w_pk = e.full_load_peak_speed_rad_s
        k_fl = e.full_load_curvature_nm_s2
        w_max = e.max_speed_rad_s
        f0 = e.friction_nm
        f1 = e.friction_linear_nm_s
        f2 = e.friction_quadratic_nm_s2
        w_fade = e.friction_fade_speed_rad_s
        return (
            je_dt,
            jc,
            jm,
            it,
            iit,
            jg_in,
            jcm,
            ij_c,
            ij_m,
            ij_g,
            ij_cm,
            ij_mg,
            ij_cmg,
            jv_dt,
            kd,
            cd,
            ko,
            co,
            i_f,
            lg,
            lfd,
            g0_out,
            g1_out,
            inv_eps_loss,
            inv_eps_brake,
            inv_eps_roll,
            k_roll,
            k_grade,
            k_aero,
            s_fr,
            cap_min,
            a_dem,
            a_mot,
            a_cl,
            t_pk,
            w_pk,
            k_fl,
            w_max,
            f0,
            f1,
            f2,
            w_fade,
        )

    def integrate(self, n_steps: int) -> None:
        """Advance `n_steps` fixed steps of `dt_s` with the current commands (semi-implicit Euler)."""
        dt = self.dt_s
        (
            je_dt,
            jc,
            jm,
            it,
            iit,
            jg_in,
            jcm,
            ij_c,
            ij_m,
            ij_g,
            ij_cm,
            ij_mg,
            ij_cmg,
            jv_dt,
            kd,
            cd,
            ko,
            co,
            i_f,
            lg,
            lfd,
            g0_out,
            g1_out,
            inv_eps_loss,
            inv_eps_brake,
            inv_eps_roll,
            k_roll,
            k_grade,
            k_aero,
            s_fr,
            cap_min,
            a_dem,
            a_mot,
            a_cl,
            t_pk,
            w_pk,
            k_fl,
            w_max,
            f0,
            f1,
            f2,
            w_fade,
        ) = self._consts
        # commands
        dem_cmd = self.demand_cmd
        fuel = self.fuel_on
        isg = self.isg_torque_nm
        conv = self.params.converter
        tm_cmd = self.motor_torque_cmd_nm
        cape_cmd = self.engine_clutch_capacity_cmd_nm
        capg_cmd = self.gearbox_clutch_capacity_cmd_nm
        tb = self.brake_torque_cmd_nm
        c = self.c_true
        # state
        we = self.engine_speed_rad_s
        wc = self.disc_speed_rad_s
        wm = self.motor_speed_rad_s
        wg = self.gearset_speed_rad_s
        ww = self.wheel_speed_rad_s
        thd = self.damper_twist_rad
        tho = self.shaft_twist_rad
        dem = self.demand
        tm = self.motor_torque_nm
        cap_e = self.engine_clutch_capacity_nm
        cap_g = self.gearbox_clutch_capacity_nm
        ec_lock = self.engine_clutch_locked
        gc_lock = self.gearbox_clutch_locked
        tec = tgc = tgl = 0.0
        for _ in range(n_steps):
            # actuators
            dem += (dem_cmd - dem) * a_dem
            tm += (tm_cmd - tm) * a_mot
            cap_e += (cape_cmd - cap_e) * a_cl
            cap_g += (capg_cmd - cap_g) * a_cl
            # engine: C times the nominal map (eq. 4)
            if fuel and we <= w_max:
                d = we - w_pk
                full = t_pk - k_fl * d * d
                tind = dem * full if full > 0.0 else 0.0
            else:
                tind = 0.0
            tf = f0 + (f1 + f2 * we) * we
            if we < w_fade:
                tf *= we / w_fade
            te = c * (tind + isg - tf)
            # compliances
            td = kd * thd + cd * (we - wc)
            to = ko * tho + co * (wg - i_f * ww)
            # gearbox losses at the output, opposing rotation
            sg = wg * inv_eps_loss
            if sg > 1.0:
                sg = 1.0
            elif sg < -1.0:
                sg = -1.0
            tgl = sg * (lg * (to if to >= 0.0 else -to) + g0_out + g1_out * (wg if wg >= 0.0 else -wg))
            tgx = -(to + tgl)
            # wheel node: final drive, its loss, brakes, road load
            sw = ww * inv_eps_loss
            if sw > 1.0:
                sw = 1.0
            elif sw < -1.0:
                sw = -1.0
            sb = ww * inv_eps_brake
            if sb > 1.0:
                sb = 1.0
            elif sb < -1.0:
                sb = -1.0
            sr = ww * inv_eps_roll
            if sr > 1.0:
                sr = 1.0
            elif sr < -1.0:
                sr = -1.0
            tfd = i_f * to
            tw = (
                tfd
                - sw * lfd * (tfd if tfd >= 0.0 else -tfd)
                - sb * tb
                - k_roll * sr
                - k_grade
                - k_aero * ww * (ww if ww >= 0.0 else -ww)
            )
            # the converter's fluid between disc (pump) and motor node (turbine); nothing at equal
            # speeds, so a locked engine clutch (the lock-up clutch) carries it all
            tp = tt = 0.0
            if conv is not None and not ec_lock:
                tp, tt = fluid_torques(conv, wc, wm)
            # clutches: break locks that cannot hold (static capacity)
            dir_e = 0.0
            dir_g = 0.0
            if ec_lock:
                if gc_lock:
                    a = (td + tm + tgx * iit) * ij_cmg
                else:
                    sl = wm - it * wg
                    tgc = cap_g if sl > 0.0 else -cap_g if sl < 0.0 else 0.0
                    a = (td + tm - tgc) * ij_cm
                tec = td - jc * a
                if cap_e < cap_min or (tec if tec >= 0.0 else -tec) > s_fr * cap_e:
                    ec_lock = False
                    dir_e = 1.0 if tec > 0.0 else -1.0
            if gc_lock:
                if ec_lock:
                    a = (td + tm + tgx * iit) * ij_cmg
                    tgc = td + tm - jcm * a
                else:
                    sl = wc - wm
                    tec = cap_e if sl > 0.0 else -cap_e if sl < 0.0 else dir_e * cap_e
                    a = (tec + tt + tm + tgx * iit) * ij_mg
                    tgc = tec + tt + tm - jm * a
                if cap_g < cap_min or (tgc if tgc >= 0.0 else -tgc) > s_fr * cap_g:
                    gc_lock = False
                    dir_g = 1.0 if tgc > 0.0 else -1.0
            # accelerations in the resulting configuration
            if not ec_lock:
                sl = wc - wm
                tec = cap_e if sl > 0.0 else -cap_e if sl < 0.0 else dir_e * cap_e
            if not gc_lock:
                sl = wm - it * wg
                tgc = cap_g if sl > 0.0 else -cap_g if sl < 0.0 else dir_g * cap_g
            if ec_lock:
                if gc_lock:
                    a = (td + tm + tgx * iit) * ij_cmg
                    tec = td - jc * a
                    tgc = td + tm - jcm * a
                    ac = am = a
                    ag = a * iit
                else:
                    a = (td + tm - tgc) * ij_cm
                    tec = td - jc * a
                    ac = am = a
                    ag = (it * tgc + tgx) * ij_g
            elif gc_lock:
                ac = (td - tec - tp) * ij_c
                a = (tec + tt + tm + tgx * iit) * ij_mg
                tgc = tec + tt + tm - jm * a
                am = a
                ag = a * iit
            else:
                ac = (td - tec - tp) * ij_c
                am = (tec + tt + tm - tgc) * ij_m
                ag = (it * tgc + tgx) * ij_g
            # speeds
            we += (te - td) * je_dt
            if we < 0.0:
                we = 0.0  # the crank does not turn backwards
            s_old_e = wc - wm
            s_old_g = wm - it * wg
            wc += ac * dt
            wm += am * dt
            wg += ag * dt
            ww += tw * jv_dt
            # lock when the slip speed crosses zero
            if not ec_lock and cap_e >= cap_min and s_old_e != 0.0:
                s_new = wc - wm
                if s_new == 0.0 or (s_new > 0.0) != (s_old_e > 0.0):
                    if gc_lock:
                        jside = jm + jg_in
                        wm = (jc * wc + jside * wm) / (jc + jside)
                        wg = wm * iit
                    else:
                        wm = (jc * wc + jm * wm) * ij_cm
                    wc = wm
                    ec_lock = True
            if not gc_lock and cap_g >= cap_min and s_old_g != 0.0:
                s_new = wm - it * wg
                if s_new == 0.0 or (s_new > 0.0) != (s_old_g > 0.0):
                    jside = jcm if ec_lock else jm
                    wm = (jside * wm + jg_in * it * wg) / (jside + jg_in)
                    wg = wm * iit
                    if ec_lock:
                        wc = wm
                    gc_lock = True
            # twists from the new speeds
            thd += (we - wc) * dt
            tho += (wg - i_f * ww) * dt
        self.engine_speed_rad_s = we
        self.disc_speed_rad_s = wc
        self.motor_speed_rad_s = wm
        self.gearset_speed_rad_s = wg
        self.wheel_speed_rad_s = ww
        self.damper_twist_rad = thd
        self.shaft_twist_rad = tho
        self.demand = dem
        self.motor_torque_nm = tm
        self.engine_clutch_capacity_nm = cap_e
        self.gearbox_clutch_capacity_nm = cap_g
        self.engine_clutch_locked = ec_lock
        self.gearbox_clutch_locked = gc_lock
        self.engine_clutch_torque_nm = tec
        self.gearbox_clutch_torque_nm = tgc
        self.gearbox_loss_nm = tgl
