"""Design-time maths of the default law's filters: kernels, their cascade form, energies, transients.

Pure functions of the filter's parameters, no state and no I/O; `firmware_py.laws.filtered_rls`
calls `design_bank` when the sampling period changes, never per step. docs/laws.md §3 derives it.

Notation: F(s) = aⁿ/(s+a)ⁿ (a = 2π·bandwidth, rad/s), H(s) = sᵖ F(s), bₘ(τ) = (aτ)ᵐ/m! e^(-aτ),
ψ = a b_(n-1) the impulse response of F, x = aT for the sampling period T. A filtered value
sᵠF[u](t) is the trapezoid sum T Σⱼ ψ⁽ᵠ⁾(t - tⱼ) uⱼ; ψ⁽ᵠ⁾ = a^(q+1) Σₘ cₘ bₘ (`kernel_coefficients`).
The sums Σⱼ bₘ(t - tⱼ) uⱼ are computed by a cascade of n identical first-order sections
y <- r y + (1-r) u (r = e^(-x)) whose impulse responses span the same functions; a kernel is then a
fixed combination of the section outputs (`cascade_coefficients`).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import numpy.typing as npt

#: The kernels and transient shapes are tabulated up to aτ = n + this, where what the shapes still
#: have to decay is below 1e-10 of their peak; beyond it the law takes them as zero, although they
#: settle at their bank's DC gain, the sampled kernel's small leak (6e-8 and 3e-5 of the peaks of
#: the two shapes of the default design).
TABLE_TAIL = 40.0


def kernel_coefficients(n: int, q: int) -> list[float]:
    """c with ψ⁽ᵠ⁾ = a^(q+1) Σₘ cₘ bₘ for ψ = a b_(n-1), the impulse response of aⁿ/(s+a)ⁿ."""
    c = [0.0] * n
    c[n - 1] = 1.0
    for _ in range(q):
        d = [0.0] * n
        for m in range(n):
            d[m] -= c[m]
            if m >= 1:
                d[m - 1] += c[m]
        c = d
    return c


def _pascal_inverse(n: int) -> list[list[Fraction]]:
    """Inverse of P[k][j] = C(k+j, j), k, j < n (exact): rows give kᵐ in the basis C(k+j, j)."""
    a = [
        [Fraction(math.comb(k + j, j)) for j in range(n)] + [Fraction(int(i == k)) for i in range(n)]
        for k in range(n)
    ]
    for col in range(n):
        pivot = next(r for r in range(col, n) if a[r][col] != 0)
        a[col], a[pivot] = a[pivot], a[col]
        lead = a[col][col]
        a[col] = [v / lead for v in a[col]]
        for r in range(n):
            if r != col and a[r][col] != 0:
                f = a[r][col]
                a[r] = [v - f * w for v, w in zip(a[r], a[col], strict=True)]
    return [row[n:] for row in a]


def cascade_coefficients(c: Sequence[float], x: float) -> list[float]:
    """Coefficients d with Σₘ cₘ bₘ(kT) = Σⱼ dⱼ hⱼ(k) for all k ≥ 0, where hⱼ is the impulse response
    of j+1 identical sections y <- r y + (1-r) u, hⱼ(k) = (1-r)^(j+1) C(k+j, j) rᵏ, r = e^(-x), x = aT.
    """
    n = len(c)
    inv = _pascal_inverse(n)
    g = -math.expm1(-x)
    # kᵐ = Σ_j A[m][j] C(k+j, j) with A = (P⁻¹ applied to the vectors k ↦ kᵐ at k = 0..n-1)
    powers = [[Fraction(k**m) for k in range(n)] for m in range(n)]
    d = [0.0] * n
    for m in range(n):
        if c[m] == 0.0:
            continue
        scale = c[m] * x**m / math.factorial(m)
        for j in range(n):
            a_mj = sum((inv[j][k] * powers[m][k] for k in range(n)), Fraction(0))
            if a_mj:
                d[j] += scale * float(a_mj) / g ** (j + 1)
    return d


def lead_kernel(c: Sequence[float], ad: float, scale: float) -> list[float]:
    """scale · Σₘ cₘ bₘ(τ + d) in the basis bₘ(τ), ad = a·d (the kernel advanced by d):
    bₘ(τ + d) = e^(-ad) Σᵢ (ad)ⁱ/i! b_(m-i)(τ)."""
    n = len(c)
    out = [0.0] * n
    for j in range(n):
        acc = 0.0
        term = 1.0
        for m in range(j, n):
            if m > j:
                term *= ad / (m - j)
            acc += c[m] * term
        out[j] = scale * math.exp(-ad) * acc
    return out


def table_length(n: int, x: float) -> int:
    """Samples tabulated of the kernels and the transient shapes: aτ up to n + `TABLE_TAIL`."""
    return int((n + TABLE_TAIL) / x) + 1


def kernel_basis(n: int, x: float, steps: int) -> npt.NDArray[np.float64]:
    """bₘ(kT) for k < steps (rows) and m < n (columns), x = aT."""
    kk = np.arange(steps, dtype=float) * x
    basis = np.empty((steps, n))
    power = np.ones(steps)
    for m in range(n):
        if m:
            power = power * kk / m
        basis[:, m] = power * np.exp(-kk)
    return basis


def correlation_length(h_noise: npt.NDArray[np.float64], h_regressor: npt.NDArray[np.float64]) -> float:
    """1 + 2 Σ_(l≥1) ρ_n(l) ρ_r(l), at least 1: how much the variance of a least-squares estimate
    exceeds the white-noise formula when its regressor and its noise are white noise through the
    sampled kernels `h_regressor` and `h_noise` (ρ: their normalised autocorrelations)."""
    steps = len(h_noise)
    size = 1 << (2 * steps - 1).bit_length()
    fn = np.fft.rfft(h_noise, size)
    fr = np.fft.rfft(h_regressor, size)
    rho_n = np.fft.irfft(fn * np.conj(fn), size)[:steps] / float(h_noise @ h_noise)
    rho_r = np.fft.irfft(fr * np.conj(fr), size)[:steps] / float(h_regressor @ h_regressor)
    return float(max(1.0, 1.0 + 2.0 * float(rho_n[1:] @ rho_r[1:])))


def step_response(pole: float, gain: float, d: Sequence[float], steps: int) -> array[float]:
    """Σⱼ dⱼ yⱼ(k), k < steps, for the cascade's section outputs yⱼ under a unit step from sample 0
    with trapezoid half weight there (what the banks compute for it), k counted from sample 1."""
    n = len(d)
    s = [0.5 * gain ** (j + 1) for j in range(n)]
    out = array("d", bytes(8 * steps))
    for k in range(steps):
        u = 1.0
        for j in range(n):
            u = pole * s[j] + gain * u
            s[j] = u
        out[k] = sum(d[i] * s[i] for i in range(n))
    return out


def centre_gain(a: float, n: int, p: int) -> float:
    """|H(jω_c)| of H(s) = sᵖ aⁿ/(s+a)ⁿ at its peak ω_c = a √(p/(n-p)), (rad/s)ᵖ; a in rad/s."""
    wc = a * math.sqrt(p / (n - p))
    gain: float = wc**p * (a * a / (wc * wc + a * a)) ** (0.5 * n)
    return gain


@dataclass(frozen=True, slots=True, eq=False)
class BankDesign:
    """One filter bank (n sections per signal) for one sampling period.

    The coefficient vectors (length n) weight the n section outputs of a bank into a filtered value
    of its signal; p is the derivative order of H = sᵖF.

    Attributes:
        pole: r = e^(-aT) of each section.
        gain: 1 - r.
        coef_pm1: sᵖ⁻¹F.
        coef_p: sᵖF (= H).
        coef_pp1: sᵖ⁺¹F.
        coef_pp2: sᵖ⁺²F.
        coef_p_torque: sᵖF with the kernel advanced by the engine torque's lead.
        coef_p_motor: sᵖF with the kernel advanced by the motor torque's lead.
        energy_p: Σₖ hₖ² of sᵖF's sampled kernel (white-noise power gain), (rad/s)^(2p).
        energy_pp1: the same for sᵖ⁺¹F.
        energy_pm1: the same for sᵖ⁻¹F.
        energy_pm1_p: Σₖ hₖ h'ₖ of the sampled kernels of sᵖ⁻¹F and sᵖF.
        correlation_length: `correlation_length` of noise through sᵖ⁻¹F against a regressor
            through sᵖF, samples.
        step_p: sᵖF of the unit step from a stretch's first sample (`step_response`), one value
            per sample after it; zero beyond the table.
        step_pp1: the same for sᵖ⁺¹F.
        centre_gain: |H(jω)| at the band's centre, (rad/s)ᵖ.
    """

    pole: float
    gain: float
    coef_pm1: array[float]
    coef_p: array[float]
    coef_pp1: array[float]
    coef_pp2: array[float]
    coef_p_torque: array[float]
    coef_p_motor: array[float]
    energy_p: float
    energy_pp1: float
    energy_pm1: float
    energy_pm1_p: float
    correlation_length: float
    step_p: array[float]
    step_pp1: array[float]
    centre_gain: float


def design_bank(
    bandwidth_hz: float,
    n: int,
    p: int,
    dt_s: float,
    torque_lead_s: float = 0.0,
    motor_torque_lead_s: float = 0.0,
) -> BankDesign:
    """The bank of F(s) = aⁿ/(s+a)ⁿ, a = 2π `bandwidth_hz`, sampled every `dt_s`, for H = sᵖF;
    the two leads (s) advance the torques' kernels."""
    a = 2.0 * math.pi * bandwidth_hz
    x = a * dt_s
    pole = math.exp(-x)
    gain = -math.expm1(-x)
    cq = kernel_coefficients(n, p)
    cq1 = kernel_coefficients(n, p + 1)
    cqm = kernel_coefficients(n, p - 1)
    cq2 = kernel_coefficients(n, p + 2)
    # trapezoid weight T times the a^(q+1) of ψ⁽ᵠ⁾
    sx = dt_s * a ** (p + 1)
    sl = dt_s * a ** (p + 2)
    sl2 = dt_s * a ** (p + 3)
    sk = dt_s * a**p
    coef_p = [sx * c for c in cq]
    coef_pp1 = [sl * c for c in cq1]
    coef_pp2 = [sl2 * c for c in cq2]
    coef_pm1 = [sk * c for c in cqm]
    coef_p_torque = lead_kernel(cq, a * torque_lead_s, sx)
    coef_p_motor = lead_kernel(cq, a * motor_torque_lead_s, sx)
    # the same kernels sampled, for their energies and correlation
    steps = table_length(n, x)
    basis = kernel_basis(n, x, steps)
    hx = basis @ np.asarray(cq) * sx
    hl = basis @ np.asarray(cq1) * sl
    hk = basis @ np.asarray(cqm) * sk
    cascade_p = array("d", cascade_coefficients(coef_p, x))
    cascade_pp1 = array("d", cascade_coefficients(coef_pp1, x))
    return BankDesign(
        pole=pole,
        gain=gain,
        coef_pm1=array("d", cascade_coefficients(coef_pm1, x)),
        coef_p=cascade_p,
        coef_pp1=cascade_pp1,
        coef_pp2=array("d", cascade_coefficients(coef_pp2, x)),
        coef_p_torque=array("d", cascade_coefficients(coef_p_torque, x)),
        coef_p_motor=array("d", cascade_coefficients(coef_p_motor, x)),
        energy_p=float(hx @ hx),
        energy_pp1=float(hl @ hl),
        energy_pm1=float(hk @ hk),
        energy_pm1_p=float(hk @ hx),
        correlation_length=correlation_length(hk, hx),
        step_p=step_response(pole, gain, cascade_p, steps),
        step_pp1=step_response(pole, gain, cascade_pp1, steps),
        centre_gain=centre_gain(a, n, p),
    )
