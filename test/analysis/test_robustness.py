"""loco_analysis.robustness on synthetic signals whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loco_analysis import robustness as rb

DT = 1e-3
MU_0 = {"very_low": 0.03, "low": 0.06, "wet": 0.3, "dry": 0.55}


def _time(seconds: float) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(int(round(seconds / DT)))
    return k, k * DT


def test_input_events_classify_every_change():
    events = rb.input_events(
        [(0.0, 4), (2.0, 8), (5.0, 6)], [(0.0, "dry"), (3.0, "low"), (4.0, "wet"), (4.5, "wet")], MU_0
    )
    assert [(e.t_s, e.kind) for e in events] == [
        (0.0, "notch_increase"),
        (2.0, "notch_increase"),
        (3.0, "adhesion_drop"),
        (4.0, "adhesion_rise"),
        (5.0, "notch_decrease"),
    ]
    assert [e.excursion for e in events] == [True, True, True, False, False]


def test_a_start_at_notch_zero_is_no_event():
    assert rb.input_events([(0.0, 0), (1.0, 3)], [(0.0, "dry")], MU_0) == [rb.InputEvent(1.0, "notch_increase")]


def test_excursion_time_counts_the_samples_above_until_the_next_event():
    k, t = _time(4.0)
    lam = np.zeros((k.size, 4))
    lam[(k >= 500) & (k < 700), 0] = 1.0  # before the first event: not counted
    lam[(k >= 1000) & (k < 1500), 0] = 1.0  # 0.5 s
    lam[(k >= 1200) & (k < 1300), 1] = 1.0  # 0.1 s + 0.1 s
    lam[(k >= 1600) & (k < 1700), 1] = 1.0
    lam[k >= 3500, 3] = 1.0  # 0.5 s, still above at the end
    threshold = np.full_like(lam, 0.1)
    threshold[:, 2] = np.nan  # unknown peak: never counted
    lam[:, 2] = 1.0
    windows = rb.excursion_times(t, lam, threshold, [1.0, 3.0])
    assert [w["t_s"] for w in windows] == [1.0, 3.0]
    first, second = (w["time_above_s"] for w in windows)
    assert first == pytest.approx({"11": 0.5, "12": 0.2, "21": 0.0, "22": 0.0}, abs=1e-9)
    assert second == pytest.approx({"11": 0.0, "12": 0.0, "21": 0.0, "22": 0.5}, abs=1e-9)
    assert windows[0]["recovered"] == {"11": True, "12": True, "21": True, "22": True}
    assert windows[1]["recovered"]["22"] is False


# The suppression time on a binary time base: every time and sum below is exact in floating point.
BIN_DT = 2.0**-10


def _suppression(above_01: np.ndarray, starts=(1.0,)) -> list[dict]:
    """Windows of one axle (11) whose samples are above (1) or below (0) a line at 0.5; the others never above."""
    t = np.arange(above_01.size) * BIN_DT
    lam = np.zeros((t.size, 4))
    lam[:, 0] = above_01
    return rb.excursion_times(t, lam, np.full_like(lam, 0.5), list(starts))


def _samples(seconds: float) -> int:
    return int(seconds / BIN_DT)


def test_a_single_excursion_from_the_event_is_suppressed_when_it_ends():
    above = np.zeros(_samples(3.0))
    above[_samples(1.0) : _samples(1.5)] = 1.0
    (w,) = _suppression(above)
    assert w["suppression_s"] == {"11": 0.5, "12": 0.0, "21": 0.0, "22": 0.0}
    assert w["time_above_s"]["11"] == w["suppression_s"]["11"]
    assert w["recovered"]["11"] is True


def test_an_excursion_that_starts_late_counts_from_the_event():
    above = np.zeros(_samples(3.0))
    above[_samples(1.25) : _samples(1.5)] = 1.0
    (w,) = _suppression(above)
    assert w["suppression_s"]["11"] == 0.5 and w["time_above_s"]["11"] == 0.25


def test_a_slip_hovering_about_the_line_counts_until_its_last_sample_above():
    above = np.zeros(_samples(3.0))
    start, end = _samples(1.0), _samples(1.75)
    above[start:end:2] = 1.0  # every other sample above for 0.75 s: half the time above
    (w,) = _suppression(above)
    last = start + (end - start - 1) // 2 * 2  # the last sample above, 0.75 s - 2 samples after the event
    assert w["suppression_s"]["11"] == (last + 1) * BIN_DT - 1.0 == 0.75 - BIN_DT
    assert w["time_above_s"]["11"] == 0.375
    assert w["recovered"]["11"] is True


def test_repeated_crossings_count_until_the_last_one():
    above = np.zeros(_samples(4.0))
    for a, b in ((1.0, 1.125), (1.5, 1.5625), (2.25, 2.375)):
        above[_samples(a) : _samples(b)] = 1.0
    (w,) = _suppression(above)
    assert w["suppression_s"]["11"] == 1.375
    assert w["time_above_s"]["11"] == 0.3125


def test_an_axle_still_above_at_the_windows_end_counts_the_whole_window_unrecovered():
    above = np.zeros(_samples(4.0))
    above[_samples(1.5) : _samples(2.5)] = 1.0  # above past the next event at 2.0 s, below again at 2.5 s
    above[_samples(3.75) :] = 1.0  # above at the end of the run
    first, second, third = _suppression(above, starts=(1.0, 2.0, 3.0))
    assert first["suppression_s"]["11"] == 1.0 and first["time_above_s"]["11"] == 0.5
    assert first["recovered"]["11"] is False
    assert second["suppression_s"]["11"] == 0.5 and second["recovered"]["11"] is True
    assert third["suppression_s"]["11"] == 1.0 and third["time_above_s"]["11"] == 0.25
    assert third["recovered"]["11"] is False
    assert all(w["recovered"][a] for w in (first, second, third) for a in ("12", "21", "22"))


def test_slip_before_the_first_event_and_an_unknown_peak_count_nothing():
    t = np.arange(_samples(2.0)) * BIN_DT
    lam = np.zeros((t.size, 4))
    lam[: _samples(0.5), 0] = 1.0  # before the event
    lam[:, 1] = 1.0  # above throughout, but its peak is unknown
    threshold = np.full_like(lam, 0.5)
    threshold[:, 1] = np.nan
    (w,) = rb.excursion_times(t, lam, threshold, [1.0])
    assert w["suppression_s"] == {"11": 0.0, "12": 0.0, "21": 0.0, "22": 0.0}
    assert all(w["recovered"].values())


def test_utilisation_counts_only_where_demand_exceeds_adhesion():
    k, t = _time(2.0)
    available = np.full(k.size, 100e3)
    demand = np.where(k < 1000, 150e3, 50e3)
    delivered = np.where(k < 1000, 80e3, 50e3)
    utilisation, share = rb.utilisation_where_limited(t, delivered, available, demand)
    assert utilisation == pytest.approx(0.8, rel=1e-12)
    assert share == pytest.approx(0.5, rel=1e-12)
    assert rb.utilisation_where_limited(t, delivered, available, np.zeros(k.size)) == (None, 0.0)


def test_tractive_impulse_is_the_integral_of_the_summed_force():
    _, t = _time(2.001)  # 0 .. 2.000 s
    assert rb.tractive_impulse(t, np.full((t.size, 4), 1000.0)) == pytest.approx(8000.0, rel=1e-9)
    # the trapezoidal rule is exact for a ramp: int_0^2 1000 t dt = 2000 N s
    assert rb.tractive_impulse(t, 1000.0 * t) == pytest.approx(2000.0, rel=1e-9)


def test_torsional_amplitude_of_a_sine():
    _, t = _time(1.0)
    r, amplitude, f = 0.61, 0.05, 60.0
    left = np.tile((amplitude / r * np.sin(2 * np.pi * f * t))[:, None], (1, 4)) + 10.0
    right = np.full_like(left, 10.0)
    out = rb.torsional_amplitude(left, right, r)
    # sampled at 1 kHz, a 60 Hz peak is missed by at most half a sample: cos(pi f dt) of it
    for axle in rb.AXLE_NAMES:
        assert amplitude * math.cos(math.pi * f * DT) <= out["max_mps"][axle] <= amplitude * (1 + 1e-12)
        # whole periods: the mean square of a sampled sine is exactly A^2 / 2
        assert out["rms_mps"][axle] == pytest.approx(amplitude / math.sqrt(2.0), rel=1e-9)


def _estimator_arrays(n: int):
    truth = {
        "velocity": np.full(n, 5.0),
        "acceleration": np.zeros(n),
        "rail_angle": np.full(n, 0.01),
        "adhesion_force": np.full((n, 4), 10e3),
        "adhesion_coefficient": np.full((n, 4), 0.1),
        "slip_ratio": np.full((n, 4), 0.02),
        "normal_force": np.full((n, 4), 100e3),
    }
    estimate = {key: value.copy() for key, value in truth.items()}
    return truth, estimate


def test_estimator_errors_and_reconvergence_after_a_step():
    k, t = _time(3.0)
    truth, estimate = _estimator_arrays(k.size)
    estimate["adhesion_force"][(k >= 1000) & (k < 1200), 2] += 1000.0  # outside the 1.5 % band (150 N) for 0.2 s
    estimate["adhesion_force"][(k >= 2000) & (k < 2050)] += 500.0  # all axles, 0.05 s
    estimate["slip_ratio"] += 0.01
    estimate["velocity"] += 0.002
    out = rb.estimator_errors(t, truth, estimate, [1.0, 2.0])
    assert [r["t_s"] for r in out["reconvergence"]] == [1.0, 2.0]
    assert out["reconvergence"][0]["reconvergence_s"] == pytest.approx(0.2, abs=1e-9)
    assert out["reconvergence"][1]["reconvergence_s"] == pytest.approx(0.05, abs=1e-9)
    assert out["max_reconvergence_s"] == pytest.approx(0.2, abs=1e-9)
    assert out["unconverged_steps"] == 0 and out["initial_convergence_s"] == 0.0
    assert out["slip_ratio_max_abs_error"] == pytest.approx(0.01, rel=1e-9)
    assert out["slip_ratio_rms_error"] == pytest.approx(0.01, rel=1e-9)
    assert out["velocity_max_abs_error_mps"] == pytest.approx(0.002, rel=1e-9)
    assert out["adhesion_force_max_abs_error_outside_transients_N"] == 0.0


def test_an_estimate_that_never_reconverges_is_reported_so():
    k, t = _time(2.0)
    truth, estimate = _estimator_arrays(k.size)
    estimate["adhesion_force"][k >= 1000, 0] += 1000.0
    out = rb.estimator_errors(t, truth, estimate, [1.0])
    assert out["reconvergence"][0]["reconvergence_s"] is None
    assert out["unconverged_steps"] == 1 and out["max_reconvergence_s"] is None


def test_run_metrics_on_a_synthetic_run():
    """Peak 0.01 everywhere; slip 0.02 (> 1.25 x peak) for 0.3 s after the drop at 1 s; demand above the
    available 4 x 0.1 x 100 kN = 40 kN from the drop on, where the rail delivers 36 kN."""
    k, t = _time(2.0)
    n = k.size
    after = k >= 1000
    slip = np.where(((k >= 1000) & (k < 1300))[:, None], 0.02, 0.005) * np.ones((n, 4))
    truth = {
        "velocity": np.full(n, 5.0),
        "slip_ratio": slip,
        "slip_velocity": 5.0 * slip,
        "adhesion_force": np.where(after[:, None], 9e3, 0.0) * np.ones((n, 4)),
        "normal_force": np.full((n, 4), 100e3),
        "adhesion_level": np.zeros(n),
        "wheel_left_velocity": np.full((n, 4), 8.0),
        "wheel_right_velocity": np.full((n, 4), 8.0),
    }
    events = rb.input_events([(0.0, 0), (1.0, 8)], [(0.0, "dry"), (1.0, "low")], MU_0)

    def peaks(codes, load, v):
        return np.full(codes.shape, 0.01), np.full(codes.shape, 0.1)

    def demand(notch, v):
        return np.where(notch > 0, 60e3, 0.0)

    notch = np.where(after, 8.0, 0.0)
    m = rb.run_metrics(t, truth, notch, {}, events, peaks, demand, 0.61)
    (window,) = m["excursion_events"]
    assert window["kind"] == "adhesion_drop+notch_increase" and window["t_s"] == 1.0
    assert m["max_excursion_time_s"] == pytest.approx(0.3, abs=1e-9)
    assert m["max_suppression_s"] == pytest.approx(0.3, abs=1e-9)
    assert window["suppression_s"] == pytest.approx({a: 0.3 for a in rb.AXLE_NAMES}, abs=1e-9)
    assert m["unrecovered_excursions"] == 0
    assert m["adhesion_utilisation"] == pytest.approx(0.9, rel=1e-12)
    assert m["demand_exceeds_share"] == pytest.approx(0.5, rel=1e-12)
    assert m["max_slip_velocity_all_mps"] == pytest.approx(0.1, rel=1e-12)
    # 36 kN delivered of a possible min(60, 40) = 40 kN from the notch on, nothing asked or given before
    # (the trapezoid's step interval scales both integrals alike)
    assert m["impulse_share_of_possible"] == pytest.approx(0.9, rel=1e-12)
    assert m["tractive_impulse_Ns"] == pytest.approx(36e3 * 0.9995, rel=1e-12)
    assert m["torsional_amplitude_mps"]["max_mps"] == {"11": 0.0, "12": 0.0, "21": 0.0, "22": 0.0}
