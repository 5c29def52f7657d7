"""Worn wheels: what a rolling-radius error does to the estimates, and the per-axle radius calibration."""

import dataclasses

import numpy as np
import pytest
import yaml

from loco_core.params import CONFIG_DIR, load_parameters
from loco_core.polach import curves
from loco_core.scenario import scenario_from_mapping
from loco_core.signals import STATUS_NOT_CONVERGED, Measurements
from loco_estimator.core import EstimatorConfig, radius_estimator
from loco_estimator.factory import estimator_parameters
from loco_estimator.metrics import SEED
from loco_estimator.radius import CreepModel, calibration_adhesion_limit, creep_cap_at, creep_interval
from loco_estimator.simplified import SimplifiedEstimator, static_normal_forces

DT = 1e-3
WEAR = (-0.01, 0.01, -0.01, 0.01)
"""+-1 %, alternating: the pattern of sec4_8 that misses the seed's slip-ratio figure by most."""


def test_a_light_sample_creeps_less_than_max_creep_on_any_rail(params):
    """On every level's curve (2.14), for wheel loads up to the heaviest static one and speeds up to 40 m/s,
    the creep at which the adhesion coefficient reaches the light-load limit is at most max_creep."""
    max_creep = EstimatorConfig().radius_max_creep
    static = static_normal_forces(params)
    limit = calibration_adhesion_limit(params, static, max_creep)
    assert 0.0 < limit < min(curve.peak(0.5 * float(static.max()), 40.0)[1] for curve in curves(params).values())
    for curve in curves(params).values():
        for wheel_load in 0.5 * static.max() * np.array([0.5, 0.8, 1.0]):
            for v in (5.0 / 3.6, 10.0, 40.0):
                assert curve.adhesion_coefficient_at(wheel_load, max_creep, v) >= limit - 1e-12


def _creep(params):
    static = static_normal_forces(params)
    return CreepModel(params, static, EstimatorConfig().radius_min_speed_mps), static


def test_the_creep_interval_brackets_the_true_creep_of_every_level_that_can_carry_mu(params):
    """For each level's curve, at creeps on its rising branch, the interval the calibration computes from mu
    alone contains that creep; where it is narrower than max_creep its midpoint is within max_creep / 2."""
    model, static = _creep(params)
    feasible = model.peak_mu * 1.03 + SEED.mu_error_simplified
    for curve in curves(params).values():
        for q in 0.5 * static:
            for v in (2.0, 8.0, 20.0):
                cap = creep_cap_at(model.speeds, model.creep_cap, v)
                assert cap < curve.peak(q, v)[0]  # the search stays on the rising branch
                for lam in np.linspace(0.05, 1.0, 6) * cap:
                    mu = float(curve.adhesion_coefficient_at(q, lam, v))
                    lo, hi = creep_interval(model.constants, feasible, cap, q, mu, v)
                    assert lo - 1e-9 <= lam <= hi + 1e-9
                    if hi - lo <= EstimatorConfig().radius_max_creep:
                        assert abs(0.5 * (lo + hi) - lam) <= 0.5 * EstimatorConfig().radius_max_creep
                    lo_n, hi_n = creep_interval(model.constants, feasible, cap, q, -mu, v)
                    assert (lo_n, hi_n) == (-hi, -lo)  # braking: the same, negative


def test_under_traction_only_wet_and_dry_loads_calibrate(params):
    """The wet and dry curves share their initial slope (k_A + k_S = 2): between the low level's peak and ~0.2 the
    creep is known to within max_creep without knowing which; on low or very low rail under load it is not."""
    model, static = _creep(params)
    feasible = model.peak_mu * 1.03 + SEED.mu_error_simplified
    q, v = 0.5 * static[0], 8.0
    cap = creep_cap_at(model.speeds, model.creep_cap, v)

    def width(mu):
        lo, hi = creep_interval(model.constants, feasible, cap, q, mu, v)
        return hi - lo

    max_creep = EstimatorConfig().radius_max_creep
    assert width(0.005) <= max_creep  # light load: every level
    assert not width(0.02) <= max_creep  # very low near its peak could carry it
    assert not width(0.05) <= max_creep  # low (its creep ~0.5 %) or wet/dry (~0.03 %)
    for mu in (0.08, 0.12, 0.18):
        assert width(mu) <= max_creep
    assert not width(0.29) <= max_creep  # at the wet peak


def _radius(initial=(1.0,) * 4, **overrides):
    """The calibration as the estimator builds it (loco_estimator.core.radius_estimator), from `initial` factors."""
    params = load_parameters()
    config = dataclasses.replace(EstimatorConfig(dt=DT), wheel_radius_factors=tuple(initial), **overrides)
    return radius_estimator(params, config, static_normal_forces(params))


def _feed(est, seconds, v, wheel, mu=np.zeros(4), accel=0.0, status=0, normal=np.full(4, 240e3), dv=0.0):
    """`seconds` of PCC periods at 1 kHz; the velocity (and every wheel) rising by dv per period."""
    learned = 0
    for k in range(int(round(seconds / DT))):
        learned |= est.update(v + k * dv, accel, np.asarray(wheel) * (1 + k * dv / v), normal, mu, status)
    return learned


def test_clean_light_fast_samples_calibrate_rate_limited_within_the_bounds():
    est = _radius()
    wheel = np.full(4, 5.0 / 1.01)  # every wheel 1 % larger than nominal, rolling at 5 m/s
    assert _feed(est, 1.0, 5.0, wheel, status=STATUS_NOT_CONVERGED) == 0
    assert _feed(est, 1.0, 1.0, wheel / 5.0) == 0  # below the minimum speed
    assert _feed(est, 1.0, 5.0, wheel, mu=np.array([0.005, 0.04, -0.04, 0.005])) == 0b1001  # 12, 21: low or wet?
    np.testing.assert_array_equal(est.samples, [100, 0, 0, 100])
    np.testing.assert_allclose(est.means[[0, 3]], 1.01, atol=2e-4)  # creep at mu 0.005 < 0.015 %
    rate = EstimatorConfig().radius_rate_limit_per_s
    np.testing.assert_allclose(est.factors[[0, 3]], 1.0 + rate * 1.0, rtol=1e-9)  # 1 s of learning: rate-limited
    _feed(est, 2.0, 5.0, wheel, mu=np.full(4, 0.005))
    np.testing.assert_allclose(est.factors, 1.01, atol=2e-4)
    # a factor beyond the bound is a re-profiling: such a sample is rejected, the factors stay
    bound = EstimatorConfig().radius_factor_bound
    assert _feed(est, 1.0, 5.0, np.full(4, 5.0 / (1 + 1.5 * bound)), mu=np.full(4, 0.005)) == 0
    np.testing.assert_allclose(est.factors, 1.01, atol=2e-4)
    est.reset()
    np.testing.assert_array_equal(est.factors, np.ones(4))
    with pytest.raises(ValueError, match="wheel radius factors"):
        _radius((1.0, 0.0, 1.0, 1.0))


def test_nothing_is_learned_while_an_axle_slips_nor_for_the_hold_after():
    """One axle's wheel accelerating away from the body (a slip's onset) stops every axle's learning, as does a
    wheel faster than the bound allows (macro-slip); learning resumes radius_slip_hold_s after the last sign."""
    config = EstimatorConfig()
    est = _radius()
    wheel = np.full(4, 5.0)
    assert _feed(est, 0.5, 5.0, wheel, mu=np.full(4, 0.005)) == 0b1111
    before = est.factors.copy()
    spinning = wheel.copy()
    learned = 0
    for k in range(200):  # axle 21 accelerates at 2 m/s^2 relative to the body
        spinning[2] = 5.0 + 2.0 * k * DT
        learned |= est.update(5.0, 0.0, spinning, np.full(4, 240e3), np.full(4, 0.005), 0)
    assert learned == 0
    np.testing.assert_array_equal(est.factors, before)
    spinning[2] = 5.0 * (1 + config.radius_factor_bound) + 0.3  # then holds a macro-slip at constant speed
    assert _feed(est, 2.0, 5.0, spinning, mu=np.full(4, 0.005)) == 0
    np.testing.assert_array_equal(est.factors, before)
    hold = config.radius_slip_hold_s
    assert _feed(est, hold - 0.05, 5.0, wheel, mu=np.full(4, 0.005)) == 0  # rolling again: the hold-off
    assert _feed(est, 0.1, 5.0, wheel, mu=np.full(4, 0.005)) == 0b1111


def test_a_slow_acceleration_difference_is_not_a_slip():
    """The slip test must let creep that follows the body's acceleration through: all wheels and the body
    accelerating together at 1 m/s^2 (a notch step) calibrate."""
    est = _radius()
    assert _feed(est, 0.5, 5.0, np.full(4, 5.0), mu=np.full(4, 0.1), accel=1.0, dv=1.0 * DT) == 0b1111


def _steady(params, k, omega_scale=np.ones(4), torque=0.0, v=5.0):
    stamp = k * 1_000_000
    omega = v * params.traction.R / params.geometry.r * omega_scale
    return Measurements(
        stamp_ns=stamp,
        motor_velocity=omega,
        motor_torque=np.full(4, torque),
        radar_speed=v,
        radar_stamp_ns=stamp,
        acceleration=0.0,
        pitch=0.0,
        pitch_rate=0.0,
    )


def test_given_factors_correct_the_outputs_consistently(params, reduced):
    """With factors eta: surface velocity eta v_dL, adhesion force F_a / eta, mu from it, and the coupler force
    that keeps (4.18) with the corrected forces; velocity and acceleration unchanged. (The wheels run 0.7 m/s
    above the radar so that both initialise from the radar, not from the radius-dependent wheel speed.)"""
    eta = np.array([1.01, 0.99, 1.005, 0.995])
    plain = SimplifiedEstimator(params, DT, reduced=reduced)
    corrected = SimplifiedEstimator(
        params, DT, reduced=reduced, config=EstimatorConfig(dt=DT, wheel_radius_factors=tuple(eta))
    )
    spinning = np.full(4, 5.7 / 5.0)
    for k in range(600):
        a = plain.step(_steady(params, k, omega_scale=spinning, torque=2000.0))
        b = corrected.step(_steady(params, k, omega_scale=spinning, torque=2000.0))
    assert (b.velocity, b.acceleration) == (a.velocity, a.acceleration)
    np.testing.assert_allclose(b.wheel_surface_velocity, eta * a.wheel_surface_velocity, rtol=1e-12)
    np.testing.assert_allclose(b.adhesion_force, a.adhesion_force / eta, rtol=1e-12)
    np.testing.assert_allclose(b.adhesion_coefficient, b.adhesion_force / b.normal_force, rtol=1e-12)
    np.testing.assert_allclose(
        b.coupler_force - a.coupler_force, np.sum(b.adhesion_force - a.adhesion_force), rtol=1e-9
    )


def test_coasting_calibrates_the_worn_wheels(params, reduced):
    """Coasting at 5 m/s on wheels worn by WEAR (the encoders turn 1 / (1 + e) as fast): the factors learn
    1 + e to within the calibration's creep bound plus the seed's velocity accuracy over the speed."""
    est = SimplifiedEstimator(params, DT, reduced=reduced, config=EstimatorConfig(dt=DT, wheel_radius_estimation=True))
    scale = 1.0 / (1.0 + np.array(WEAR))
    for k in range(3000):
        est.step(_steady(params, k, omega_scale=scale))
    tolerance = EstimatorConfig().radius_max_creep + SEED.velocity_error_mps / 5.0
    np.testing.assert_allclose(est.wheel_radius_factors, 1.0 + np.array(WEAR), atol=tolerance)


def _sec4_8(errors, **config):
    """Both estimators on sec4_8 with the wheels worn by `errors` and EstimatorConfig `config`: per kind the max
    slip-ratio error after 0.35 s, the slip-ratio bias after 8 s, the max adhesion-force error after convergence."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_estimator.full import FullEstimator

    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec4_8.yaml").read_text())
    data["wheel_radius_error"] = list(errors)
    scenario = scenario_from_mapping(data, f"sec4_8 worn {errors}")
    loop = OfflineLoop(scenario)
    est_config = dataclasses.replace(EstimatorConfig(dt=scenario.dt), **config)
    est_params = estimator_parameters(scenario, dataclasses.replace(loop.params, wheel_radius_error=(0.0,) * 4))
    loop.estimators = {
        "simplified": SimplifiedEstimator(est_params, scenario.dt, config=est_config),
        "full": FullEstimator(est_params, scenario.dt, config=est_config),
    }
    rec = loop.run()
    t = np.arange(scenario.periods) * scenario.dt
    truth = {n: np.array([getattr(x, n) for x in rec.truths]) for n in ("slip_ratio", "adhesion_force")}
    out = {}
    for kind, values in rec.estimates.items():
        slip = np.array([e.slip_ratio for e in values]) - truth["slip_ratio"]
        out[kind] = {
            "slip_max": np.abs(slip[t >= SEED.slip_convergence_s]).max(),
            "slip_bias_late": slip[t >= 8.0].mean(axis=0),
        }
    return out


@pytest.mark.slow
def test_worn_wheels_bias_sec4_8s_slip_ratios_and_known_radii_remove_it():
    """sec4_8 with WEAR, no calibration: the nominal-radius estimators' slip ratios are off by -e / (1 + e) in
    adhesion, and the maximum after 0.35 s is larger by about that bias than with the true factors (a
    calibration's result), which keep the seed's 0.026. (From the slowest wheel's start, before the rolling
    start took the wheels' mean, the worn maximum also exceeded 0.026.) With the calibration on (default) the
    bias only shrinks: sec4_8 runs on low rail, where the creep is known to 0.1 % only in its light-load
    stretches near 5 km/h."""
    worn = _sec4_8(WEAR, wheel_radius_estimation=False)
    known = _sec4_8(WEAR, wheel_radius_estimation=False, wheel_radius_factors=tuple(1.0 + e for e in WEAR))
    learning = _sec4_8(WEAR)
    bias = -np.array(WEAR) / (1 + np.array(WEAR))
    for kind in ("simplified", "full"):
        assert SEED.slip_error >= known[kind]["slip_max"]
        assert worn[kind]["slip_max"] >= known[kind]["slip_max"] + 0.9 * np.max(np.abs(bias))
        np.testing.assert_allclose(worn[kind]["slip_bias_late"], bias, atol=0.1 * 0.01)
        assert np.all(np.abs(learning[kind]["slip_bias_late"]) <= np.abs(bias) + 0.1 * 0.01)


@pytest.mark.slow
def test_a_calibration_while_coasting_keeps_a_later_slip_within_the_seeds_figure():
    """6 s coasting at 5 m/s on level track, then notch 8 on low adhesion (slip up to lambda 1.7), wheels worn by
    WEAR: with the calibration on, the slip-ratio error stays within the seed's 0.026 (without it, 0.029)."""
    from loco_offline.closed_loop import OfflineLoop

    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec4_8.yaml").read_text())
    data.update(
        {
            "wheel_radius_error": list(WEAR),
            "rail_angle_rad": 0.0,
            "initial_velocity_mps": 5.0,
            "duration_s": 9.0,
            "notch": [{"t": 0.0, "notch": 0}, {"t": 6.0, "notch": 8}],
            "estimator": {"kind": "simplified", "model_error": 0.02},
        }
    )
    scenario = scenario_from_mapping(data, "coast then slip")
    errors = {}
    for learn in (False, True):
        loop = OfflineLoop(scenario)
        config = dataclasses.replace(EstimatorConfig(dt=scenario.dt), wheel_radius_estimation=learn)
        loop.estimators = {
            "simplified": SimplifiedEstimator(estimator_parameters(scenario, loop.params), scenario.dt, config=config)
        }
        rec = loop.run()
        t = np.arange(scenario.periods) * scenario.dt
        error = np.abs(
            np.array([e.slip_ratio for e in rec.estimates["simplified"]]) - np.array([x.slip_ratio for x in rec.truths])
        )
        errors[learn] = error[t >= 6.0].max()
        if learn:
            factors = loop.estimators["simplified"].wheel_radius_factors
            tolerance = EstimatorConfig().radius_max_creep + SEED.velocity_error_mps / 5.0
            np.testing.assert_allclose(factors, 1.0 + np.array(WEAR), atol=tolerance)
    assert errors[False] > SEED.slip_error >= errors[True]


WEAR_PATTERNS = [(0.01, -0.01, 0.01, -0.01), (0.01,) * 4, (-0.01, 0.004, 0.009, -0.006)]
"""+-1 % on every axle: alternating, all larger, and four different values of both signs."""


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["simplified", "full"])
@pytest.mark.parametrize("wear", WEAR_PATTERNS)
def test_worn_closed_loop_learns_the_factors_and_keeps_them_through_an_adhesion_change(kind, wear):
    """sec5_6's first 8 s from 6 m/s (notch 8, wet then dry at 3 s, seed controller), wheels worn by `wear`:
    the velocity is within the seed's 0.008 m/s after 1 s and twice that after the 0.2 s settle time (the
    first sample's error is the slowest wheel's wear, unknowable then); the factors learn 1 + e to within
    max_creep plus the seed's velocity accuracy over the speed, are not reset by the adhesion change, and the
    slip-ratio bias after 4 s is within the same bound (without calibration it is ~e)."""
    from loco_offline.closed_loop import OfflineLoop

    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data.update(
        {
            "wheel_radius_error": list(wear),
            "initial_velocity_mps": 6.0,
            "duration_s": 8.0,
            "estimator": {"kind": kind, "model_error": 0.02},
        }
    )
    loop = OfflineLoop(scenario_from_mapping(data, "worn closed loop"))
    estimator = loop.estimators[kind]
    factors_at = {}
    step = estimator.step

    def logging_step(meas):
        if meas.stamp_ns in (3_000_000_000, 3_100_000_000):
            factors_at[meas.stamp_ns] = estimator.wheel_radius_factors
        return step(meas)

    estimator.step = logging_step
    rec = loop.run()
    t = np.arange(len(rec.truths)) * 1e-3
    v_error = np.abs(np.array([e.velocity for e in rec.estimates[kind]]) - np.array([x.velocity for x in rec.truths]))
    assert v_error[t >= EstimatorConfig().settle_time_s].max() <= 2 * SEED.velocity_error_mps
    assert v_error[t >= 1.0].max() <= SEED.velocity_error_mps
    tolerance = EstimatorConfig().radius_max_creep + SEED.velocity_error_mps / 6.0
    np.testing.assert_allclose(estimator.wheel_radius_factors, 1.0 + np.array(wear), atol=tolerance)
    before, after = factors_at[3_000_000_000], factors_at[3_100_000_000]
    np.testing.assert_allclose(before, 1.0 + np.array(wear), atol=tolerance)  # learned in the wet 3 s
    assert np.all(np.abs(after - before) <= 1e-3 * 0.1 * 0.01 + EstimatorConfig().radius_rate_limit_per_s * 0.1)
    slip = np.array([e.slip_ratio for e in rec.estimates[kind]]) - np.array([x.slip_ratio for x in rec.truths])
    assert np.all(np.abs(slip[t >= 4.0].mean(axis=0)) <= tolerance)
