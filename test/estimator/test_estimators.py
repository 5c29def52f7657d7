"""The per-period step: initialisation, invalid inputs, flags, and agreement with the filter matrices."""

import math

import numpy as np
import pytest

from loco_core.signals import (
    STATUS_OK,
    STATUS_IMU_INVALID,
    STATUS_MEASUREMENT_REJECTED,
    STATUS_MOTOR_INVALID,
    STATUS_NOT_CONVERGED,
    STATUS_RADAR_INVALID,
    STATUS_RADAR_STALE,
)
from loco_estimator.core import EstimatorConfig
from loco_estimator.full import FullEstimator
from loco_estimator.simplified import SimplifiedEstimator
from estimator_samples import steady_sample

DT = 1e-3


@pytest.fixture(scope="module", params=["simplified", "full"])
def estimator(request, params, reduced):
    cls = SimplifiedEstimator if request.param == "simplified" else FullEstimator
    return cls(params, DT, reduced=reduced)


def _finite(est):
    values = [est.velocity, est.acceleration, est.rail_angle, est.coupler_force]
    arrays = [
        est.adhesion_force,
        est.normal_force,
        est.adhesion_coefficient,
        est.slip_ratio,
        est.wheel_surface_velocity,
    ]
    return all(math.isfinite(x) for x in values) and all(np.all(np.isfinite(a)) for a in arrays)


def _run(estimator, params, n, start=0, **overrides):
    est = None
    for k in range(start, start + n):
        est = estimator.step(steady_sample(params, k, **overrides))
    return est


def test_steady_running_estimates(estimator, params):
    """Constant speed and torque: F_a -> T_M R / r (4.61), slip -> 0, mu = F_a / F_N, flags clear."""
    estimator.reset()
    est = _run(estimator, params, 1500)
    assert est.status == STATUS_OK
    np.testing.assert_allclose(est.adhesion_force, 2000.0 * params.traction.R / params.geometry.r, rtol=1e-3)
    np.testing.assert_allclose(est.velocity, 5.0, atol=1e-3)
    assert np.all(np.abs(est.slip_ratio) < 1e-3)
    np.testing.assert_allclose(est.adhesion_coefficient, est.adhesion_force / est.normal_force, rtol=1e-12)
    np.testing.assert_allclose(est.rail_angle, 0.0175 - 0.0, atol=1e-3)


def test_radar_anchors_the_velocity_against_an_accelerometer_bias(estimator, params):
    """A constant accelerometer offset b at constant speed: only the radar row tells it from a real
    acceleration. b = 0.01 m/s^2 is the sensor's noise sigma in sec4_8 (a 1 mrad mounting tilt gives
    g 1e-3). With the radar weighted as (4.51)/(4.42) (R = 10 against the accelerometer's 5) the
    velocity error settles at 0.81 s x b (0.0081 m/s) within 5 s; the bound is 1 s x b. A radar
    R 10 times larger gives ~2.6 s x b, 100 times larger 0.058 m/s at 10 s and still growing.
    sec4_8 cannot show this: its accelerometer is unbiased, so a less trusted radar only lowers the
    velocity error there (0.0017 m/s with R x 100)."""
    estimator.reset()
    bias = 0.01
    at_5_s = _run(estimator, params, 5000, acceleration=bias).velocity - 5.0
    at_10_s = _run(estimator, params, 5000, start=5000, acceleration=bias).velocity - 5.0
    assert 0.0 < at_10_s <= 1.0 * bias
    assert abs(at_10_s - at_5_s) <= 0.02 * at_10_s


def test_not_converged_flag_until_settle_time(estimator, params):
    estimator.reset()
    first = estimator.step(steady_sample(params, 0))
    assert first.status & STATUS_NOT_CONVERGED
    est = _run(estimator, params, 250, start=1)
    assert not est.status & STATUS_NOT_CONVERGED


@pytest.mark.parametrize(
    "field,value,flag",
    [
        ("radar_speed", float("nan"), STATUS_RADAR_INVALID),
        ("acceleration", float("nan"), STATUS_IMU_INVALID),
        ("pitch", float("nan"), STATUS_IMU_INVALID),
    ],
)
def test_invalid_scalar_inputs_are_flagged_and_skipped(estimator, params, field, value, flag):
    estimator.reset()
    _run(estimator, params, 500)
    beta_before = estimator.rail_angle
    for k in range(500, 700):
        est = estimator.step(steady_sample(params, k, **{field: value}))
        assert est.status & flag
        assert _finite(est)
    if field == "pitch":
        assert estimator.rail_angle == beta_before  # the rail-angle filter holds
    np.testing.assert_allclose(est.velocity, 5.0, atol=0.01)
    est = estimator.step(steady_sample(params, 700))
    assert est.status == STATUS_OK


def test_out_of_range_radar_is_flagged_and_skipped(estimator, params):
    """A radar reading no locomotive can have (1e6 m/s against wheels at 5 m/s, loco_sim.faults'
    out-of-range value) fails the innovation gate at once: MEASUREMENT_REJECTED, the radar row skipped,
    the velocity held by the model; once the rejection has lasted gate_persistence_s the radar is
    also STATUS_RADAR_INVALID (the controller's fallback). The gate's re-admission (its variance
    growing by the velocity's process noise per skipped sample) would need ~4e12 samples for it:
    never. The first good reading after it is used again."""
    estimator.reset()
    _run(estimator, params, 500)
    persistence = estimator.gate.persistence
    for k in range(500, 800):
        est = estimator.step(steady_sample(params, k, radar_speed=1.0e6))
        assert est.status & STATUS_MEASUREMENT_REJECTED
        assert bool(est.status & STATUS_RADAR_INVALID) == (k - 500 + 1 >= persistence), k
        assert _finite(est)
    np.testing.assert_allclose(est.velocity, 5.0, atol=0.01)
    assert estimator.step(steady_sample(params, 800)).status == STATUS_OK


def test_stale_radar(estimator, params):
    estimator.reset()
    _run(estimator, params, 300)
    for k in range(300, 600):
        m = steady_sample(params, k)
        m.radar_stamp_ns = 300 * 1_000_000 - 1  # last radar sample frozen
        est = estimator.step(m)
        late = (m.stamp_ns - m.radar_stamp_ns) > 0.1e9
        assert bool(est.status & STATUS_RADAR_STALE) == late
        assert _finite(est)


def test_nan_motor_signals(estimator, params):
    estimator.reset()
    _run(estimator, params, 500)
    for k in range(500, 600):
        m = steady_sample(params, k)
        m.motor_velocity = m.motor_velocity.copy()
        m.motor_torque = m.motor_torque.copy()
        m.motor_velocity[0] = np.nan
        m.motor_torque[3] = np.nan
        est = estimator.step(m)
        assert est.status & STATUS_MOTOR_INVALID
        assert _finite(est)
    # held torque and prediction keep the affected axles near their last estimate
    np.testing.assert_allclose(est.adhesion_force, 2000.0 * params.traction.R / params.geometry.r, rtol=0.02)


def test_no_estimate_before_a_valid_sample(estimator, params):
    estimator.reset()
    m = steady_sample(params, 0)
    m.motor_velocity = np.full(4, np.nan)
    est = estimator.step(m)
    assert est.status & STATUS_NOT_CONVERGED and est.status & STATUS_MOTOR_INVALID
    assert _finite(est) and not estimator.initialised


def test_step_equals_filter_matrix_product(estimator, params):
    """step() is x+ = x- + K (y - C x- - D u), x-_next = Phi x+ + Gamma u with the precomputed matrices (once
    the velocity warm start after the wheel-based initialisation has ended)."""
    estimator.reset()
    n = 0
    while n < 10 or estimator.velocity_warm_start_active:
        _run(estimator, params, 1, start=n)
        n += 1
    assert n < 2000
    kf = estimator.kalman
    x_prior = estimator._x_prior.copy()
    m = steady_sample(params, n, acceleration=0.02, radar_speed=5.03)
    est = estimator.step(m)
    beta = estimator.rail_angle
    u = np.concatenate([[np.sin(beta), np.cos(beta)], m.motor_torque])
    y = np.zeros(kf.p)
    y[estimator.ROW_ACCEL] = m.acceleration
    y[estimator.ROW_RADAR] = m.radar_speed
    y[list(estimator.MOTOR_ROWS)] = m.motor_velocity
    level_pitch = getattr(estimator, "level_body_pitch", 0.0)  # IMU aligned on level track (full only)
    for row, value in zip(estimator.PITCH_ROWS, (m.pitch - beta + level_pitch, m.pitch_rate)):
        y[row] = value
    model = kf.model
    x_post = x_prior + kf.K @ (y - model.C @ x_prior - model.D @ u)
    np.testing.assert_allclose(est.velocity, x_post[0], rtol=1e-12)
    # the outputs are corrected by the radius factors the calibration learned (radius.py): F_a / eta
    np.testing.assert_allclose(
        est.adhesion_force * estimator.wheel_radius_factors, x_post[estimator.FORCE_SLICE], rtol=1e-9
    )
    np.testing.assert_allclose(estimator._x_prior, kf.Phi @ x_post + kf.Gamma @ u, rtol=1e-9, atol=1e-9)


def test_precomputed_masks_are_not_unstable(estimator):
    """Every row subset's error transition has spectral radius <= 1 (skipped rows: marginal, never divergent)."""
    kf = estimator.kalman
    for mask in range(2**kf.p):
        assert np.max(np.abs(np.linalg.eigvals(kf.error_dynamics(mask)))) <= 1.0 + 1e-9
    assert np.max(np.abs(np.linalg.eigvals(kf.error_dynamics(2**kf.p - 1)))) < 1.0


def test_radar_timeout_is_configurable(params, reduced):
    est = SimplifiedEstimator(params, config=EstimatorConfig(dt=DT, radar_timeout_s=0.01), reduced=reduced)
    m = steady_sample(params, 0)
    est.step(m)
    m = steady_sample(params, 20)
    m.radar_stamp_ns = 0
    assert est.step(m).status & STATUS_RADAR_STALE


def test_the_kernels_are_compiled_before_the_first_step(estimator, params):
    """Construction runs every step kernel (compiled, or loaded from numba's cache): the PCC loop compiles nothing."""
    from loco_estimator import core

    kernels = (core._read_sample, core._update, core._step_kernel)  # the ones Python calls
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    estimator.reset()
    _run(estimator, params, 20)
    estimator.step(steady_sample(params, 20, radar_speed=np.nan, pitch=np.nan))
    assert [len(k.signatures) for k in kernels] == before


def test_each_estimate_owns_its_arrays(estimator, params):
    """An Estimate kept across periods is not overwritten by the next step."""
    estimator.reset()
    first = _run(estimator, params, 5)
    kept = [
        a.copy()
        for a in (
            first.adhesion_force,
            first.normal_force,
            first.adhesion_coefficient,
            first.slip_ratio,
            first.wheel_surface_velocity,
        )
    ]
    _run(estimator, params, 5, start=5, torque=3000.0)
    for a, b in zip(
        kept,
        (
            first.adhesion_force,
            first.normal_force,
            first.adhesion_coefficient,
            first.slip_ratio,
            first.wheel_surface_velocity,
        ),
    ):
        np.testing.assert_array_equal(a, b)
