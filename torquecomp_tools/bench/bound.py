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
it ignores the information outside the adapting steps (the lock transients, the vehicle's own
inertia, issue 17 item 3). docs/laws.md ("The bound per run") derives the noise figures.
"""

from __future__ import annotations

import math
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


def crb_sigma(
    vehicle: VehicleParams,
    noise: SensorNoise,
    torque_nm: Sequence[float],
    gear: Sequence[float],
    adapting: Sequence[bool],
    dt_s: float,
) -> float | None:
    """σ_CRB of C over the steps where `adapting` holds; None when they carry no information.

    torque_nm: the true map torque T'_e_net per step (N·m), gear: the engaged gear per step,
    adapting: whether the estimator took the step in; all at the period dt_s (s). The torque's
    rate is the central difference (one-sided at the ends)."""
    n = len(torque_nm)
    if not (len(gear) == n == len(adapting)) or not dt_s > 0.0:
        raise ValueError("crb_sigma: torque, gear and adapting need one value per step, dt_s > 0")
    info = 0.0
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
        info += rate * rate * dt_s / s
    return 1.0 / math.sqrt(info) if info > 0.0 else None
