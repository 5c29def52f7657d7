"""The innovation gate (loco_estimator.gate): spikes and glitches are skipped and flagged, real changes are not."""

import math

import numpy as np
import pytest
import yaml

from loco_core.params import CONFIG_DIR
from loco_core.scenario import scenario_from_mapping
from loco_core.signals import (
    STATUS_OK,
    MODE_FALLBACK,
    MODE_SLIP_CONTROL,
    STATUS_IMU_INVALID,
    STATUS_MEASUREMENT_REJECTED,
    STATUS_MOTOR_INVALID,
    STATUS_RADAR_INVALID,
    Measurements,
)
from loco_estimator.core import EstimatorConfig
from loco_estimator.full import FullEstimator
from loco_estimator.gate import chi2_threshold, max_adhesion_force
from loco_estimator.simplified import SimplifiedEstimator, static_normal_forces
from estimator_samples import steady_sample

DT = 1e-3
KINDS = ("simplified", "full")
SETTLE = 1000
"""Samples of steady running before a spike: past settle_time_s and the rail-angle warm start."""


_BUILT = {}


def _build(kind, params, reduced, **config):
    """An estimator of `kind`, reset; built once per configuration (the full one's 256 gains take a while)."""
    key = (kind, tuple(sorted(config.items())))
    if key not in _BUILT:
        cls = SimplifiedEstimator if kind == "simplified" else FullEstimator
        _BUILT[key] = cls(params, DT, config=EstimatorConfig(dt=DT, **config), reduced=reduced)
    estimator = _BUILT[key]
    estimator.reset()
    return estimator


def _spiked(params, k, field, value):
    m = steady_sample(params, k)
    if field == "motor_velocity":
        m.motor_velocity = m.motor_velocity.copy()
        m.motor_velocity[0] += value
    else:
        setattr(m, field, getattr(m, field) + value)
    return m


def _run_with_spike(estimator, params, field, value, after=50):
    """Steady running, one spiked sample at SETTLE, `after` clean samples; the estimates from the spike on."""
    estimator.reset()
    for k in range(SETTLE):
        estimator.step(steady_sample(params, k))
    out = [estimator.step(_spiked(params, SETTLE, field, value))]
    out += [estimator.step(steady_sample(params, k)) for k in range(SETTLE + 1, SETTLE + 1 + after)]
    return out


# a spike far outside each row's gate (thresholds: radar ~0.5 m/s, accelerometer ~2 m/s^2, encoders ~6.4 rad/s,
# IMU angle ~0.05-0.06 rad, pitch rate ~0.05 rad/s), each the kind of fault named in the issue
SPIKES = [("radar_speed", 2.0), ("acceleration", 10.0), ("motor_velocity", 30.0), ("pitch", 0.5)]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("field,value", SPIKES)
def test_a_spike_is_rejected_flagged_and_leaves_the_estimates_alone(params, reduced, kind, field, value):
    """The spiked sample carries MEASUREMENT_REJECTED (not its sensor's INVALID bit: one sample does not
    persist), the next clean one nothing; every estimate differs from the clean run's by less than 1 %
    of what admitting the spike does (gate off), and the rail angle does not take a pitch spike."""
    gated = _run_with_spike(_build(kind, params, reduced), params, field, value)
    clean = _run_with_spike(_build(kind, params, reduced), params, field, 0.0)
    admitted = _run_with_spike(_build(kind, params, reduced, innovation_gate=False), params, field, value)
    assert gated[0].status == STATUS_MEASUREMENT_REJECTED
    assert all(e.status == STATUS_OK for e in gated[1:])
    assert all(e.status == STATUS_OK for e in clean)
    for name in ("velocity", "acceleration", "rail_angle", "adhesion_force", "slip_ratio", "coupler_force"):
        g = np.array([getattr(e, name) for e in gated])
        c = np.array([getattr(e, name) for e in clean])
        a = np.array([getattr(e, name) for e in admitted])
        effect = np.max(np.abs(a - c))
        if name == "rail_angle" and field != "pitch":
            continue  # only the IMU angle feeds the rail-angle filter (4.20)
        assert effect > 0.0, name
        assert np.max(np.abs(g - c)) <= 0.01 * effect, name


def test_an_angle_the_theta_row_rejects_stays_out_of_the_rail_angle(params, reduced):
    """Full estimator, an IMU angle spike between its theta_V gate and the wider rail-angle input gate: the
    rail-angle filter has taken it when the theta_V row rejects it, and gives it back."""
    est = _build("full", params, reduced)
    theta_gate, beta_gate = est.gate.base[est.PITCH_ROWS[0]], est.gate.base[est.p]
    assert theta_gate < beta_gate
    spike = 0.5 * (theta_gate + beta_gate)
    out = _run_with_spike(est, params, "pitch", spike, after=0)
    clean = _run_with_spike(_build("full", params, reduced), params, "pitch", 0.0, after=0)
    admitted = _run_with_spike(_build("full", params, reduced, innovation_gate=False), params, "pitch", spike, after=0)
    assert out[0].status == STATUS_MEASUREMENT_REJECTED
    assert abs(out[0].rail_angle - clean[0].rail_angle) <= 0.01 * abs(admitted[0].rail_angle - clean[0].rail_angle)


def test_a_pitch_rate_spike_is_rejected_by_the_full_estimator(params, reduced):
    est = _build("full", params, reduced)
    out = _run_with_spike(est, params, "pitch_rate", 0.5)
    assert out[0].status == STATUS_MEASUREMENT_REJECTED and out[1].status == STATUS_OK


@pytest.mark.parametrize("kind", KINDS)
def test_a_persistent_encoder_glitch_makes_the_motor_invalid(params, reduced, kind):
    """An encoder stuck 30 rad/s off (beyond the largest adhesion change's 6.4 rad/s) for 0.3 s: rejected
    throughout (its re-admission needs (30 - 6.4)^2 / (k^2 0.049^2) ~ 1e4 samples), MOTOR_INVALID once the
    rejection has lasted gate_persistence_s; the adhesion force estimates stay within the seed's 250 N."""
    est = _build(kind, params, reduced)
    for k in range(SETTLE):
        est.step(steady_sample(params, k))
    steady = est.step(steady_sample(params, SETTLE)).adhesion_force.copy()
    n = est.gate.persistence
    for j in range(300):
        e = est.step(_spiked(params, SETTLE + 1 + j, "motor_velocity", 30.0))
        assert e.status & STATUS_MEASUREMENT_REJECTED
        assert bool(e.status & STATUS_MOTOR_INVALID) == (j + 1 >= n)
    assert np.max(np.abs(e.adhesion_force - steady)) <= 250.0


@pytest.mark.parametrize("kind", KINDS)
def test_a_radar_offset_is_readmitted_as_the_gate_widens(params, reduced, kind):
    """A radar reading 1 m/s above an estimate that cannot be moved (wheels at 5 m/s): the gate
    widens by the velocity row's process noise per skipped sample, d + k sqrt(s^2 + c g) >= 1 m/s
    after c* samples, so exactly c* samples are rejected (too few to make the radar invalid) and the
    radar is then used again; a real discrepancy is never locked out."""
    est = _build(kind, params, reduced)
    for k in range(SETTLE):
        est.step(steady_sample(params, k))
    gate, row = est.gate, est.ROW_RADAR
    offset = 1.0
    c_star = math.ceil(
        (((offset - gate.allowance[row]) / gate.k) ** 2 - gate.noise_variance[row]) / gate.inflation[row]
    )
    assert 0 < c_star < gate.persistence
    statuses = [est.step(steady_sample(params, SETTLE + j, radar_speed=5.0 + offset)).status for j in range(200)]
    rejected = [bool(s & STATUS_MEASUREMENT_REJECTED) for s in statuses]
    assert rejected == [True] * c_star + [False] * (200 - c_star)
    assert not any(s & STATUS_RADAR_INVALID for s in statuses)


@pytest.mark.parametrize("kind", KINDS)
def test_the_radar_after_an_outage_is_used_at_once(params, reduced, kind):
    """Samples without the radar (stale) count as skipped: after 2 s of silence a reading 1 m/s off
    the estimate is within the widened gate at once."""
    est = _build(kind, params, reduced)
    for k in range(SETTLE):
        est.step(steady_sample(params, k))
    for j in range(2000):
        m = steady_sample(params, SETTLE + j)
        m.radar_stamp_ns = (SETTLE - 1) * 1_000_000
        est.step(m)
    e = est.step(steady_sample(params, SETTLE + 2000, radar_speed=6.0))
    assert not e.status & STATUS_MEASUREMENT_REJECTED


def test_a_stuck_imu_angle_holds_the_rail_angle_and_turns_invalid(params, reduced):
    """The rail-angle filter's input has no re-admission (the rail angle is no random walk; the allowance
    covers every physical IMU angle): a pitch stuck 0.5 rad off is rejected for good, IMU_INVALID after
    gate_persistence_s, and the rail angle holds as for a NaN pitch."""
    est = _build("simplified", params, reduced)
    for k in range(SETTLE):
        est.step(steady_sample(params, k))
    beta = est.rail_angle
    for j in range(500):
        e = est.step(_spiked(params, SETTLE + j, "pitch", 0.5))
        assert e.status & STATUS_MEASUREMENT_REJECTED
        assert bool(e.status & STATUS_IMU_INVALID) == (j + 1 >= est.gate.persistence)
    assert est.rail_angle == beta


def _model_truth_run(est, params, force_step, samples=2000):
    """Noise-free measurements of the estimator's own discrete model from its converged prior, with a step
    of `force_step` in axle 11's adhesion force: the innovations are the gate's step response itself."""
    for k in range(SETTLE):
        est.step(steady_sample(params, k))
    kf, n = est.kalman, est.n
    x = est._x_prior.copy()
    x[est.FORCE_SLICE.start] += force_step
    beta = est.rail_angle
    u = np.concatenate([[math.sin(beta), math.cos(beta)], np.full(4, 2000.0)])
    level = getattr(est, "level_body_pitch", 0.0)
    statuses = []
    for j in range(samples):
        y = kf.model.C @ x + kf.model.D @ u
        stamp = (SETTLE + j) * 1_000_000
        m = Measurements(
            stamp_ns=stamp,
            motor_velocity=y[list(est.MOTOR_ROWS)],
            motor_torque=u[2:].copy(),
            radar_speed=float(y[est.ROW_RADAR]),
            radar_stamp_ns=stamp,
            acceleration=float(y[est.ROW_ACCEL]),
            pitch=float(y[est.PITCH_ROWS[0]]) + beta - level if est.PITCH_ROWS else beta,
            pitch_rate=float(y[est.PITCH_ROWS[1]]) if est.PITCH_ROWS else 0.0,
        )
        statuses.append(est.step(m).status)
        x = kf.Phi @ x + kf.Gamma @ u
    assert n == x.size
    return statuses


@pytest.mark.parametrize("kind", KINDS)
def test_the_largest_physical_adhesion_step_passes_and_a_larger_one_does_not(params, reduced, kind):
    """dF_max = (1 + 1/pi) mu_0,max F_N,max is the gate's allowance: on the estimator's own model a step of it
    in one adhesion force is never rejected; a step of twice that is (the allowance is not slack)."""
    force = max_adhesion_force(params, static_normal_forces(params))
    ok = _model_truth_run(_build(kind, params, reduced), params, force)
    assert not any(s & STATUS_MEASUREMENT_REJECTED for s in ok)
    too_large = _model_truth_run(_build(kind, params, reduced), params, 2.0 * force)
    assert any(s & STATUS_MEASUREMENT_REJECTED for s in too_large)


def test_threshold_and_config_checks():
    """k^2 is the chi^2 (1 dof) quantile: P(|N(0,1)| > k) = p."""
    k2 = chi2_threshold(1e-6)
    assert math.erfc(math.sqrt(k2 / 2.0)) == pytest.approx(1e-6, rel=1e-6)
    for bad in (0.0, 1.0, -1e-3):
        with pytest.raises(ValueError, match="false-alarm probability"):
            EstimatorConfig(gate_false_alarm_probability=bad)
    with pytest.raises(ValueError, match="gate_persistence_s"):
        EstimatorConfig(gate_persistence_s=0.0)


def _short_sec5_6(duration_s):
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / "sec5_6.yaml").read_text())
    data["duration_s"] = duration_s
    return scenario_from_mapping(data, "sec5_6 cut")


def test_the_controller_rides_out_rejections_and_falls_back_when_they_persist():
    """sec5_6 with the radar reading 1e6 m/s over [0.4, 0.6) s: each sample is rejected (MEASUREMENT_REJECTED,
    not in the controller's invalid mask: slip control goes on, as through a stale radar) until the rejection
    has lasted gate_persistence_s; then RADAR_INVALID puts the controller in fallback until the radar is back.
    The velocity estimate stays within the seed's 0.008 m/s of the truth throughout (it was 1e5 m/s)."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_sim.faults import SensorFault

    scenario = _short_sec5_6(0.8)
    rec = OfflineLoop(scenario, fault=SensorFault("radar_out_of_range", 0.4, 0.6)).run()
    t = np.arange(scenario.periods) * scenario.dt
    est = rec.estimates["simplified"]
    status = np.array([e.status for e in est])
    mode = np.array([c.mode for c in rec.commands])
    persistence = EstimatorConfig().gate_persistence_s
    fault = (t >= 0.4 - 1e-9) & (t < 0.6 - 1e-9)
    invalid = fault & (t >= 0.4 + persistence - DT - 1e-9)
    assert np.all(status[fault] & STATUS_MEASUREMENT_REJECTED)
    assert np.array_equal(status[fault] & STATUS_RADAR_INVALID != 0, invalid[fault])
    assert np.all(mode[fault & ~invalid] == MODE_SLIP_CONTROL)
    assert np.all(mode[invalid] == MODE_FALLBACK)
    assert np.all(mode[t >= 0.6] == MODE_SLIP_CONTROL)
    velocity_error = np.abs(np.array([e.velocity for e in est]) - np.array([x.velocity for x in rec.truths]))
    assert velocity_error.max() <= 0.008


@pytest.mark.slow
def test_no_rejection_in_sec5_6():
    """The seed's closed loop (adhesion drops, wet slip, notch 8) with the seed's sensor noise: nothing is
    rejected (expected false alarms at p_fa = 1e-6 over its ~6e4 noise-dominated row samples: 0.06)."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_core.scenario import load_scenario

    rec = OfflineLoop(load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")).run()
    assert not any(e.status & STATUS_MEASUREMENT_REJECTED for e in rec.estimates["simplified"])


def test_the_gate_can_be_switched_off(params, reduced):
    est = _build("simplified", params, reduced, innovation_gate=False)
    assert est.gate is None
    out = _run_with_spike(est, params, "radar_speed", 2.0, after=0)
    assert out[0].status == STATUS_OK


def test_innovation_gate_screen_rejects_persists_and_readmits():
    """InnovationGate.screen (the kernel the step uses) on one row: d = 1, s^2 = 1, g = 1, k = 2, persistence 3."""
    from loco_estimator.gate import InnovationGate

    gate = InnovationGate(np.array([1.0]), np.array([1.0]), np.array([1.0]), 4.0, 3)
    assert gate.threshold(0) == 3.0  # d + k s
    assert gate.screen(0, True, 2.9) == (True, False)
    assert gate.screen(0, True, -3.1) == (False, False)  # rejected; c = 1 widens the gate
    assert gate.threshold(0) == pytest.approx(1.0 + 2.0 * math.sqrt(2.0))
    assert gate.screen(0, True, 3.5) == (True, False)  # admitted by the widened gate, c kept
    assert gate.unused[0] == 1
    assert gate.screen(0, True, 2.0) == (True, False)  # back inside the normal gate: c = 0
    assert gate.unused[0] == 0
    assert [gate.screen(0, True, 100.0) for _ in range(3)] == [(False, False), (False, False), (False, True)]
    assert gate.screen(0, False, 0.0) == (False, False)  # invalid: counts unused, ends the rejection
    assert (gate.unused[0], gate.rejected[0]) == (4, 0)
    gate.reset()
    assert (gate.unused[0], gate.rejected[0]) == (0, 0)
