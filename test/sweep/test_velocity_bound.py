"""The ideal-estimator bound on the velocity target (loco_sweep.velocity_bound): its running mean and its
probabilities against closed forms."""

import math

import numpy as np
import pytest

from loco_sweep.velocity_bound import bound, within_probabilities


def test_with_a_flat_prior_the_error_at_n_samples_is_the_radar_mean_and_its_spread_sigma_over_root_n():
    """sigma_0 -> infinity (r -> 0): the error after n samples is the mean of n radar errors, N(0, sigma^2 / n);
    counted at the one sample at 0.2 s, the share within 1.96 sigma / sqrt(n) is 95 %."""
    sigma, n = 0.2, 200
    limit = 1.96 * sigma / math.sqrt(n)
    p = within_probabilities(0.0, 1e9, sigma, 0.0, n, 1e-3, limit, 20000, np.random.default_rng(3), starts=(0.2,))
    assert p[0] == pytest.approx(0.95, abs=0.01)  # binomial spread of 20000 draws: 0.0015


def test_a_start_error_the_prior_trusts_is_kept_and_one_it_does_not_is_averaged_away():
    rng = np.random.default_rng(4)
    # a tight prior (r = 1e6) holds a start 0.02 off through 0.5 s: never within 0.016 m/s
    assert within_probabilities(0.02, 1e-4, 0.1, 0.0, 500, 1e-3, 0.016, 500, rng, starts=(0.2, 0.5)) == [0.0, 0.0]
    # a quiet radar removes it at once
    assert within_probabilities(0.02, 0.03, 1e-5, 0.0, 500, 1e-3, 0.016, 500, rng, starts=(0.2,)) == [1.0]


def test_bound_reads_each_cases_own_noise_speed_and_wear():
    record = {
        "id": "a",
        "status": "ok",
        "factors": {"noise_scale": 0.5},
        "scenario": {
            "initial_velocity_mps": 10.0,
            "wheel_radius_error": [0.01, 0.01, 0.01, 0.01],
            "noise": {"radar_speed_mps": 0.05},
            "duration_s": 1.0,
            "pcc_rate_hz": 1000.0,
            "estimator": {"kind": "simplified"},
        },
    }
    (case,) = bound([record, {"id": "b", "status": "failed"}], runs=200)
    assert case["start_error_mps"] == pytest.approx(10.0 * (1.0 / 1.01 - 1.0), rel=1e-12)
    assert 0.0 <= case["probabilities"][0.2] <= case["probabilities"][0.5] <= case["probabilities"][1.0] <= 1.0
