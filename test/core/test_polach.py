"""The Polach curve (2.11)-(2.14) of Table B.1/B.2, against the seed's description of Fig 2.4."""

from __future__ import annotations

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.polach import V_REGULARISATION, PolachCurve, curves, slip_ratio


@pytest.fixture(scope="module")
def setup():
    p = load_parameters()
    return p, curves(p), p.masses.locomotive * p.environment.g / 8  # static wheel load Q


def test_zero_slip_gives_zero_adhesion_and_odd_symmetry(setup):
    _, c, Q = setup
    for curve in c.values():
        assert curve.adhesion_coefficient_at(Q, 0.0, 5.0) == 0.0
        lam = np.array([0.002, 0.02, 0.2])
        np.testing.assert_allclose(
            curve.adhesion_coefficient_at(Q, -lam, 5.0), -curve.adhesion_coefficient_at(Q, lam, 5.0)
        )


def test_friction_decays_from_mu0_to_mu_inf(setup):
    p, c, _ = setup
    for name, curve in c.items():
        level = p.level(name)
        assert curve.friction(0.0) == pytest.approx(level.mu_0)
        assert curve.friction(1e4) == pytest.approx(level.mu_0 * p.polach.mu_inf_over_mu_0)


def test_peaks_order_and_positions_as_fig_2_4(setup):
    """Fig 2.4: dry above wet above low above very low; peaks below mu_0; wet/dry peak at far
    smaller slip than low/very low (k_A, k_S = 1 versus 0.1-0.6)."""
    _, c, Q = setup
    peaks = {name: curve.peak(Q, 5.0) for name, curve in c.items()}
    mus = [peaks[n][1] for n in ("very_low", "low", "wet", "dry")]
    assert mus == sorted(mus)
    for name, (lam, mu) in peaks.items():
        assert 0.0 < lam < 0.2
        assert mu < c[name].mu_0
        # the maximum is a maximum: the curve falls on both sides
        assert c[name].adhesion_coefficient_at(Q, 0.8 * lam, 5.0) < mu
        assert c[name].adhesion_coefficient_at(Q, 1.25 * lam, 5.0) < mu
    assert peaks["wet"][0] < 0.5 * peaks["low"][0]
    assert peaks["dry"][0] < 0.5 * peaks["very_low"][0]


def test_peak_slip_ratio_falls_with_speed(setup):
    """Fig 2.5/5.4: at higher speed the same slip ratio is a larger slip velocity, so mu falls earlier."""
    _, c, Q = setup
    for curve in c.values():
        lams = [curve.peak(Q, v)[0] for v in (2.0, 5.0, 10.0, 20.0)]
        assert lams == sorted(lams, reverse=True)


def test_slope_matches_finite_difference(setup):
    _, c, Q = setup
    v_ref = 3.0
    s = np.array([-0.3, -0.01, 0.001, 0.01, 0.05, 0.3, 1.5])
    for curve in c.values():
        mu, slope, slope_ref = curve.coefficient_and_slope(Q, s, v_ref)
        np.testing.assert_allclose(mu, curve.adhesion_coefficient(Q, s / v_ref, s), rtol=1e-12)
        h = 1e-7
        fd = (
            curve.adhesion_coefficient(Q, (s + h) / v_ref, s + h)
            - curve.adhesion_coefficient(Q, (s - h) / v_ref, s - h)
        ) / (2 * h)
        np.testing.assert_allclose(slope, fd, rtol=1e-5, atol=1e-9)
        fd_ref = (
            curve.adhesion_coefficient(Q, s / (v_ref + h), s) - curve.adhesion_coefficient(Q, s / (v_ref - h), s)
        ) / (2 * h)
        np.testing.assert_allclose(slope_ref, fd_ref, rtol=1e-5, atol=1e-9)


def test_slip_ratio_regularisation_is_finite_at_rest_and_exact_when_moving():
    assert slip_ratio(0.1, 0.0) == pytest.approx(0.1 / V_REGULARISATION)
    assert slip_ratio(0.1, 1.39) == pytest.approx(0.1 / 1.39, rel=1e-3)  # 5 km/h: within 0.1 %


def test_small_creep_is_kalkers_linear_theory(setup):
    """(2.13)-(2.14) as lambda -> 0: mu_act Q -> (k_A + k_S) / 2 G a b C11 lambda, independent of the load,
    of mu_0 and of B. With k_A = k_S = 1 (wet, dry) that is Kalker's linear creep force G a b C11 lambda,
    the limit Polach's model is built to have; it pins the contact constant G pi a b C11 / 4 of (2.13)."""
    p, c, Q = setup
    k = p.polach
    lam = 1e-7
    for name, curve in c.items():
        level = p.level(name)
        expected = 0.5 * (level.k_A + level.k_S) * k.G * k.a * k.b * k.C1 * lam
        for load in (0.5 * Q, Q, 2.0 * Q):
            assert curve.adhesion_coefficient_at(load, lam, 5.0) * load == pytest.approx(expected, rel=1e-4), name
    for name in ("wet", "dry"):
        assert (p.level(name).k_A, p.level(name).k_S) == (1.0, 1.0)


def test_peak_is_the_maximum_of_the_curve():
    # the compiled grid + golden-section search against scipy's bounded scalar minimiser on the same curve
    from scipy.optimize import minimize_scalar

    p = load_parameters()
    for level in p.adhesion_levels:
        curve = PolachCurve(p.polach, level)
        for load, speed in [(50e3, 2.0), (110e3, 10.0), (130e3, 30.0)]:
            lam, mu = curve.peak(load, speed)
            assert mu == curve.adhesion_coefficient_at(load, lam, speed)
            found = minimize_scalar(
                lambda x: -curve.adhesion_coefficient_at(load, x, speed),
                bounds=(0.5 * lam, 2.0 * lam),
                method="bounded",
                options={"xatol": 1e-12},
            )
            assert mu >= -found.fun - 1e-12  # no higher point on the curve
            assert abs(lam - found.x) <= 1e-5 * lam  # the same creep (the top is flat: mu is quadratic)
