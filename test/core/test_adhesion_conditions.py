"""interpolated_level: continuous adhesion conditions between (and beyond) Table B.2's four levels."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from loco_core.params import CONDITION_RANGE, POLACH_BOUNDS, AdhesionLevel, interpolated_level, load_parameters
from loco_core.polach import PolachCurve

PARAMS = load_parameters()
LEVELS = PARAMS.adhesion_levels
Q0 = 0.25 * (PARAMS.masses.locomotive * PARAMS.environment.g) / 2.0  # a static wheel load, N
FIELDS = tuple(POLACH_BOUNDS)


def _values(level: AdhesionLevel) -> tuple[float, ...]:
    return tuple(getattr(level, name) for name in FIELDS)


def test_an_integer_condition_is_that_level_bit_for_bit():
    for n, level in enumerate(LEVELS):
        for condition in (n, float(n)):
            got = interpolated_level(LEVELS, condition)
            assert got is level and got.name == ("very_low", "low", "wet", "dry")[n]


def test_between_two_levels_every_parameter_is_linear_and_named_by_its_condition():
    low, wet = LEVELS[1], LEVELS[2]
    got = interpolated_level(LEVELS, 1.25)
    assert got.name == "condition 1.25"
    for name in FIELDS:
        assert getattr(got, name) == pytest.approx(
            getattr(low, name) + 0.25 * (getattr(wet, name) - getattr(low, name)), rel=1e-15
        )
    # continuous at the levels: just beside an integer, just beside its parameters
    for n in range(1, 3):
        for side in (-1e-9, 1e-9):
            assert _values(interpolated_level(LEVELS, n + side)) == pytest.approx(_values(LEVELS[n]), rel=1e-7)


def test_the_peak_rises_strictly_with_the_condition_at_every_load_and_speed():
    """The family stays ordered: on a (Q, v) grid, the peak mu of (2.14) at each condition step of 0.05 over
    the whole CONDITION_RANGE is above the one before (by at least 1 %), and equals the level's at the integers."""
    loads = Q0 * np.array([0.3, 0.7, 1.0, 1.3, 1.7])
    speeds = np.array([0.0, 1.39, 5.0, 15.0, 40.0])
    conditions = np.round(np.arange(CONDITION_RANGE[0], CONDITION_RANGE[1] + 1e-9, 0.05), 10)
    peaks = np.array(
        [
            [
                [
                    PolachCurve(PARAMS.polach, interpolated_level(LEVELS, float(c))).peak(q, v, samples=400)[1]
                    for v in speeds
                ]
                for q in loads
            ]
            for c in conditions
        ]
    )
    rise = np.diff(peaks, axis=0) / peaks[:-1]
    assert rise.min() > 0.01, np.unravel_index(rise.argmin(), rise.shape)
    for n, level in enumerate(LEVELS):
        k = int(np.flatnonzero(np.isclose(conditions, n))[0])
        assert peaks[k, 2, 1] == PolachCurve(PARAMS.polach, level).peak(loads[2], speeds[1], samples=400)[1]


def test_below_very_low_and_above_dry_the_end_segments_go_on():
    leaves = interpolated_level(LEVELS, -0.5)  # Table B.2's low is twice very_low: half of very_low
    assert _values(leaves) == pytest.approx(tuple(0.5 * v for v in _values(LEVELS[0])), rel=1e-12)
    sand = interpolated_level(LEVELS, 4.0)  # wet and dry differ in mu_0 only
    assert sand.mu_0 == pytest.approx(LEVELS[3].mu_0 + (LEVELS[3].mu_0 - LEVELS[2].mu_0), rel=1e-12)
    assert (sand.k_A, sand.k_S, sand.B) == (LEVELS[3].k_A, LEVELS[3].k_S, LEVELS[3].B)
    assert sand.name == "condition 4.0" and leaves.name == "condition -0.5"


def test_extrapolation_clamps_each_parameter_into_its_physical_range():
    """Levels whose end segments leave POLACH_BOUNDS: below, mu_0 and B would go negative; above, k_A over 1."""
    steep = (
        AdhesionLevel("a", k_A=0.1, k_S=0.05, mu_0=0.03, B=0.1),
        AdhesionLevel("b", k_A=0.3, k_S=0.2, mu_0=0.1, B=0.6),
        AdhesionLevel("c", k_A=0.5, k_S=0.4, mu_0=0.3, B=0.6),
        AdhesionLevel("d", k_A=0.9, k_S=0.6, mu_0=0.7, B=0.6),
    )
    below = interpolated_level(steep, -0.5)
    assert below.mu_0 == POLACH_BOUNDS["mu_0"][0] and below.B == 0.0 and below.k_A == POLACH_BOUNDS["k_A"][0]
    assert below.k_S == POLACH_BOUNDS["k_S"][0]
    above = interpolated_level(steep, 4.0)
    assert above.k_A == 1.0 and above.mu_0 == 1.0 and above.k_S == pytest.approx(0.8) and above.B == 0.6
    for level in (below, above):
        for name, (low, high) in POLACH_BOUNDS.items():
            assert low <= getattr(level, name) <= high
    inside = interpolated_level(steep, 2.5)  # no clamping between levels
    assert inside.k_A == pytest.approx(0.7) and inside.mu_0 == pytest.approx(0.5)


@pytest.mark.parametrize("condition", [CONDITION_RANGE[0] - 1e-9, CONDITION_RANGE[1] + 1e-9, math.nan, math.inf])
def test_a_condition_outside_the_range_is_refused(condition):
    with pytest.raises(ValueError, match=r"adhesion condition must be within \[-0.5, 4\]"):
        interpolated_level(LEVELS, condition)


def test_the_ends_of_the_range_are_accepted_and_one_level_is_not_a_family():
    for condition in CONDITION_RANGE:
        interpolated_level(LEVELS, condition)
    with pytest.raises(ValueError, match="at least two levels"):
        interpolated_level(LEVELS[:1], 0.5)


def test_interpolated_levels_are_values_not_identities():
    """Two interpolations of one condition are equal (a dict key, a cache key), a different condition is not."""
    assert interpolated_level(LEVELS, 1.5) == interpolated_level(LEVELS, 1.5)
    assert interpolated_level(LEVELS, 1.5) != interpolated_level(LEVELS, 1.5000001)
    assert dataclasses.is_dataclass(interpolated_level(LEVELS, 2.5))
