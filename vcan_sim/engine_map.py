"""The engine's nominal net-torque map T'_e_net(demand, speed), built from its parts (paper eq. 4).

    T'_e_net = T_ind(demand, ω) + T_ISG - T_fric(ω)

with T_ind = demand · T_ind_full(ω), the full-load indicated torque a parabola about its peak, and the
friction a quadratic in speed that fades to zero below a small speed (a stopped engine has none). The
plant's inner loop inlines the same formulas; these functions are the reference for the ECU frames,
the ideal sensor tier and the tests.
"""

from __future__ import annotations

from vcan_sim.params import EngineParams


def full_load_indicated_nm(p: EngineParams, speed_rad_s: float) -> float:
    """Full-load indicated torque at `speed_rad_s`, N·m (never negative)."""
    d = speed_rad_s - p.full_load_peak_speed_rad_s
    t = p.full_load_peak_nm - p.full_load_curvature_nm_s2 * d * d
    return t if t > 0.0 else 0.0


def indicated_nm(p: EngineParams, demand: float, speed_rad_s: float) -> float:
    """Indicated (combustion) torque at `demand` (0..1) and `speed_rad_s`, N·m."""
    return demand * full_load_indicated_nm(p, speed_rad_s)


def friction_nm(p: EngineParams, speed_rad_s: float) -> float:
    """Friction torque at `speed_rad_s` (rad/s, not negative), N·m, positive as a loss."""
    w = speed_rad_s
    t = p.friction_nm + (p.friction_linear_nm_s + p.friction_quadratic_nm_s2 * w) * w
    if w < p.friction_fade_speed_rad_s:
        t *= (w if w > 0.0 else 0.0) / p.friction_fade_speed_rad_s
    return t


def demand_for_net_nm(p: EngineParams, net_nm: float, speed_rad_s: float, isg_nm: float) -> float:
    """The demand (0..1) at which the map gives `net_nm` at `speed_rad_s`, saturated to [0, 1]."""
    full = full_load_indicated_nm(p, speed_rad_s)
    if full <= 0.0:
        return 0.0
    d = (net_nm + friction_nm(p, speed_rad_s) - isg_nm) / full
    return 0.0 if d < 0.0 else 1.0 if d > 1.0 else d


def max_net_nm(p: EngineParams, speed_rad_s: float) -> float:
    """Full-load net torque at `speed_rad_s` without ISG, N·m."""
    return full_load_indicated_nm(p, speed_rad_s) - friction_nm(p, speed_rad_s)
