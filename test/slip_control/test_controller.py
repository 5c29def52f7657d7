"""SlipController and baselines: the step contract, NaN safety, fallback, and a one-wheelset closed loop."""

import math

import numpy as np
import pytest

from loco_core.polach import curves
from loco_core.signals import (
    FAULT_ESTIMATE_INVALID,
    FAULT_INPUT_NAN,
    FAULT_INPUT_OUT_OF_RANGE,
    LEVEL_CODES,
    MODE_FALLBACK,
    STATUS_NOT_CONVERGED,
    STATUS_RADAR_STALE,
    FAULT_ESTIMATE_STALE,
    Estimate,
)
from loco_core.traction import torque_setpoint
from loco_slip_control.controller import KINDS, ControllerConfig, SlipController, make_controller
from loco_slip_control.reference import static_wheel_load

DT = 1e-3


@pytest.fixture(scope="module")
def controllers(params, tables):
    return {
        kind: (lambda k=kind: make_controller(params, DT, ControllerConfig(kind=k), tables=tables)) for kind in KINDS
    }


def _estimate(params, v=10.0, lam22=0.03, mu=0.05, status=0):
    q0 = static_wheel_load(params)
    return Estimate(
        stamp_ns=123,
        velocity=v,
        acceleration=0.2,
        normal_force=np.full(4, 2 * q0),
        adhesion_coefficient=np.full(4, mu),
        slip_ratio=np.array([0.01, 0.01, 0.01, lam22]),
        adhesion_force=np.full(4, mu * 2 * q0),
        wheel_surface_velocity=np.full(4, v),
        status=status,
    )


def _omega(params, v, lam):
    return v * (1.0 + np.asarray(lam)) * params.traction.R / params.geometry.r


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_gives_bounded_finite_commands_on_random_inputs(params, controllers, kind):
    rng = np.random.default_rng(1)
    ctrl = controllers[kind]()
    for _ in range(3000):
        v = rng.uniform(0.0, 40.0)
        lam = rng.uniform(-0.05, 0.5, 4)
        est = _estimate(params, v=v, lam22=lam[3], mu=rng.uniform(0.0, 0.6))
        omega = _omega(params, v, lam) + rng.normal(0, 0.5, 4)
        notch = int(rng.integers(0, 9))
        cmd = ctrl.step(est, omega, rng.uniform(0, 7000, 4), notch)
        t_star = torque_setpoint(notch, omega, params.traction, params.geometry)
        assert np.isfinite(cmd.torque_setpoint).all()
        assert (cmd.torque_setpoint >= 0.0).all() and (cmd.torque_setpoint <= t_star + 1e-9).all()
        assert math.isfinite(cmd.reaction_torque) and math.isfinite(cmd.slip_ratio_reference)
        assert cmd.stamp_ns == 123


BAD = [float("nan"), float("inf"), -float("inf")]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("bad", BAD)
def test_non_finite_inputs_give_a_finite_command_within_limits(params, controllers, kind, bad):
    ctrl = controllers[kind]()
    omega = _omega(params, 10.0, [0.01, 0.01, 0.01, 0.03])
    for _ in range(50):
        ctrl.step(_estimate(params), omega, np.zeros(4), 8)
    cases = []
    for field in ("velocity",):
        est = _estimate(params)
        setattr(est, field, bad)
        cases.append((est, omega, 8))
    for field in ("slip_ratio", "adhesion_coefficient", "normal_force"):
        est = _estimate(params)
        getattr(est, field)[3] = bad
        cases.append((est, omega, 8))
    for j in range(4):
        w = omega.copy()
        w[j] = bad
        cases.append((_estimate(params), w, 8))
    cases.append((_estimate(params), omega, bad))
    for est, w, notch in cases:
        cmd = ctrl.step(est, w, np.full(4, bad), notch)
        t_star = torque_setpoint(8, omega, params.traction, params.geometry)
        assert np.isfinite(cmd.torque_setpoint).all()
        assert (cmd.torque_setpoint >= 0.0).all() and (cmd.torque_setpoint <= t_star + 1e-9).all()
    # the flags say so for at least the estimate and motor-speed cases
    est = _estimate(params)
    est.slip_ratio[3] = bad
    cmd = ctrl.step(est, omega, np.zeros(4), 8)
    if kind in ("seed", "pi_constant", "pi_single_curve", "smc", "mpc"):
        assert cmd.fault_flags & FAULT_INPUT_NAN and cmd.mode == MODE_FALLBACK
    w = omega.copy()
    w[0] = bad
    assert ctrl.step(_estimate(params), w, np.zeros(4), 8).fault_flags & FAULT_INPUT_NAN


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("bad_notch", [9, 255, -1, 4.5, float("nan"), float("inf")])
def test_an_invalid_notch_holds_the_last_valid_one_never_a_higher(params, controllers, kind, bad_notch):
    ctrl, twin = controllers[kind](), controllers[kind]()  # twin: the notch stays at 5
    omega = _omega(params, 10.0, [0.01, 0.01, 0.01, 0.01])
    for _ in range(50):
        ctrl.step(_estimate(params, lam22=0.01), omega, np.zeros(4), 5)
        twin.step(_estimate(params, lam22=0.01), omega, np.zeros(4), 5)
    limit = torque_setpoint(5, omega, params.traction, params.geometry)  # the last valid notch's T*
    for _ in range(50):
        cmd = ctrl.step(_estimate(params, lam22=0.01), omega, np.zeros(4), bad_notch)
        held = twin.step(_estimate(params, lam22=0.01), omega, np.zeros(4), 5)
        assert (cmd.torque_setpoint <= limit + 1e-9).all()
        np.testing.assert_array_equal(cmd.torque_setpoint, held.torque_setpoint)
        assert cmd.fault_flags & (FAULT_INPUT_OUT_OF_RANGE if math.isfinite(bad_notch) else FAULT_INPUT_NAN)
    assert not ctrl.step(_estimate(params, lam22=0.01), omega, np.zeros(4), 6).fault_flags & FAULT_INPUT_OUT_OF_RANGE


def test_an_invalid_notch_first_holds_idle(params, tables):
    ctrl = SlipController(params, DT, ControllerConfig(kind="seed"), tables=tables)
    cmd = ctrl.step(_estimate(params), _omega(params, 10.0, [0.01] * 4), np.zeros(4), 255)
    assert (cmd.torque_setpoint == 0.0).all() and cmd.fault_flags & FAULT_INPUT_OUT_OF_RANGE


def test_invalid_estimate_holds_the_reaction_and_flags(params, tables):
    ctrl = SlipController(params, DT, ControllerConfig(kind="seed"), tables=tables)
    omega = _omega(params, 10.0, [0.01, 0.01, 0.01, 0.08])
    for _ in range(300):  # rear slipping far above any reference: a reaction builds up
        cmd = ctrl.step(_estimate(params, lam22=0.08, mu=0.028), omega, np.zeros(4), 8)
    held = cmd.reaction_torque
    assert held > 0.0
    for _ in range(100):
        bad = ctrl.step(_estimate(params, lam22=0.0, status=STATUS_NOT_CONVERGED), omega, np.zeros(4), 8)
        assert bad.mode == MODE_FALLBACK and bad.fault_flags & FAULT_ESTIMATE_INVALID
        assert bad.reaction_torque == pytest.approx(held)
        assert bad.torque_setpoint[3] == pytest.approx(bad_t_star(params, omega)[3] - held)
    stale = ctrl.step(_estimate(params, lam22=0.08, mu=0.028, status=STATUS_RADAR_STALE), omega, np.zeros(4), 8)
    assert stale.fault_flags & FAULT_ESTIMATE_STALE and stale.mode != MODE_FALLBACK


def bad_t_star(params, omega):
    return torque_setpoint(8, omega, params.traction, params.geometry)


def test_seed_command_structure(params, tables):
    # rear: T*_22 - T_react; front: feed-forward of the rear command plus the speed-differential PD
    ctrl = SlipController(params, DT, ControllerConfig(kind="seed"), tables=tables)
    omega = _omega(params, 10.0, [0.01, 0.01, 0.01, 0.01])
    cmd = ctrl.step(_estimate(params, lam22=0.01), omega, np.zeros(4), 8)
    t_star = bad_t_star(params, omega)
    assert cmd.torque_setpoint[3] == pytest.approx(t_star[3] - cmd.reaction_torque)
    np.testing.assert_allclose(cmd.torque_setpoint[:3], np.minimum(cmd.torque_setpoint[3], t_star[:3]))
    assert cmd.detected_level in LEVEL_CODES.values()
    # a front wheel spinning faster than the rear loses torque
    fast = omega.copy()
    fast[0] *= 1.02
    cmd = ctrl.step(_estimate(params, lam22=0.01), fast, np.zeros(4), 8)
    assert cmd.torque_setpoint[0] < cmd.torque_setpoint[1]
    # with a reaction on the rear wheelset (slipping past its reference) the front axles, at the rear's
    # speed, get the rear's reduced command T_22 = T* - T_react, not T* (Fig 2.6 load sharing)
    ctrl.reset()
    cmd = ctrl.step(_estimate(params, lam22=0.2), omega, np.zeros(4), 8)
    assert cmd.reaction_torque > 100.0
    assert cmd.torque_setpoint[3] == pytest.approx(t_star[3] - cmd.reaction_torque)
    np.testing.assert_allclose(cmd.torque_setpoint[:3], cmd.torque_setpoint[3], rtol=1e-12)


def test_rule_based_cuts_fast_and_recovers_stepwise(params, tables):
    ctrl = make_controller(params, DT, ControllerConfig(kind="rule_based"), tables=tables)
    v = 10.0
    ok = _omega(params, v, [0.01] * 4)
    slip = _omega(params, v, [0.01, 0.01, 0.01, 0.08])  # 0.8 m/s > 0.5 m/s threshold on axle 22
    for _ in range(100):
        cmd = ctrl.step(_estimate(params), ok, np.zeros(4), 8)
    t_star = bad_t_star(params, ok)
    np.testing.assert_allclose(cmd.torque_setpoint, t_star)
    cmd = ctrl.step(_estimate(params), slip, np.zeros(4), 8)
    assert cmd.torque_setpoint[3] <= 0.5 * bad_t_star(params, slip)[3] + 1e-9  # immediate cut
    fractions = []
    for _ in range(2000):
        cmd = ctrl.step(_estimate(params), ok, np.zeros(4), 8)
        fractions.append(cmd.torque_setpoint[3] / t_star[3])
    f = np.array(fractions)
    # hold 0.3 s, then +0.05 every 0.1 s: back to 1 within 0.3 + 10 x 0.1 s, in discrete steps
    assert np.all(f[:290] == pytest.approx(f[0]))
    assert f[1400] == pytest.approx(1.0)
    assert 8 <= np.count_nonzero(np.diff(f) > 1e-9) <= 11


def _one_wheelset_loop(params, ctrl, level, seconds=6.0, v=10.0):
    """Rear wheelset as a rigid body on Polach contact, vehicle speed constant, motor lag tau_M.

    J d(omega_w)/dt = R T_M - r F_a,  F_a = mu(level, Q, lambda, v) F_N,  tau_M dT_M/dt = T_cmd - T_M.
    All four axles see the same wheelset (the front ones are driven by the PD); estimates = truth.
    """
    i = params.inertias
    R, r = params.traction.R, params.geometry.r
    J = i.I_L + i.I_R + i.I_G + R**2 * (i.I_P + i.I_M)
    q = static_wheel_load(params)
    curve = curves(params)[level]
    lam0 = 0.5 * curve.peak(q, v)[0]
    w = np.full(4, v * (1 + lam0) / r)
    t_m = np.zeros(4)
    n = int(seconds / DT)
    slip_v = np.empty((n, 4))
    lam_ref = np.empty(n)
    for k in range(n):
        lam = (w * r - v) / v
        mu = curve.adhesion_coefficient_at(q, lam, v)
        f_a = mu * 2 * q
        est = Estimate(
            stamp_ns=k,
            velocity=v,
            normal_force=np.full(4, 2 * q),
            adhesion_coefficient=mu,
            slip_ratio=lam,
            adhesion_force=f_a,
        )
        cmd = ctrl.step(est, w * R, t_m, 8)
        t_m += DT / params.traction.tau_M * (cmd.torque_setpoint - t_m)
        w += DT * (R * t_m - r * f_a) / J
        slip_v[k], lam_ref[k] = w * r - v, cmd.slip_ratio_reference
    return slip_v, lam_ref, curve.peak(q, v)[0]


def test_seed_controller_holds_slip_at_the_peak_where_the_curve_alone_runs_away(params, tables):
    # Notch 8 at 10 m/s asks 19.9 kN per axle; very low rail gives at most 0.0287 x 240 kN = 6.9 kN.
    none = make_controller(params, DT, ControllerConfig(kind="none"), tables=tables)
    slip_none, _, _ = _one_wheelset_loop(params, none, "very_low")
    assert slip_none[-1, 3] > 3.0  # runaway slip
    seed = make_controller(params, DT, ControllerConfig(kind="seed"), tables=tables)
    slip_seed, lam_ref, lam_peak = _one_wheelset_loop(params, seed, "very_low")
    v = 10.0
    assert slip_seed.max() < 1.0  # the seed's v_smax: no unstable runaway
    # the rear wheelset settles on its reference (the peak, scale 1), within 10 % over the last second
    tail = slip_seed[-1000:, 3] / v
    assert lam_ref[-1] == pytest.approx(lam_peak, rel=0.01)
    assert np.all(np.abs(tail / lam_ref[-1] - 1.0) < 0.10)
