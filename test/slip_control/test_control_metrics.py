"""control_metrics on synthetic arrays with known answers."""

import numpy as np
import pytest

from loco_core.polach import curves
from loco_core.signals import LEVEL_CODES
from loco_bench.controller_step import bench_controller
from loco_slip_control.metrics import control_metrics, suppression_times
from loco_slip_control.reference import static_wheel_load


def _run(params, tables):
    dt = 1e-3
    t = np.arange(0.0, 4.0, dt)
    n = t.size
    q = static_wheel_load(params)
    v = np.full(n, 10.0)
    level = np.where(t < 2.0, LEVEL_CODES["low"], LEVEL_CODES["very_low"])
    by_level = curves(params)
    lam_low = by_level["low"].peak(q, 10.0)[0]
    lam_vl = by_level["very_low"].peak(q, 10.0)[0]
    lam = np.where(t < 2.0, 0.5 * lam_low, 0.99 * lam_vl)  # just below the peak after the overshoot
    lam = np.where((t >= 2.0) & (t < 2.5), 3.0 * lam_vl, lam)  # overshoot for 0.5 s after the drop
    slip_ratio = np.repeat(lam[:, None], 4, axis=1)
    names = np.where(t < 2.0, "low", "very_low")
    mu = np.array([float(by_level[nm].adhesion_coefficient_at(q, lam_i, 10.0)) for nm, lam_i in zip(names, lam)])
    truth = {
        "time": t,
        "velocity": v,
        "slip_ratio": slip_ratio,
        "slip_velocity": slip_ratio * 10.0,
        "adhesion_force": np.repeat((mu * 2 * q)[:, None], 4, axis=1),
        "normal_force": np.full((n, 4), 2 * q),
        "wheel_left_velocity": np.full((n, 4), 16.0) + 0.01 * np.sin(2 * np.pi * 60 * t)[:, None],
        "wheel_right_velocity": np.full((n, 4), 16.0) - 0.01 * np.sin(2 * np.pi * 60 * t)[:, None],
        "adhesion_level": level,
    }
    reference = np.where(t < 2.0, lam_low, 1.05 * lam_vl)
    detected = np.where(t < 2.3, LEVEL_CODES["low"], LEVEL_CODES["very_low"])
    command = {
        "torque_setpoint": np.zeros((n, 4)),
        "reaction_torque": np.zeros(n),
        "slip_ratio_reference": reference,
        "detected_level": detected,
    }
    return t, truth, command, mu, lam_vl


def test_control_metrics_known_answers(params, tables):
    t, truth, command, mu, lam_vl = _run(params, tables)
    m = control_metrics(t, truth, command, [2.0], tables)
    assert m["slip_suppression_time_s"] == [pytest.approx(0.5, abs=2e-3)]
    assert m["max_slip_ratio"]["22"] == pytest.approx(3.0 * lam_vl)
    assert m["max_slip_velocity_mps"]["11"] == pytest.approx(30.0 * lam_vl)
    # low phase at half the peak slip: utilisation = mu(0.5 lam_peak)/mu_peak (< 1); very low mostly at the peak
    q = static_wheel_load(params)
    low = curves(params)["low"]
    expected_low = float(low.adhesion_coefficient_at(q, 0.5 * low.peak(q, 10.0)[0], 10.0)) / low.peak(q, 10.0)[1]
    assert m["adhesion_utilisation"]["low"] == pytest.approx(expected_low, rel=1e-3)
    assert 0.9 < m["adhesion_utilisation"]["very_low"] <= 1.0 + 1e-6
    assert set(m["adhesion_utilisation"]) == {"low", "very_low"}
    # impulse: 4 axles x F_a integrated
    assert m["tractive_impulse_Ns"] == pytest.approx(np.trapezoid(4 * mu * 2 * q, t), rel=1e-9)
    # beyond the peak only in 2.0..2.5 s (3 x peak); detected correctly from 2.3 s: 0.2 / 0.5
    assert m["level_detection_accuracy"] == pytest.approx(0.4, abs=0.01)
    # r (omega_L - omega_R) = 0.61 x 0.02 sin(.): max 0.0122 m/s, RMS 0.0122 / sqrt(2)
    amp = m["torsional_oscillation_amplitude"]
    # sampled at 1 kHz the 60 Hz peak is caught to within cos(2 pi 60 x 0.5 ms) = 0.9982
    assert amp["max_mps"]["21"] == pytest.approx(0.0122, rel=2e-3)
    assert amp["rms_mps"]["21"] == pytest.approx(0.0122 / np.sqrt(2), rel=1e-2)


def test_drops_found_from_the_true_levels(params, tables):
    t, truth, command, _, _ = _run(params, tables)
    mu_0 = {lv.name: lv.mu_0 for lv in params.adhesion_levels}
    m = control_metrics(t, truth, command, None, tables, level_mu_0=mu_0)
    assert m["slip_suppression_time_s"] == [pytest.approx(0.5, abs=2e-3)]


def test_suppression_none_when_never_back_and_zero_when_never_above():
    t = np.arange(0.0, 3.0, 0.01)
    ref = np.full(t.size, 0.03)
    lam = np.where(t >= 1.0, 0.05, 0.01)
    assert suppression_times(t, lam, ref, [1.0]) == [None]
    assert suppression_times(t, np.full(t.size, 0.01), ref, [1.0, 2.0]) == [0.0, 0.0]
    lam = np.where((t >= 1.0) & (t < 1.2), 0.05, 0.01)
    lam[(t >= 1.5) & (t < 1.6)] = 0.05  # recurring slip counts: suppressed only after the last excursion
    assert suppression_times(t, lam, ref, [1.0]) == [pytest.approx(0.6)]


def test_metrics_reject_misshapen_arrays(params, tables):
    t, truth, command, _, _ = _run(params, tables)
    truth = dict(truth, velocity=truth["velocity"][:-1])
    with pytest.raises(ValueError, match="expected 4000 rows instead of 3999"):
        control_metrics(t, truth, command, [2.0], tables)


def test_bench_reports_median_and_p99(params, tables):
    out = bench_controller(params, 200, kinds=("seed", "none"), tables=tables)
    for kind in ("seed", "none"):
        assert 0.0 < out[kind]["step_median_us"] <= out[kind]["step_p99_us"]
