"""Kind 'robust': the re-adhesion cut, its plausibility gate, and the guard's reference at each axle's load.

Unit tests on synthetic estimates (the cut's law exactly, the gate, the per-axle reference), and closed-loop
pins on two starts of the robustness sweep that the PI alone did not suppress within the issue's 1.0 s.
"""

import copy
import math

import numpy as np
import pytest

from loco_core.errors import ConfigError
from loco_core.signals import Estimate
from loco_slip_control.controller import (
    READHESION_LINE,
    ControllerConfig,
    RobustSettings,
    SlipController,
    controller_config,
)
from loco_slip_control.plant import rigid_body_gain
from loco_slip_control.reference import expected_mu, reference_at_load, static_wheel_load

DT = 1e-3
V = 4.0


def _robust(params, tables, **settings):
    return SlipController(params, DT, ControllerConfig(kind="robust", robust=RobustSettings(**settings)), tables=tables)


def _curve_mu(ctrl, normal_force, lam, v=V):
    """What the curve the controller detected carries at lam (reference.expected_mu)."""
    r = ctrl.reference
    return expected_mu(r.state, r.mode_code, r.curves, normal_force, lam, v)


def _estimate(params, lam, mu, v=V, loads=None, acceleration=0.1):
    """Every axle at slip ratio lam[j] carrying mu[j] (F_a = mu F_N), loads F_N per axle (default 2 Q_static)."""
    lam, mu = np.broadcast_to(lam, 4).astype(float), np.broadcast_to(mu, 4).astype(float)
    f_n = np.full(4, 2.0 * static_wheel_load(params)) if loads is None else np.asarray(loads, dtype=float)
    return Estimate(
        stamp_ns=1,
        velocity=v,
        acceleration=acceleration,
        normal_force=f_n,
        adhesion_coefficient=mu,
        slip_ratio=lam.copy(),
        adhesion_force=mu * f_n,
        wheel_surface_velocity=v * (1.0 + lam),
    )


def _omega(params, lam, v=V):
    """The motor speeds, held through each test (a step in them would kick the torsional damping)."""
    return v * (1.0 + np.broadcast_to(lam, 4)) * params.traction.R / params.geometry.r


def _load_torque(params, estimate, j):
    """T_L_hat = (r/R) F_a_hat + a_hat / k (smc.load_torque), N m."""
    return params.geometry.r / params.traction.R * estimate.adhesion_force[j] + estimate.acceleration / rigid_body_gain(
        params
    )


def _settled(params, tables, ctrl, lam=0.01, mu=0.05, periods=2500):
    """The reference on low adhesion and the ceiling at T*, every reaction unwound (the start reads dry: its first
    periods react, and the anti-windup holds that through the ceiling's rise): steady running below lambda_R."""
    est = _estimate(params, lam, mu)
    for _ in range(periods):
        cmd = ctrl.step(est, _omega(params, 0.01), np.zeros(4), 8)
    return cmd


def test_past_the_peak_the_torque_goes_at_once_to_the_cut_fraction_of_the_load_torque(params, tables):
    """An axle whose estimated slip passes the estimated peak, carrying what the curve carries there: in the
    next period T = readhesion_cut x T_L_hat exactly (the rear through the PI's reaction, the fronts through the
    guard), where the PI alone has only begun to react."""
    cut = _robust(params, tables)
    plain = _robust(params, tables, readhesion_cut=None)
    for ctrl in (cut, plain):
        _settled(params, tables, ctrl)
    peak = cut.reference.state[2]  # reference.PEAK: the estimated peak, the rear's load
    assert cut.reference.reference == pytest.approx(0.7 * peak, rel=1e-12)
    lam = 1.3 * peak
    f_n = 2.0 * static_wheel_load(params)
    est = _estimate(params, lam, _curve_mu(cut, f_n, lam))
    a = cut.step(est, _omega(params, 0.01), np.zeros(4), 8)
    b = plain.step(est, _omega(params, 0.01), np.zeros(4), 8)
    for j in range(4):
        assert a.torque_setpoint[j] == pytest.approx(0.9 * _load_torque(params, est, j), rel=1e-9)
        assert b.torque_setpoint[j] > 1.2 * _load_torque(params, est, j)  # the PI has hardly moved yet
    assert RobustSettings().readhesion_cut == 0.9 and READHESION_LINE == 1.0


def test_the_cut_acts_past_the_estimated_peak_and_not_before(params, tables):
    cut = _robust(params, tables)
    plain = _robust(params, tables, readhesion_cut=None)
    for ctrl in (cut, plain):
        _settled(params, tables, ctrl)
    peak = cut.reference.state[2]
    f_n = 2.0 * static_wheel_load(params)
    lam = 0.98 * peak  # beyond lambda_R (the PI acts), short of the peak
    est = _estimate(params, lam, _curve_mu(cut, f_n, lam))
    for _ in range(50):
        a = cut.step(est, _omega(params, 0.01), np.zeros(4), 8)
        b = plain.step(est, _omega(params, 0.01), np.zeros(4), 8)
        np.testing.assert_array_equal(a.torque_setpoint, b.torque_setpoint)
    assert b.reaction_torque > 0.0  # the PI is reacting: only the cut is missing


def test_after_the_cut_the_pi_goes_on_from_it_and_gives_the_torque_back(params, tables):
    """Bumpless: the PI's state moved with the cut, so while the slip stays past the peak the torque stays at or
    below the cut, and once the slip is back below lambda_R the seed's fast set unwinds the reaction to zero."""
    ctrl = _robust(params, tables)
    calm = _settled(params, tables, ctrl)
    peak = ctrl.reference.state[2]
    f_n = 2.0 * static_wheel_load(params)
    lam = 1.3 * peak
    est = _estimate(params, lam, _curve_mu(ctrl, f_n, lam))
    for _ in range(100):
        cmd = ctrl.step(est, _omega(params, 0.01), np.zeros(4), 8)
        assert np.all(cmd.torque_setpoint <= 0.9 * _load_torque(params, est, 3) * (1 + 1e-9))
    assert ctrl.pi.reaction == pytest.approx(ctrl._ceiling[3] - cmd.torque_setpoint[3], rel=1e-9)
    lam = 0.3 * peak
    est = _estimate(params, lam, 0.05)
    for _ in range(3000):
        cmd = ctrl.step(est, _omega(params, 0.01), np.zeros(4), 8)
    assert cmd.reaction_torque == 0.0
    np.testing.assert_allclose(cmd.torque_setpoint, calm.torque_setpoint, rtol=1e-9)


def test_the_gate_keeps_a_reading_of_worn_wheels_from_cutting(params, tables):
    """Axle 21 read past the peak but carrying half of what the curve carries there (a wheel 1 % smaller reads
    1 % more slip at its true creep): no cut on it, the guard's PI alone. Carrying the curve's mu: the cut."""
    gated = _robust(params, tables)
    plain = _robust(params, tables, readhesion_cut=None)
    ungated = _robust(params, tables, readhesion_gate=0.0)
    for ctrl in (gated, plain, ungated):
        _settled(params, tables, ctrl)
    peak = gated.reference.state[2]
    f_n = 2.0 * static_wheel_load(params)
    lam = np.array([0.01, 0.01, 1.3 * peak, 0.01])
    mu = np.full(4, 0.05)
    mu[2] = 0.5 * _curve_mu(gated, f_n, lam[2])
    est = _estimate(params, lam, mu)
    a = gated.step(est, _omega(params, 0.01), np.zeros(4), 8)
    b = plain.step(est, _omega(params, 0.01), np.zeros(4), 8)
    c = ungated.step(est, _omega(params, 0.01), np.zeros(4), 8)
    np.testing.assert_array_equal(a.torque_setpoint, b.torque_setpoint)
    assert c.torque_setpoint[2] == pytest.approx(0.9 * _load_torque(params, est, 2), rel=1e-9)
    mu[2] = _curve_mu(gated, f_n, lam[2])
    est = _estimate(params, lam, mu)
    a = gated.step(est, _omega(params, 0.01), np.zeros(4), 8)
    assert a.torque_setpoint[2] == pytest.approx(0.9 * _load_torque(params, est, 2), rel=1e-9)
    assert RobustSettings().readhesion_gate == 0.8


def test_the_guard_holds_each_front_axle_at_the_reference_of_its_own_load(params, tables):
    """Axle 11 carrying 20 % less than the rear (as under traction): its peak slip ratio is lower, so is its
    guard's reference. A slip between the two references makes its guard react; on the rear's reference it
    would not."""
    own = _robust(params, tables, readhesion_cut=None)
    rear = _robust(params, tables, readhesion_cut=None, guard_own_load=False)
    q = static_wheel_load(params)
    loads = np.array([1.6 * q, 2.0 * q, 2.0 * q, 2.0 * q])
    for ctrl in (own, rear):
        est = _estimate(params, 0.01, 0.05, loads=loads)
        for _ in range(2500):
            ctrl.step(est, _omega(params, 0.01), np.zeros(4), 8)
    r = own.reference
    lam_r = r.reference
    own_11 = reference_at_load(r.state, *r.kernel_args(), loads[0], V)
    assert reference_at_load(r.state, *r.kernel_args(), loads[3], V) == pytest.approx(lam_r, rel=1e-12)
    assert own_11 < 0.95 * lam_r  # a lighter wheel's peak slip ratio is lower
    lam = np.array([0.5 * (own_11 + lam_r), 0.01, 0.01, 0.01])
    est = _estimate(params, lam, 0.05, loads=loads)
    for _ in range(300):
        a = own.step(est, _omega(params, 0.01), np.zeros(4), 8)
        b = rear.step(est, _omega(params, 0.01), np.zeros(4), 8)
    assert own._guard[0, 1] > 0.0 and rear._guard[0, 1] == 0.0  # PI_REACTION: only the own-load guard reacts
    assert a.torque_setpoint[0] == pytest.approx(own._ceiling[0] - own._guard[0, 1], rel=1e-9)
    assert a.torque_setpoint[0] < b.torque_setpoint[0]
    np.testing.assert_array_equal(a.torque_setpoint[1:], b.torque_setpoint[1:])


def test_reference_at_load_is_the_level_tables_peak_at_that_load(params, tables):
    """With Algorithm 1's levels: margin x lambda_peak(level, Q, v) of Fig 5.4's tables at the given load."""
    ctrl = SlipController(
        params, DT, ControllerConfig(kind="robust", robust=RobustSettings(reference="levels")), tables=tables
    )
    _settled(params, tables, ctrl)
    r = ctrl.reference
    q = static_wheel_load(params)
    for load in (0.7 * q, q, 1.3 * q):
        expected = 0.7 * tables.peak_arrays(np.array([r.level]), np.array([load]), np.array([V]))[0][0]
        assert reference_at_load(r.state, *r.kernel_args(), 2.0 * load, V) == pytest.approx(expected, rel=1e-9)


def test_readhesion_settings_are_validated():
    config = controller_config(
        {"kind": "robust", "robust": {"readhesion_cut": None, "readhesion_gate": 0.5, "guard_own_load": False}},
        "x.yaml",
    )
    assert config.robust == RobustSettings(readhesion_cut=None, readhesion_gate=0.5, guard_own_load=False)
    for bad in (
        {"readhesion_cut": 1.0},
        {"readhesion_cut": -0.1},
        {"readhesion_cut": math.nan},
        {"readhesion_gate": 1.5},
        {"guard_own_load": 1},
    ):
        with pytest.raises(ConfigError, match=r"controller.robust.(readhesion|guard)"):
            controller_config({"kind": "robust", "robust": bad}, "x.yaml")


# --- closed loop: two starts of config/sweeps/robustness.yaml (draws 5 and 25, seed 13) -------------------------

START_LOW_2_MPS = {  # draw 5: notch 8 from 2.2 m/s in low adhesion, four 32 t wagons (docs/controller.md)
    "duration_s": 1.6,
    "pcc_rate_hz": 1000.0,
    "initial_velocity_mps": 2.213,
    "rail_angle_rad": -0.01215,
    "wagons": {"count": 4, "mass_each_kg": 31650.0},
    "notch": [{"t": 0.0, "notch": 8}],
    "adhesion": [{"t": 0.0, "level": "low"}],
    "noise": {
        "radar_speed_mps": 0.1138,
        "acceleration_mps2": 0.01138,
        "pitch_rad": 0.01138,
        "pitch_rate_radps": 0.01138,
    },
    "seed": 839333,
    "estimator": {"kind": "simplified", "model_error": 0.02},
    "wheel_radius_error": [-0.000662, 0.005087, 0.00756, -0.001979],
}
START_LOW_WORN_11 = {  # draw 25: notch 8 from 11.5 m/s in low adhesion, six 39 t wagons, axle 11's wheel 1 % larger
    "duration_s": 1.6,
    "pcc_rate_hz": 1000.0,
    "initial_velocity_mps": 11.53,
    "rail_angle_rad": -0.003419,
    "wagons": {"count": 6, "mass_each_kg": 39360.0},
    "notch": [{"t": 0.0, "notch": 8}],
    "adhesion": [{"t": 0.0, "level": "low"}],
    "noise": {
        "radar_speed_mps": 0.1029,
        "acceleration_mps2": 0.01029,
        "pitch_rad": 0.01029,
        "pitch_rate_radps": 0.01029,
    },
    "seed": 173710,
    "estimator": {"kind": "full", "model_error": 0.02},
    "wheel_radius_error": [0.00994, 0.003288, 0.007559, 8.474e-05],
}


def _start_suppression(case: dict, robust: dict) -> float:
    """The sweep's suppression_s of the start (worst axle, 1.25 x the true low-adhesion peak)."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_analysis.damping_study import suppression_s
    from loco_core.scenario import scenario_from_mapping
    from loco_slip_control.reference import cached_reference_tables

    mapping = copy.deepcopy(case)
    mapping.update(name="start", controller={"kind": "robust", "robust": robust})
    recording = OfflineLoop(scenario_from_mapping(mapping, "start")).run()
    return suppression_s(recording, "low", cached_reference_tables(recording.params), event_s=0.0)


def test_the_cut_suppresses_a_low_adhesion_start_within_the_issues_second():
    """The blind 0.2 s at T* leave the slip running away at 2 m/s, where the PI's error v (lambda - lambda_R) is
    weak: within 1.0 s only with the cut."""
    assert _start_suppression(START_LOW_2_MPS, {}) <= 1.0
    assert _start_suppression(START_LOW_2_MPS, {"readhesion_cut": None}) > 1.0


def test_the_own_load_reference_and_the_cut_hold_a_worn_light_front_axle():
    """Axle 11, the lightest under traction and 1 % larger (read 1 % low, which low rail under load cannot
    calibrate): on the rear's reference it sits just above the line for 1.7 s; on its own load's, with the cut,
    within the issue's 1.0 s."""
    assert _start_suppression(START_LOW_WORN_11, {}) <= 1.0
    assert _start_suppression(START_LOW_WORN_11, {"guard_own_load": False}) > 1.0
    assert _start_suppression(START_LOW_WORN_11, {"reference_margin": 1.0}) > 1.0  # the cut needs the margin
