"""The velocity at initialisation: the wheels' mean when they roll, the slowest under traction, and the warm start
after either source (the robustness sweep's velocity error in its first 0.6 s)."""

import numpy as np
import pytest

from loco_core.traction import max_motor_torque
from loco_estimator.core import ROLLING_TORQUE_FRACTION, EstimatorConfig, initial_wheel_speed
from loco_estimator.full import FullEstimator
from loco_estimator.simplified import SimplifiedEstimator
from estimator_samples import steady_sample

DT = 1e-3
V = 10.0
WEAR = np.array([0.008, -0.004, 0.006, -0.009])  # r_eff / r - 1 per axle: each wheel turns 1 / (1 + e) as fast


@pytest.fixture(scope="module", params=["simplified", "full"])
def estimator(request, params, reduced):
    cls = SimplifiedEstimator if request.param == "simplified" else FullEstimator
    return cls(params, DT, reduced=reduced)


def _worn_sample(params, k, torque, radar):
    """A train at V whose wheels, worn by WEAR, roll without creep: each nominal-radius surface speed V / (1 + e)."""
    m = steady_sample(params, k, v=V, torque=torque, radar_speed=radar)
    m.motor_velocity = V / (1.0 + WEAR) * params.traction.R / params.geometry.r
    return m


def test_rolling_wheels_give_their_mean_and_wheels_under_traction_the_slowest():
    surface = V / (1.0 + WEAR)
    speed, rolling = initial_wheel_speed(surface, np.zeros(4), 65.0)
    assert rolling and speed == pytest.approx(np.mean(surface), rel=1e-15)
    speed, rolling = initial_wheel_speed(surface, np.array([0.0, 0.0, 66.0, 0.0]), 65.0)
    assert not rolling and speed == np.min(surface)
    speed, rolling = initial_wheel_speed(surface, np.array([0.0, np.nan, 0.0, 0.0]), 65.0)
    assert not rolling and speed == np.min(surface)


def test_the_mean_of_four_worn_wheels_has_half_the_spread_of_one_and_no_bias():
    """Wears uniform in +-1 % on each axle (the robustness sweep's): the slowest wheel is the most worn one, biased
    by the lowest order statistic of four (-0.6 % of v); the mean is unbiased with sigma / 2 (0.29 %)."""
    rng = np.random.default_rng(5)
    wear = rng.uniform(-0.01, 0.01, size=(200_000, 4))
    surface = 1.0 / (1.0 + wear)  # v = 1
    mean_error = surface.mean(axis=1) - 1.0
    slowest_error = surface.min(axis=1) - 1.0
    sigma = 0.01 / np.sqrt(3.0)
    assert abs(mean_error.mean()) < 1e-4 and mean_error.std() == pytest.approx(sigma / 2.0, rel=0.01)
    assert slowest_error.mean() == pytest.approx(-0.006, abs=2e-4)
    assert np.sqrt(np.mean(mean_error**2)) < 0.5 * np.sqrt(np.mean(slowest_error**2))


def test_the_rolling_torque_is_creep_free_on_every_level(params):
    """At ROLLING_TORQUE_FRACTION x T_Mmax every Table B.2 curve carries the load at a creep below 1e-4 (very low,
    the most compliant: 8e-5), under a thirtieth of the spread of four wheels' mean wear (0.29 %): taking the
    wheels as rolling costs nothing."""
    from loco_core.polach import curves
    from loco_slip_control.reference import static_wheel_load

    torque = ROLLING_TORQUE_FRACTION * max_motor_torque(params.traction, params.geometry)
    q = static_wheel_load(params)
    mu = torque * params.traction.R / params.geometry.r / (2.0 * q)
    lam = np.logspace(-7, -2, 20001)
    for name, curve in curves(params).items():
        for v in (1.4, 10.0, 20.0):
            creep = lam[np.argmax(curve.adhesion_coefficient_at(q, lam, v) >= mu)]
            assert creep < 1e-4, (name, v, creep)


def test_a_rolling_start_takes_the_wheels_mean_whatever_one_radar_sample_says(estimator, params):
    """No torque, no slip: a radar sample 0.6 m/s off (6 sigma of the seed's radar, 3 of twice its noise) is noise,
    not a wheel slipping, and must not be the start (the check is for a wheel slipping under traction)."""
    estimator.reset()
    est = estimator.step(_worn_sample(params, 0, 0.0, V - 0.6))
    mean = np.mean(V / (1.0 + WEAR))
    # started on the mean; the first update moves it by the steady radar gain times the innovation, no more
    assert abs(est.velocity - mean) <= 1.01 * estimator._radar_gain * abs(V - 0.6 - mean)
    estimator.reset()
    est = estimator.step(_worn_sample(params, 0, 2000.0, V - 0.6))  # under traction: the radar, as before
    assert est.velocity == pytest.approx(V - 0.6, abs=1e-6)


def test_a_radar_start_is_warm_started_with_one_radar_samples_variance(estimator, params):
    """Started on one radar sample (a wheel slipping at the start), the radar's next samples are averaged in as a
    time-varying filter would with the prior variance sigma_radar^2: on exact samples after it, the error is the
    first sample's over n + 1. Without the warm start the steady gain (~0.0012) would take ~0.8 s per e-fold."""
    sigma = EstimatorConfig().sensor_noise.radar_speed_mps
    estimator.reset()
    first = V - 6.0 * sigma  # beyond wheel_speed_init_tolerance_mps of every wheel
    assert np.min(V / (1.0 + WEAR)) - first > EstimatorConfig().wheel_speed_init_tolerance_mps
    assert estimator.step(_worn_sample(params, 0, 2000.0, first)).velocity == pytest.approx(first, abs=1e-3)
    assert estimator.velocity_warm_start_active
    n = 100
    for k in range(1, n + 1):
        est = estimator.step(_worn_sample(params, k, 2000.0, V))
    assert abs(est.velocity - V) == pytest.approx(6.0 * sigma / (n + 1), rel=0.1)
