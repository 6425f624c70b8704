"""The Cramér-Rao bound of C for one run, from the run's own excitation and adapting time.

Eq. 5 differentiated, with the output-shaft torque's rate from its twist rate
(dT_o/dt = k_o θ', θ' = ω_t/i_t − i_f ω_w)::

    (k_o / i_t) θ' = C dT'/dt + dT_m/dt − d²L/dt²

The speed sensors' noise enters θ' white: per sample σ_w on each of the n_w wheels averaged, at
the wheel frames' period T_w, and σ_m on the motor speed at its period T_m. The noise intensity
(variance × sample period) of the left side in gear i_t is therefore::

    S(i_t) = (k_o / i_t)² (i_f² σ_w² T_w / n_w + σ_m² T_m / i_t²)        (N·m/s)²·s

and the information about C in the steps the estimator adapted on, with dT'/dt the map torque's
true rate (the plant's noise-free signal)::

    I = Σ_k (dT'/dt)_k² Δt / S(i_t,k),        σ_CRB = 1 / √I

No unbiased estimator of C from eq. 5 on those steps does better: the nuisance parameters (each
stretch's transients, the timing δ) and the torque and momentum noise only raise the bound, and
it ignores the information outside the adapting steps (the lock transients, which
`step_information` can be given too, the vehicle's own inertia). docs/laws.md ("The bound per
run") derives the noise figures.

For a C that moves (ageing), `tracking_bound` gives what the best causal estimator could do with
the same information, C a line or a random walk (docs/laws.md section 7).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_py.states import EstState
from firmware_py.vehicle import VehicleParams

#: Estimator states in which the law takes in data.
ADAPTING_STATES = (float(EstState.ADAPTING), float(EstState.CONVERGED))
#: km/h -> m/s.
_KMH = 1.0 / 3.6
#: rpm -> rad/s.
_RPM = math.pi / 30.0


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """Per-sample noise of the speeds eq. 5 integrates, and their sample periods.

    wheel_sigma_rad_s: one wheel-speed sample at the wheel, rad/s.
    motor_sigma_rad_s: one motor-speed sample, rad/s.
    wheel_period_s, motor_period_s: the frames' periods, s.
    wheels: how many wheel speeds are averaged (the law's selection).
    """

    wheel_sigma_rad_s: float
    motor_sigma_rad_s: float
    wheel_period_s: float = 0.01
    motor_period_s: float = 0.01
    wheels: int = 2

    @classmethod
    def quantised(
        cls,
        dither: float,
        wheel_lsb_kmh: float,
        speed_lsb_rpm: float,
        wheel_radius_m: float,
        wheel_period_s: float = 0.01,
        motor_period_s: float = 0.01,
        wheels: int = 2,
    ) -> SensorNoise:
        """A sensor that adds Gaussian noise of `dither` × ½ LSB and then quantises to its LSB
        (vcan-sim's ECUs, `EcuBehaviour.noise`): σ² = (dither·LSB/2)² + LSB²/12 per sample."""

        def sigma(lsb: float) -> float:
            return math.sqrt((0.5 * dither * lsb) ** 2 + lsb * lsb / 12.0)

        return cls(
            sigma(wheel_lsb_kmh * _KMH) / wheel_radius_m,
            sigma(speed_lsb_rpm * _RPM),
            wheel_period_s,
            motor_period_s,
            wheels,
        )

    def intensity(self, vehicle: VehicleParams, gear_ratio: float) -> float:
        """S(i_t): the noise intensity of (k_o/i_t) θ' in this gear, (N·m/s)²·s."""
        i_f = vehicle.final_drive_ratio
        k = vehicle.output_shaft_stiffness_nm_per_rad / gear_ratio
        wheel = i_f * i_f * self.wheel_sigma_rad_s**2 * self.wheel_period_s / self.wheels
        motor = self.motor_sigma_rad_s**2 * self.motor_period_s / (gear_ratio * gear_ratio)
        return k * k * (wheel + motor)


def step_information(
    vehicle: VehicleParams,
    noise: SensorNoise,
    torque_nm: Sequence[float],
    gear: Sequence[float],
    adapting: Sequence[bool],
    dt_s: float,
) -> array[float]:
    """The Fisher information about C of each step (1/C², 0 where `adapting` does not hold).

    torque_nm: the true map torque T'_e_net per step (N·m), gear: the engaged gear per step,
    adapting: whether the estimator took the step in; all at the period dt_s (s). The torque's
    rate is the central difference (one-sided at the ends)."""
    n = len(torque_nm)
    if not (len(gear) == n == len(adapting)) or not dt_s > 0.0:
        raise ValueError("step_information: torque, gear and adapting need one value per step, dt_s > 0")
    info = array("d", bytes(8 * n))
    cache: dict[int, float] = {}
    for k in range(n):
        if not adapting[k]:
            continue
        g = int(gear[k])
        if g < 1 or g > len(vehicle.gear_ratios):
            continue
        s = cache.get(g)
        if s is None:
            s = cache[g] = noise.intensity(vehicle, vehicle.gear_ratio(g))
        lo, hi = max(k - 1, 0), min(k + 1, n - 1)
        if hi == lo:
            continue
        rate = (torque_nm[hi] - torque_nm[lo]) / ((hi - lo) * dt_s)
        info[k] = rate * rate * dt_s / s
    return info


def crb_from_information(info: Sequence[float]) -> float | None:
    """σ_CRB of a constant C from the steps' information (`step_information`): 1/√ΣI_k; None
    when the steps carry none."""
    total = math.fsum(info)
    return 1.0 / math.sqrt(total) if total > 0.0 else None


@dataclass(frozen=True, slots=True)
class TrackingBound:
    """What the best causal estimators could do with one run's information about a moving C.

    drift_sigma_max, drift_sigma_final: C(t) = a + b t with a and b unknown (the most a law could
    know of an ageing engine short of its rate), the Cramér-Rao bound of C(t) from the data up to
    t: its largest value over t ≥ `settle_s`, and at the end. inf where the data cannot separate
    a and b yet.
    walk_lag_final, walk_sigma_final: C a random walk of intensity q (the default law's model),
    the Kalman filter on this information: its mean error Ĉ − C at the end on the run's own C
    profile (the lag behind a drift; 0 for a constant C) and its σ there.
    walk_rms_after_settle: that filter's rms error √(lag² + σ²) over t ≥ `settle_s`.
    """

    drift_sigma_max: float
    drift_sigma_final: float
    walk_lag_final: float
    walk_sigma_final: float
    walk_rms_after_settle: float


def tracking_bound(
    info: Sequence[float],
    t_s: Sequence[float],
    c_true: Sequence[float],
    q_per_s: float,
    max_sigma: float,
    settle_s: float,
) -> TrackingBound:
    """`TrackingBound` of a run: `info` per step (`step_information`) at the times `t_s` (s), the
    true C per step, the random walk's intensity `q_per_s` (1/s: σ² growth per second) and the
    largest σ it grows to (`max_sigma`, the law's `drift_max_uncertainty`, also the prior's σ).

    Linear drift: with S_j = Σ_{t_k ≤ t} I_k t_k^j, σ²(t) = (S₂ − 2 t S₁ + t² S₀)/(S₀ S₂ − S₁²),
    times relative to the run's length for conditioning. Random walk: per step P += q dt (at most
    max_sigma²), e −= ΔC (the truth moves), then with information I: K = P I/(1 + P I),
    e ← (1 − K) e, P ← P/(1 + P I)."""
    n = len(info)
    if not (len(t_s) == n == len(c_true)) or n == 0:
        raise ValueError("tracking_bound: info, t_s and c_true need one value per step")
    scale = max(float(t_s[-1]), 1e-9)
    s0 = s1 = s2 = 0.0
    drift_max = 0.0
    drift = math.inf
    p = max_sigma * max_sigma
    p_max = p
    e = 0.0
    c_prev = float(c_true[0])
    t_prev = float(t_s[0])
    sq_sum = 0.0
    sq_n = 0
    for k in range(n):
        t = float(t_s[k])
        i_k = float(info[k])
        tau = t / scale
        s0 += i_k
        s1 += i_k * tau
        s2 += i_k * tau * tau
        det = s0 * s2 - s1 * s1
        drift = math.sqrt((s2 - 2.0 * tau * s1 + tau * tau * s0) / det) if det > 1e-12 * s0 * s2 else math.inf
        p = min(p + q_per_s * (t - t_prev), p_max)
        e -= float(c_true[k]) - c_prev
        if i_k > 0.0:
            gain = p * i_k / (1.0 + p * i_k)
            e *= 1.0 - gain
            p /= 1.0 + p * i_k
        c_prev = float(c_true[k])
        t_prev = t
        if t >= settle_s:
            drift_max = max(drift_max, drift)
            sq_sum += e * e + p
            sq_n += 1
    return TrackingBound(
        drift_sigma_max=drift_max if sq_n else math.inf,
        drift_sigma_final=drift,
        walk_lag_final=e,
        walk_sigma_final=math.sqrt(p),
        walk_rms_after_settle=math.sqrt(sq_sum / sq_n) if sq_n else math.inf,
    )
