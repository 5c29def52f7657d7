"""Slip-ratio reference adaptation (Section 5.5, Fig 5.4, (5.21), Algorithm 1)."""

import numpy as np
import pytest

from loco_core.polach import curves
from loco_slip_control.reference import (
    AdhesionLevelDetector,
    SlipRatioReference,
    plot_reference_curves,
    static_wheel_load,
)


def test_tables_match_polach_peak_at_grid_points(params, tables):
    # Golden section on a flat maximum locates lambda to ~sqrt(eps) relative; 1e-5 leaves margin.
    by_level = curves(params)
    for n, name in enumerate(tables.level_names):
        for i in (0, 10, 20):
            for j in (0, 14, 50, 200, 400):
                lam, mu = by_level[name].peak(tables.wheel_load[i], tables.velocity[j])
                assert tables.lambda_peak[n, i, j] == pytest.approx(lam, rel=1e-5)
                assert tables.mu_peak[n, i, j] == pytest.approx(mu, rel=1e-9)
                node = (tables.lambda_peak[n, i, j], tables.mu_peak[n, i, j])
                assert tables.peak(n, tables.wheel_load[i], tables.velocity[j]) == pytest.approx(node, rel=1e-12)


def test_tables_are_finite_and_monotone(tables):
    lam = tables.lambda_peak
    assert np.isfinite(lam).all() and np.isfinite(tables.mu_peak).all()
    assert (lam > 0).all() and (lam <= 1.0).all()
    # peak slip ratio falls with speed (friction decay (2.11)) and rises with wheel load (eps ~ lambda/Q (2.13))
    assert (np.diff(lam[:, :, 1:], axis=2) < 0).all()
    assert (np.diff(lam[:, :, 1:], axis=1) > 0).all()
    # at standstill there is no interior maximum: the search returns its bound (the wet/dry curves are
    # saturated there, flat to ~1e-14, so the bound is found to ~1e-7)
    np.testing.assert_allclose(lam[:, :, 0], 1.0, rtol=1e-6)
    # the levels' peak adhesion is ordered very_low < low < wet < dry everywhere
    assert (np.diff(tables.mu_peak, axis=0) > 0).all()


def test_interpolation_between_nodes_is_bounded_by_them(tables):
    q = 0.5 * (tables.wheel_load[9] + tables.wheel_load[10])
    v = 0.5 * (tables.velocity[100] + tables.velocity[101])
    lam, _ = tables.peak(1, q, v)
    corners = tables.lambda_peak[1, 9:11, 100:102]
    assert corners.min() <= lam <= corners.max()
    arr, _ = tables.peak_arrays(np.array([1]), np.array([q]), np.array([v]))
    assert arr[0] == pytest.approx(lam, rel=1e-12)
    # clamped outside the grid
    assert tables.peak(1, 1e9, 1e3) == pytest.approx((tables.lambda_peak[1, -1, -1], tables.mu_peak[1, -1, -1]))


def test_algorithm_1_detects_the_true_level_beyond_the_peak(params):
    # Polach-generated operating points beyond the peak (lambda = 1..4 lambda_peak), 2..35 m/s,
    # wheel loads 0.8..1.2 of static: the detector (from its initial level N = dry) finds the true one.
    rng = np.random.default_rng(5)
    by_level = curves(params)
    q0 = static_wheel_load(params)
    for n, name in enumerate(params.level_names):
        for _ in range(25):
            v = rng.uniform(2.0, 35.0)
            q = q0 * rng.uniform(0.8, 1.2)
            lam_peak, _ = by_level[name].peak(q, v)
            lam = lam_peak * rng.uniform(1.0, 4.0)
            mu = float(by_level[name].adhesion_coefficient_at(q, lam, v))
            detector = AdhesionLevelDetector(params)
            assert detector.update(mu, 2.0 * q, lam, v) == n, (name, v, q, lam)


def test_algorithm_1_follows_a_drop_and_a_rise(params):
    by_level = curves(params)
    q, v = static_wheel_load(params), 12.0
    detector = AdhesionLevelDetector(params)
    sequence = ["dry", "very_low", "low", "wet", "very_low"]
    for name in sequence:
        lam = 1.5 * by_level[name].peak(q, v)[0]
        mu = float(by_level[name].adhesion_coefficient_at(q, lam, v))
        assert params.level_names[detector.update(mu, 2 * q, lam, v)] == name


def test_expected_mu_vectorised_matches_each_curve(params):
    detector = AdhesionLevelDetector(params)
    by_level = curves(params)
    q, lam, v = 1.1e5, 0.03, 15.0
    expected = [float(by_level[name].adhesion_coefficient_at(q, lam, v)) for name in params.level_names]
    np.testing.assert_allclose(detector.expected(2 * q, lam, v), expected, rtol=1e-14)


def test_reference_scale_and_modes(params, tables):
    q, v = static_wheel_load(params), 12.0
    by_level = curves(params)
    lam = 2.0 * by_level["very_low"].peak(q, v)[0]
    mu = float(by_level["very_low"].adhesion_coefficient_at(q, lam, v))
    adaptive = SlipRatioReference(params, tables, mode="adaptive", scale={"very_low": 1.15})
    peak = tables.peak(0, q, v)[0]
    assert adaptive.update(mu, 2 * q, lam, v) == pytest.approx(1.15 * peak)
    single = SlipRatioReference(params, tables, mode="single_curve", single_level="low")
    assert single.update(mu, 2 * q, lam, v) == pytest.approx(tables.peak(1, q, v)[0])
    constant = SlipRatioReference(params, tables, mode="constant", constant=0.025)
    assert constant.update(mu, 2 * q, lam, v) == 0.025
    with pytest.raises(KeyError, match="unknown level"):
        SlipRatioReference(params, tables, scale={"icy": 1.0})


def test_fig_5_4_plot_is_written(tables, tmp_path):
    out = plot_reference_curves(tables, tmp_path / "fig5_4.png", scale={"very_low": 1.15})
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_static_wheel_load_and_the_table_load_grid(params, tables):
    """Q0 = m g / 8 with Table B.3's m = 97 720 kg; the tables span 0.5-1.5 Q0 in 21 rows (Q = F_N / 2)."""
    assert params.masses.locomotive == 97720.0
    q0 = static_wheel_load(params)
    assert q0 == pytest.approx(97720.0 * params.environment.g / 8.0, rel=1e-12)
    assert tables.wheel_load.size == 21
    assert tables.wheel_load[0] == pytest.approx(0.5 * q0) and tables.wheel_load[-1] == pytest.approx(1.5 * q0)
    assert tables.wheel_load[10] == pytest.approx(q0)


def test_algorithm_1_switches_at_the_midpoints(params):
    """Steps 3-7: from level n the detector moves up as soon as mu_hat exceeds (mu_n+1 + mu_n) / 2 of (5.21)
    and stays just below it; it moves down as soon as mu_hat is below (mu_n + mu_n-1) / 2."""
    q, v, lam = static_wheel_load(params), 12.0, 0.05
    detector = AdhesionLevelDetector(params)
    mu = detector.expected(2 * q, lam, v)
    assert np.all(np.diff(mu) > 0)
    for n in range(len(mu) - 1):
        middle = 0.5 * (mu[n] + mu[n + 1])
        for factor, level_from, expected in (
            (1 + 1e-6, n, n + 1),
            (1 - 1e-6, n, n),
            (1 - 1e-6, n + 1, n),
            (1 + 1e-6, n + 1, n + 1),
        ):
            detector.level = level_from
            assert detector.update(factor * middle, 2 * q, lam, v) == expected, (n, factor, level_from)


# ------------------------------------------------------------------ continuous conditions (kind robust)
@pytest.mark.parametrize("condition", [-0.3, 0.5, 1.5, 2.5, 3.6])
def test_continuous_reference_finds_the_peak_of_a_curve_between_or_beyond_the_levels(params, tables, condition):
    """mu_hat sampled from the true curve of `condition` at a slip where the curves differ: the continuous
    reference settles on that curve's own peak (the grid's interpolation, 0.1 condition apart: within 3 %),
    which Algorithm 1, snapping to one of the four levels, misses by more."""
    from loco_core.params import interpolated_level
    from loco_core.polach import PolachCurve
    from loco_slip_control.reference import SlipRatioReference

    true = PolachCurve(params.polach, interpolated_level(params.adhesion_levels, condition))
    q0, v = static_wheel_load(params), 6.0
    lam_true, _ = true.peak(q0, v)
    lam = 1.3 * lam_true  # beyond the peak: the curves tell apart
    mu = float(true.adhesion_coefficient_at(q0, lam, v))
    continuous = SlipRatioReference(params, tables, mode="continuous")
    levels = SlipRatioReference(params, tables, mode="adaptive")
    for _ in range(2000):  # 2 s: far beyond the filter's 0.2 s rise time
        continuous.update(mu, 2 * q0, lam, v)
        levels.update(mu, 2 * q0, lam, v)
    assert continuous.condition == pytest.approx(condition, abs=0.02)
    assert continuous.reference == pytest.approx(lam_true, rel=0.03)
    if not float(condition).is_integer():
        assert abs(levels.reference - lam_true) > abs(continuous.reference - lam_true)


def test_continuous_condition_holds_in_the_creep_region_and_falls_faster_than_it_rises(params, tables):
    from loco_slip_control.reference import FALL_TIME_S, RISE_TIME_S, SlipRatioReference

    q0, v = static_wheel_load(params), 6.0
    ref = SlipRatioReference(params, tables, mode="continuous")
    start = ref.condition
    ref.update(0.0005, 2 * q0, 1e-5, v)  # a tiny creep: every curve gives about the same mu
    assert ref.condition == start == 3.0  # starts at the highest named level, and holds
    very_low = curves(params)["very_low"]
    lam = 1.3 * very_low.peak(q0, v)[0]
    mu = float(very_low.adhesion_coefficient_at(q0, lam, v))
    steps_to = {}
    for direction, (target_mu, target) in {"fall": (mu, 0.0), "rise": (None, 3.0)}.items():
        if direction == "rise":
            dry = curves(params)["dry"]
            lam = 1.3 * dry.peak(q0, v)[0]
            target_mu = float(dry.adhesion_coefficient_at(q0, lam, v))
        begin = ref.condition
        for k in range(1, 5000):
            ref.update(target_mu, 2 * q0, lam, v)
            if abs(ref.condition - target) < 0.37 * abs(target - begin):  # one time constant
                steps_to[direction] = k
                break
    assert steps_to["fall"] * 1e-3 == pytest.approx(FALL_TIME_S, rel=0.1)
    assert steps_to["rise"] * 1e-3 == pytest.approx(RISE_TIME_S, rel=0.1)


@pytest.mark.parametrize("lam", [-0.004, -0.001, 0.0])
def test_continuous_condition_holds_where_mu_hat_is_above_every_curve(params, tables, lam):
    """mu_hat = 0.14 (a wet rail's pull) at a slip read at or below zero, as under worn wheels whose radius the
    estimator has not learned yet: no condition of the grid explains the point, so the reading
    holds, on wet as at the start, instead of rising to the grid's top (beyond dry), which would set the
    reference and the ceiling above the rail's when it drops."""
    q0, v = static_wheel_load(params), 4.8
    wet = curves(params)["wet"]
    lam_wet = 1.3 * wet.peak(q0, v)[0]
    mu_wet = float(wet.adhesion_coefficient_at(q0, lam_wet, v))
    ref = SlipRatioReference(params, tables, mode="continuous")
    for _ in range(2000):
        ref.update(mu_wet, 2 * q0, lam_wet, v)
    assert ref.condition == pytest.approx(2.0, abs=0.02)  # wet, read beyond its peak
    for _ in range(2000):  # 2 s: ten rise times
        ref.update(0.14, 2 * q0, lam, v)
    assert ref.condition == pytest.approx(2.0, abs=0.02)


def test_continuous_condition_follows_a_drop_as_fast_as_algorithm_1(params, tables):
    """A drop from wet to very low, read beyond the very low peak: Algorithm 1 steps to very low in a period;
    the continuous reading is within half a level of it in 10 ms. With the earlier 20 ms fall time it took
    about 35 ms, and in the sweep's drops to very low at 2.4-5 m/s the slip then ran to 1.1 m/s where
    Algorithm 1's stayed below 0.87 (docs/controller.md)."""
    q0, v = static_wheel_load(params), 4.8
    wet, very_low = curves(params)["wet"], curves(params)["very_low"]
    continuous = SlipRatioReference(params, tables, mode="continuous")
    lam_wet = 1.3 * wet.peak(q0, v)[0]
    for _ in range(2000):
        continuous.update(float(wet.adhesion_coefficient_at(q0, lam_wet, v)), 2 * q0, lam_wet, v)
    lam = 1.3 * very_low.peak(q0, v)[0]
    mu = float(very_low.adhesion_coefficient_at(q0, lam, v))
    for _ in range(10):
        continuous.update(mu, 2 * q0, lam, v)
    assert continuous.condition < 0.5
