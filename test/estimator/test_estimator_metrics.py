"""estimator_metrics on synthetic arrays with known answers."""

import numpy as np
import pytest

from loco_estimator.metrics import convergence_time, estimator_metrics


def _arrays(n=2001, dt=1e-3):
    t = np.arange(n) * dt
    force = np.tile(np.array([10e3, 12e3, 14e3, 16e3]), (n, 1))
    truth = {
        "adhesion_force": force,
        "adhesion_coefficient": np.full((n, 4), 0.05),
        "slip_ratio": np.full((n, 4), 0.01),
        "velocity": 5 + 0.1 * t,
        "acceleration": np.full(n, 0.1),
        "rail_angle": np.full(n, 0.0175),
    }
    return t, truth


def test_convergence_time_definition():
    t = np.arange(1001) * 1e-3
    truth = np.full(1001, 10e3)
    estimate = truth + 1000.0 * np.exp(-t / 0.02)  # |error| <= 150 N (1.5 %) once 1000 e^-t/0.02 <= 150
    expected = -0.02 * np.log(0.15)
    assert abs(convergence_time(t, truth, estimate) - expected) <= 1e-3
    estimate[900] += 500.0  # a late excursion restarts convergence
    assert convergence_time(t, truth, estimate) == pytest.approx(0.901)
    estimate[-1] = np.nan  # never converged
    assert convergence_time(t, truth, estimate) is None


def test_metrics_windows_and_keys():
    t, truth = _arrays()
    est = {k: np.array(v, dtype=float, copy=True) for k, v in truth.items()}
    est["adhesion_force"][:100] += 5e3  # converges at 0.1 s
    est["adhesion_force"][500:, 3] += 100.0  # after convergence: 100 N on axle 22
    est["adhesion_coefficient"][:499, 0] += 0.5  # before the 0.5 s window: ignored
    est["adhesion_coefficient"][600, 1] += 0.003
    est["slip_ratio"][:349] += 1.0
    est["slip_ratio"][400, 2] -= 0.02
    est["velocity"][0] += 0.2
    est["acceleration"][:799] += 1.0
    est["acceleration"][1000] += 0.004
    est["rail_angle"][50] += 0.5  # inside the filter's first tau_LPF = 0.8 s: not counted
    est["rail_angle"][900] += 0.001
    m = estimator_metrics(t, truth, est)
    assert m["adhesion_force_convergence_s"] == {"11": 0.1, "12": 0.1, "21": 0.1, "22": 0.1}
    assert m["adhesion_force_max_abs_error_N"]["22"] == pytest.approx(100.0)
    assert m["adhesion_force_max_abs_error_N"]["11"] == pytest.approx(0.0)
    assert m["mu_max_abs_error"] == pytest.approx({"11": 0.0, "12": 0.003, "21": 0.0, "22": 0.0})
    assert m["slip_ratio_max_abs_error"] == pytest.approx({"11": 0.0, "12": 0.0, "21": 0.02, "22": 0.0})
    assert m["velocity_max_abs_error_mps"] == pytest.approx(0.2)
    assert m["acceleration_max_abs_error_mps2"] == pytest.approx(0.004)
    assert m["rail_angle_max_abs_error_rad"] == pytest.approx(0.001)


def test_nan_estimate_counts_as_infinite_error():
    t, truth = _arrays()
    est = {k: np.array(v, dtype=float, copy=True) for k, v in truth.items()}
    est["velocity"][1500] = np.nan
    assert estimator_metrics(t, truth, est)["velocity_max_abs_error_mps"] == float("inf")


def test_length_mismatch_is_rejected():
    t, truth = _arrays()
    est = dict(truth)
    est["velocity"] = truth["velocity"][:-1]
    with pytest.raises(ValueError, match="expected 2001 samples"):
        estimator_metrics(t, truth, est)


def test_input_steps_restart_convergence_and_are_reported_apart():
    """A 2 kN error for 50 ms after a step at 0.5 s is the step's transient: reported under
    input_steps, counted in the plain maximum, and left out of outside_transients."""
    t = np.arange(1001) * 1e-3
    truth = {
        "adhesion_force": np.full((1001, 4), 15e3),
        "adhesion_coefficient": np.full((1001, 4), 0.06),
        "slip_ratio": np.full((1001, 4), 0.05),
        "velocity": np.full(1001, 5.0),
        "acceleration": np.zeros(1001),
        "rail_angle": np.full(1001, 0.0175),
    }
    est = {k: v.copy() for k, v in truth.items()}
    est["adhesion_force"][500:550] += 2000.0
    est["adhesion_force"][700] += 100.0
    m = estimator_metrics(t, truth, est, input_steps_s=(0.5,))
    (step,) = m["input_steps"]
    assert step["t_s"] == 0.5
    assert step["reconvergence_s"]["11"] == pytest.approx(0.05)
    assert step["peak_adhesion_force_error_N"]["11"] == pytest.approx(2000.0)
    assert m["adhesion_force_max_abs_error_N"]["11"] == pytest.approx(2000.0)
    assert m["outside_transients"]["adhesion_force_max_abs_error_N"]["11"] == pytest.approx(100.0)


def test_each_estimate_gets_its_own_window_after_a_step():
    """After a step at 1 s: an acceleration error of 0.01 for 0.3 s and a mu error of 0.003 for 0.2 s
    settle at 0.3 s and 0.2 s (the time after which each stays within its figure) and are left out of
    outside_transients, whose windows after the step are the seed's from the start (0.8 s, 0.5 s), not the
    adhesion forces' 50 ms re-convergence; a later excursion outside its window still counts."""
    t = np.arange(2001) * 1e-3
    truth = {
        "adhesion_force": np.full((2001, 4), 15e3),
        "adhesion_coefficient": np.full((2001, 4), 0.06),
        "slip_ratio": np.full((2001, 4), 0.05),
        "velocity": np.full(2001, 5.0),
        "acceleration": np.zeros(2001),
        "rail_angle": np.full(2001, 0.0175),
    }
    est = {k: v.copy() for k, v in truth.items()}
    est["adhesion_force"][1000:1050] += 2000.0
    est["acceleration"][1000:1300] += 0.01
    est["acceleration"][1900] += 0.005
    est["adhesion_coefficient"][1000:1200, 2] += 0.003
    m = estimator_metrics(t, truth, est, input_steps_s=(1.0,))
    (step,) = m["input_steps"]
    assert step["settling_s"]["acceleration"] == pytest.approx(0.3)
    assert step["settling_s"]["adhesion_coefficient"] == pytest.approx(0.2)
    assert step["settling_s"]["slip_ratio"] == 0.0
    outside = m["outside_transients"]
    assert outside["acceleration_max_abs_error_mps2"] == pytest.approx(0.005)
    assert outside["mu_max_abs_error"]["21"] == pytest.approx(0.0)
    assert m["acceleration_max_abs_error_mps2"] == pytest.approx(0.01)
    assert m["mu_max_abs_error"]["21"] == pytest.approx(0.003)
    est["acceleration"][2000:] += 1.0  # still outside the figure at the end: not settled
    assert (
        estimator_metrics(t, truth, est, input_steps_s=(1.0,))["input_steps"][0]["settling_s"]["acceleration"] is None
    )
