"""The default law's filter design: kernels, their cascade form, energies, correlation, transients.

Checked against independent computations (the kernels from numpy polynomials, the bank run as
its recursion, the continuous filter's frequency response and Parseval energies) and hand-worked
values.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import numpy.typing as npt
import pytest
from numpy.polynomial import Polynomial

from firmware_py.laws.filter_design import (
    TABLE_TAIL,
    _pascal_inverse,
    cascade_coefficients,
    centre_gain,
    correlation_length,
    design_bank,
    kernel_basis,
    kernel_coefficients,
    lead_kernel,
    step_response,
    table_length,
)

#: (bandwidth_hz, n, p, dt_s): the default design first, then other admissible ones.
DESIGNS = [(2.5, 7, 2, 0.01), (3.0, 6, 1, 0.005), (2.5, 9, 2, 0.02), (0.5, 5, 1, 0.01)]


def kernel(a: float, n: int, q: int) -> Polynomial:
    """P with ψ⁽ᵠ⁾(τ) = P(τ) e^(-aτ) for ψ = aⁿ τⁿ⁻¹/(n-1)! e^(-aτ), built from polynomials."""
    poly = Polynomial([0.0] * (n - 1) + [a**n / math.factorial(n - 1)])
    for _ in range(q):
        poly = poly.deriv() - a * poly
    return poly


def sampled(a: float, n: int, q: int, dt_s: float, steps: int) -> npt.NDArray[np.float64]:
    """T ψ⁽ᵠ⁾(kT), k < steps: the trapezoid weights of sᵠF (the kernel vanishes at τ = 0)."""
    poly = kernel(a, n, q)
    tau = np.arange(steps) * dt_s
    return np.asarray(dt_s * poly(tau) * np.exp(-a * tau), dtype=np.float64)


def bank_response(
    d: list[float] | np.ndarray, pole: float, gain: float, w_rad: float, dt_s: float
) -> complex:
    """Frequency response of Σⱼ dⱼ (section j's output) of the cascade y <- r y + (1-r) u at ω."""
    z = complex(np.exp(1j * w_rad * dt_s))
    section = gain / (1.0 - pole / z)
    return sum((c * section ** (j + 1) for j, c in enumerate(d)), 0j)


@pytest.mark.parametrize(("n", "q"), [(7, 0), (7, 1), (7, 2), (7, 3), (9, 2)])
def test_kernel_coefficients_are_the_derivatives(n: int, q: int) -> None:
    """Σ c⁽ᵠ⁾_m b_m is the q-th derivative of ψ = a b_(n-1) (divided by a^(q+1)); checked numerically."""
    a = 7.0

    def value(tau: float, coefficients: list[float]) -> float:
        return sum(
            c * (a * tau) ** m / math.factorial(m) * math.exp(-a * tau) for m, c in enumerate(coefficients)
        )

    lower = kernel_coefficients(n, q)
    higher = kernel_coefficients(n, q + 1)
    h = 1e-5
    for tau in (0.05, 0.3, 0.9, 1.7):
        numeric = (value(tau + h, lower) - value(tau - h, lower)) / (2 * h) * a**q
        assert numeric == pytest.approx(value(tau, higher) * a ** (q + 1), rel=1e-6, abs=1e-9)
        poly = kernel(a, n, q + 1)
        assert poly(tau) * math.exp(-a * tau) == pytest.approx(value(tau, higher) * a ** (q + 2), rel=1e-9)
    # the kernels used vanish at τ = 0 (no weight on the newest sample's trapezoid end)
    assert kernel_coefficients(n, q)[0] == 0.0


def test_kernel_coefficients_by_hand() -> None:
    # ψ = a b_2 (n = 3); ψ' = a² (b_1 - b_2); ψ'' = a³ (b_0 - 2 b_1 + b_2)
    assert kernel_coefficients(3, 0) == [0.0, 0.0, 1.0]
    assert kernel_coefficients(3, 1) == [0.0, 1.0, -1.0]
    assert kernel_coefficients(3, 2) == [1.0, -2.0, 1.0]


@pytest.mark.parametrize("n", [1, 2, 5, 7, 12])
def test_pascal_inverse_is_exact(n: int) -> None:
    inv = _pascal_inverse(n)
    for k in range(n):
        for i in range(n):
            total = sum((Fraction(math.comb(k + j, j)) * inv[j][i] for j in range(n)), Fraction(0))
            assert total == (1 if i == k else 0)


@pytest.mark.parametrize(("bandwidth_hz", "n", "p", "dt_s"), DESIGNS)
def test_cascade_reproduces_the_kernel_sample_by_sample(
    bandwidth_hz: float, n: int, p: int, dt_s: float
) -> None:
    """Σ dⱼ (section j's impulse response) = Σ cₘ bₘ(kT) for every k: the bank run as its recursion."""
    a = 2.0 * math.pi * bandwidth_hz
    x = a * dt_s
    r = math.exp(-x)
    g = 1.0 - r
    for q in (p - 1, p, p + 1, p + 2):
        c = kernel_coefficients(n, q)
        d = cascade_coefficients(c, x)
        states = [0.0] * n
        for k in range(200):
            u = 1.0 if k == 0 else 0.0
            for j in range(n):
                u = r * states[j] + g * u
                states[j] = u
            expected = sum(cm * (k * x) ** m / math.factorial(m) * math.exp(-k * x) for m, cm in enumerate(c))
            got = sum(dj * s for dj, s in zip(d, states, strict=True))
            assert got == pytest.approx(expected, rel=1e-8, abs=1e-11 * max(map(abs, c)))


def test_lead_kernel_is_the_kernel_evaluated_later() -> None:
    # Σ out_j b_j(τ) must equal scale · Σ c_m b_m(τ + d), b_m(τ) = τᵐ/m! e^(-τ) (a = 1)
    def b(m: int, tau: float) -> float:
        return tau**m / math.factorial(m) * math.exp(-tau)

    c = [0.3, -1.2, 0.0, 2.5, -0.7, 1.1, 0.4]
    out = lead_kernel(c, 0.35, 2.0)
    for tau in (0.0, 0.1, 0.9, 3.0, 7.5):
        shifted = 2.0 * sum(cm * b(m, tau + 0.35) for m, cm in enumerate(c))
        assert sum(o * b(j, tau) for j, o in enumerate(out)) == pytest.approx(shifted, rel=1e-12, abs=1e-15)
    assert lead_kernel(c, 0.0, 2.0) == [2.0 * cm for cm in c]


def test_table_length_and_basis() -> None:
    x = 2.0 * math.pi * 2.5 * 0.01
    assert table_length(7, x) == int(47.0 / x) + 1 == 300
    assert TABLE_TAIL == 40.0
    basis = kernel_basis(4, 0.3, 50)
    assert basis.shape == (50, 4)
    for k in (0, 1, 17, 49):
        for m in range(4):
            tau = 0.3 * k
            assert basis[k, m] == pytest.approx(
                tau**m / math.factorial(m) * math.exp(-tau), rel=1e-13, abs=0.0
            )


def test_correlation_length_by_hand() -> None:
    # white kernels: no correlation, 1
    assert correlation_length(np.array([1.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])) == 1.0
    # both geometric, ρ(l) = rˡ: 1 + 2 Σ r²ˡ = (1 + r²)/(1 - r²) (the table long enough to end it)
    r = 0.8
    h = np.array([r**k for k in range(400)])
    assert correlation_length(h, h) == pytest.approx((1 + r * r) / (1 - r * r), rel=1e-12)
    # [1, -1] against [1, 1]: ρ(1) = -1/2 and +1/2, 1 - 1/2; never below 1
    assert correlation_length(np.array([1.0, -1.0]), np.array([1.0, 1.0])) == 1.0
    # [1, -1] against itself: 1 + 2/4
    assert correlation_length(np.array([1.0, -1.0]), np.array([1.0, -1.0])) == pytest.approx(1.5, rel=1e-14)


def test_correlation_length_against_direct_sums() -> None:
    rng = np.random.default_rng(7)
    hn = rng.normal(size=37)
    hr = np.convolve(rng.normal(size=37), np.ones(5))[:37]
    rho_n = np.correlate(hn, hn, "full")[36:] / (hn @ hn)
    rho_r = np.correlate(hr, hr, "full")[36:] / (hr @ hr)
    expected = max(1.0, 1.0 + 2.0 * float(rho_n[1:] @ rho_r[1:]))
    assert correlation_length(hn, hr) == pytest.approx(expected, rel=1e-12)


def test_centre_gain_is_the_peak_of_the_band_pass() -> None:
    # by hand: n = 2, p = 1, a = 2: ω_c = a, |H| = a · a²/(2a²) = 1
    assert centre_gain(2.0, 2, 1) == pytest.approx(1.0, rel=1e-15)
    a, n, p = 2.0 * math.pi * 2.5, 7, 2
    w = np.linspace(0.01, 10.0 * a, 200_001)
    mag = w**p * (a * a / (w * w + a * a)) ** (0.5 * n)
    assert centre_gain(a, n, p) == pytest.approx(float(mag.max()), rel=1e-9)
    assert float(w[mag.argmax()]) == pytest.approx(a * math.sqrt(p / (n - p)), rel=1e-4)


def test_step_response_by_hand() -> None:
    # one section (n = 1), d = [1]: the state starts at g/2 and follows y <- r y + g
    r, g = 0.6, 0.4
    shape = step_response(r, g, [1.0], 4)
    y = 0.5 * g
    for k in range(4):
        y = r * y + g
        assert shape[k] == pytest.approx(y, rel=1e-15)


@pytest.mark.parametrize(("bandwidth_hz", "n", "p", "dt_s"), DESIGNS)
def test_design_kernels_energies_and_shapes(bandwidth_hz: float, n: int, p: int, dt_s: float) -> None:
    d = design_bank(bandwidth_hz, n, p, dt_s)
    a = 2.0 * math.pi * bandwidth_hz
    x = a * dt_s
    steps = table_length(n, x)
    assert d.pole == pytest.approx(math.exp(-x), rel=1e-15)
    assert d.pole + d.gain == pytest.approx(1.0, rel=1e-15)
    h = {q: sampled(a, n, q, dt_s, steps) for q in (p - 1, p, p + 1)}
    # the energies are those of the independently sampled kernels ...
    assert d.energy_p == pytest.approx(float(h[p] @ h[p]), rel=1e-10)
    assert d.energy_pp1 == pytest.approx(float(h[p + 1] @ h[p + 1]), rel=1e-10)
    assert d.energy_pm1 == pytest.approx(float(h[p - 1] @ h[p - 1]), rel=1e-10)
    # ... and, by Parseval, T/(2π) ∫|ωᵠ F(jω)|² dω = T a^(2q+1) B(q+½, n-q-½)/(2π)
    for q, energy in ((p - 1, d.energy_pm1), (p, d.energy_p), (p + 1, d.energy_pp1)):
        beta = math.gamma(q + 0.5) * math.gamma(n - q - 0.5) / math.gamma(n)
        assert energy == pytest.approx(dt_s * a ** (2 * q + 1) * beta / (2.0 * math.pi), rel=1e-6)
    # a kernel against its own derivative: T ∫ ψ⁽ᵖ⁻¹⁾ψ⁽ᵖ⁾ = T [ψ⁽ᵖ⁻¹⁾²/2] = 0
    assert abs(d.energy_pm1_p) < 1e-10 * math.sqrt(d.energy_pm1 * d.energy_p)
    assert d.correlation_length == pytest.approx(correlation_length(h[p - 1], h[p]), rel=1e-9)
    assert d.correlation_length > 1.0
    # the transient shapes: the trapezoid sum over the unit step from the first sample (half weight)
    assert len(d.step_p) == len(d.step_pp1) == steps
    weights = np.ones(steps + 1)
    weights[0] = 0.5
    for q, shape in ((p, d.step_p), (p + 1, d.step_pp1)):
        kern = sampled(a, n, q, dt_s, steps + 1)
        peak = max(map(abs, shape))
        for k in (0, 1, 5, steps // 3, steps - 1):
            expected = float(kern[: k + 2][::-1] @ weights[: k + 2])
            assert shape[k] == pytest.approx(expected, abs=1e-9 * peak)
    # by the table's end each shape has settled at its bank's DC gain (zero for the continuous
    # band-pass; the sampled kernel's small leak, `test_design_banks_realise_the_filters`)
    assert d.step_p[-1] == pytest.approx(sum(d.coef_p), abs=1e-10 * max(map(abs, d.step_p)))
    assert d.step_pp1[-1] == pytest.approx(sum(d.coef_pp1), abs=1e-10 * max(map(abs, d.step_pp1)))


@pytest.mark.parametrize(("bandwidth_hz", "n", "p", "dt_s"), DESIGNS)
def test_design_banks_realise_the_filters(bandwidth_hz: float, n: int, p: int, dt_s: float) -> None:
    """Each coefficient vector on the bank has exactly the response of its sampled kernel
    T Σₖ ψ⁽ᵠ⁾(kT + d) e^(-jωkT), and that is (jω)ᵠ aⁿ/(jω+a)ⁿ e^(jωd) up to the trapezoid rule's
    error, which grows as fewer of the kernel's derivatives vanish at τ = 0 (q close to n)."""
    lead_t, lead_m = 0.004, 0.0015
    d = design_bank(bandwidth_hz, n, p, dt_s, lead_t, lead_m)
    a = 2.0 * math.pi * bandwidth_hz
    steps = table_length(n, a * dt_s) + 200
    cases = [
        (d.coef_pm1, p - 1, 0.0, 1e-6),
        (d.coef_p, p, 0.0, 1e-6),
        (d.coef_pp1, p + 1, 0.0, 1e-4),
        (d.coef_pp2, p + 2, 0.0, 1e-3),
        (d.coef_p_torque, p, lead_t, 1e-6),
        (d.coef_p_motor, p, lead_m, 1e-6),
    ]
    for coef, q, lead, tol in cases:
        assert len(coef) == n
        scale = centre_gain(a, n, q)
        poly = kernel(a, n, q)
        tau = np.arange(steps) * dt_s + lead
        h = dt_s * poly(tau) * np.exp(-a * tau)
        for w in (0.0, 0.3 * a, a, 2.0 * a):
            got = bank_response(list(coef), d.pole, d.gain, w, dt_s)
            dtft = complex(h @ np.exp(-1j * w * dt_s * np.arange(steps)))
            assert abs(got - dtft) < 1e-9 * scale, (q, lead, w / a)
            want = (1j * w) ** q * a**n / (1j * w + a) ** n * np.exp(1j * w * lead)
            assert abs(got - want) < tol * scale, (q, lead, w / a)
        # each section passes DC at unit gain: F has unit DC gain, the band-passes (nearly) none
        dc = sum(coef)
        assert dc == pytest.approx(1.0 if q == 0 else 0.0, abs=tol * scale)
    assert d.centre_gain == centre_gain(a, n, p)


def test_no_lead_gives_the_plain_kernel() -> None:
    d0 = design_bank(2.5, 7, 2, 0.01)
    assert list(d0.coef_p_torque) == list(d0.coef_p) == list(d0.coef_p_motor)
