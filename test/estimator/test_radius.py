"""Worn wheels: what a rolling-radius error does to the estimates, and the per-axle radius calibration."""

import dataclasses

import numpy as np
import pytest
import yaml

from loco_core.params import CONFIG_DIR
from loco_core.polach import curves
from loco_core.scenario import scenario_from_mapping
from loco_core.signals import STATUS_NOT_CONVERGED, Measurements
from loco_estimator.core import EstimatorConfig
from loco_estimator.factory import estimator_parameters
from loco_estimator.metrics import SEED
from loco_estimator.radius import WheelRadiusEstimator, calibration_adhesion_limit
from loco_cli.radius_study import run_case
from loco_estimator.simplified import SimplifiedEstimator, static_normal_forces

DT = 1e-3
WEAR = (-0.01, 0.01, -0.01, 0.01)
"""+-1 %, alternating: the pattern of sec4_8 that misses the seed's slip-ratio figure by most."""


def test_a_calibration_sample_creeps_less_than_max_creep_on_any_rail(params):
    """On every level's curve (2.14), for wheel loads up to the heaviest static one and speeds up to 40 m/s,
    the creep at which the adhesion coefficient reaches the calibration limit is at most max_creep."""
    max_creep = EstimatorConfig().radius_max_creep
    static = static_normal_forces(params)
    limit = calibration_adhesion_limit(params, static, max_creep)
    assert 0.0 < limit < min(curve.peak(0.5 * float(static.max()), 40.0)[1] for curve in curves(params).values())
    for curve in curves(params).values():
        for wheel_load in 0.5 * static.max() * np.array([0.5, 0.8, 1.0]):
            for v in (5.0 / 3.6, 10.0, 40.0):
                assert curve.adhesion_coefficient_at(wheel_load, max_creep, v) >= limit - 1e-12


def test_only_clean_light_fast_samples_calibrate():
    est = WheelRadiusEstimator((1.0,) * 4, DT, 10.0, 1.4, 0.02)
    wheel = np.full(4, 5.0 / 1.01)                      # every wheel 1 % larger than nominal, rolling at 5 m/s
    est.update(5.0, wheel, np.full(4, 0.01), STATUS_NOT_CONVERGED)
    est.update(1.0, wheel, np.full(4, 0.01), 0)         # below the minimum speed
    est.update(5.0, wheel, np.array([0.01, 0.05, -0.05, 0.01]), 0)   # axles 12 and 21 under load
    np.testing.assert_array_equal(est.samples, [1, 0, 0, 1])
    np.testing.assert_allclose(est.factors, [1.01, 1.0, 1.0, 1.01], rtol=1e-12)
    # the first tau of qualifying samples is a plain average
    for rho in (1.02, 1.03):
        est.update(5.0, np.full(4, 5.0 / rho), np.zeros(4), 0)
    np.testing.assert_allclose(est.factors[0], np.mean([1.01, 1.02, 1.03]), rtol=1e-12)
    est.reset()
    np.testing.assert_array_equal(est.factors, np.ones(4))
    with pytest.raises(ValueError, match="wheel radius factors"):
        WheelRadiusEstimator((1.0, 0.0, 1.0, 1.0), DT, 10.0, 1.4, 0.02)


def _steady(params, k, omega_scale=np.ones(4), torque=0.0, v=5.0):
    stamp = k * 1_000_000
    omega = v * params.traction.R / params.geometry.r * omega_scale
    return Measurements(stamp_ns=stamp, motor_velocity=omega, motor_torque=np.full(4, torque), radar_speed=v,
                        radar_stamp_ns=stamp, acceleration=0.0, pitch=0.0, pitch_rate=0.0)


def test_given_factors_correct_the_outputs_consistently(params, reduced):
    """With factors eta: surface velocity eta v_dL, adhesion force F_a / eta, mu from it, and the coupler force
    that keeps (4.18) with the corrected forces; velocity and acceleration unchanged. (The wheels run 0.7 m/s
    above the radar so that both initialise from the radar, not from the radius-dependent wheel speed.)"""
    eta = np.array([1.01, 0.99, 1.005, 0.995])
    plain = SimplifiedEstimator(params, DT, reduced=reduced)
    corrected = SimplifiedEstimator(params, DT, reduced=reduced,
                                    config=EstimatorConfig(dt=DT, wheel_radius_factors=tuple(eta)))
    spinning = np.full(4, 5.7 / 5.0)
    for k in range(600):
        a = plain.step(_steady(params, k, omega_scale=spinning, torque=2000.0))
        b = corrected.step(_steady(params, k, omega_scale=spinning, torque=2000.0))
    assert (b.velocity, b.acceleration) == (a.velocity, a.acceleration)
    np.testing.assert_allclose(b.wheel_surface_velocity, eta * a.wheel_surface_velocity, rtol=1e-12)
    np.testing.assert_allclose(b.adhesion_force, a.adhesion_force / eta, rtol=1e-12)
    np.testing.assert_allclose(b.adhesion_coefficient, b.adhesion_force / b.normal_force, rtol=1e-12)
    np.testing.assert_allclose(b.coupler_force - a.coupler_force, np.sum(b.adhesion_force - a.adhesion_force),
                               rtol=1e-9)


def test_coasting_calibrates_the_worn_wheels(params, reduced):
    """Coasting at 5 m/s on wheels worn by WEAR (the encoders turn 1 / (1 + e) as fast): the factors learn
    1 + e to within the calibration's creep bound plus the seed's velocity accuracy over the speed."""
    est = SimplifiedEstimator(params, DT, reduced=reduced, config=EstimatorConfig(dt=DT, wheel_radius_estimation=True))
    scale = 1.0 / (1.0 + np.array(WEAR))
    for k in range(3000):
        est.step(_steady(params, k, omega_scale=scale))
    tolerance = EstimatorConfig().radius_max_creep + SEED.velocity_error_mps / 5.0
    np.testing.assert_allclose(est.wheel_radius_factors, 1.0 + np.array(WEAR), atol=tolerance)


@pytest.mark.slow
def test_worn_wheels_make_sec4_8_miss_the_slip_figure_and_known_radii_restore_it():
    """sec4_8 with WEAR: the nominal-radius estimators' slip ratios are off by -e / (1 + e) in adhesion and the
    maximum after 0.35 s exceeds the seed's 0.026 (in the first slip, where the bias grows like e (1 + lambda));
    given the true factors (a calibration's result) both are back to the unworn run's."""
    worn = run_case(WEAR)
    known = run_case(WEAR, give_factors=True)
    for kind in ("simplified", "full"):
        assert worn[kind]["slip_ratio_max_abs_error"] > SEED.slip_error
        np.testing.assert_allclose(worn[kind]["slip_ratio_bias_late"], -np.array(WEAR) / (1 + np.array(WEAR)),
                                   atol=0.1 * 0.01)
        assert known[kind]["slip_ratio_max_abs_error"] <= SEED.slip_error
        assert known[kind]["adhesion_force_max_abs_error_N"] <= SEED.adhesion_force_error_N


@pytest.mark.slow
def test_a_calibration_while_coasting_keeps_a_later_slip_within_the_seeds_figure():
    """6 s coasting at 5 m/s on level track, then notch 8 on low adhesion (slip up to lambda 1.7), wheels worn by
    WEAR: with the calibration on, the slip-ratio error stays within the seed's 0.026 (without it, 0.029)."""
    from loco_cli.closed_loop import OfflineLoop

    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec4_8.yaml").read_text())
    data.update({"wheel_radius_error": list(WEAR), "rail_angle_rad": 0.0, "initial_velocity_mps": 5.0,
                 "duration_s": 9.0, "notch": [{"t": 0.0, "notch": 0}, {"t": 6.0, "notch": 8}],
                 "estimator": {"kind": "simplified", "model_error": 0.02}})
    scenario = scenario_from_mapping(data, "coast then slip")
    errors = {}
    for learn in (False, True):
        loop = OfflineLoop(scenario)
        config = dataclasses.replace(EstimatorConfig(dt=scenario.dt), wheel_radius_estimation=learn)
        loop.estimators = {"simplified": SimplifiedEstimator(estimator_parameters(scenario, loop.params), scenario.dt,
                                                             config=config)}
        rec = loop.run()
        t = np.arange(scenario.periods) * scenario.dt
        error = np.abs(np.array([e.slip_ratio for e in rec.estimates["simplified"]])
                       - np.array([x.slip_ratio for x in rec.truths]))
        errors[learn] = error[t >= 6.0].max()
        if learn:
            factors = loop.estimators["simplified"].wheel_radius_factors
            tolerance = EstimatorConfig().radius_max_creep + SEED.velocity_error_mps / 5.0
            np.testing.assert_allclose(factors, 1.0 + np.array(WEAR), atol=tolerance)
    assert errors[False] > SEED.slip_error >= errors[True]
