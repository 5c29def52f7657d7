"""PI slip controller (Section 5.4, Fig 5.3, (5.14)-(5.20)) and its gain-unit interpretation."""

import math

import control as ct
import numpy as np
import pytest

from loco_slip_control.pi_slip import PIGains, PISlipController
from loco_slip_control.plant import rigid_body_gain

LN50 = math.log(50.0)  # 2 % envelope: exp(-sigma t_s) = 0.02


def _closed_loop(G_new, gains: PIGains, lag=None):
    K = ct.ss(ct.tf([gains.K_p, gains.K_i], [1.0, 0.0]))  # N m per m/s slip-velocity error (5.15)
    plant = G_new if lag is None else G_new * lag
    return ct.feedback(plant * K, 1)


def _dominant_settling_time(closed) -> float:
    poles = np.linalg.eigvals(closed.A)
    slow = poles[np.argmin(np.abs(poles))]  # dominant (slowest-decaying, lowest-frequency) pair
    assert slow.real < 0.0
    return LN50 / -slow.real


@pytest.mark.parametrize("which, seed_ts", [("slow", 0.88), ("fast", 0.5)])
def test_settling_times_on_G_new_match_the_seed(params, plant, which, seed_ts):
    # Section 5.4.2: 2 % settling 0.88 s for (K_p, K_i), 0.5 s for (K_pfast, K_ifast) on G_new (5.19).
    # The PI acts on v_hat (lambda_hat - lambda_R) in m/s and outputs N m. The dominant closed-loop
    # pair on the full flexible G_new gives ln(50)/sigma = 0.907 s and 0.502 s. Tolerance 5 %:
    # the seed states neither its settling-time definition nor more than two digits (0.88, 0.5).
    # A scaled-plant reading of the gains (x D_u/D_e = 585) would give settling times ~600 times shorter.
    gains = getattr(PIGains, which)(params.controller)
    ts = _dominant_settling_time(_closed_loop(plant.G_new, gains))
    assert ts == pytest.approx(seed_ts, rel=0.05)
    # the dominant pair is the rigid-wheelset loop s^2 + k K_p s + k K_i (k = r R / J)
    k = rigid_body_gain(params)
    assert ts == pytest.approx(LN50 / (0.5 * k * gains.K_p), rel=0.01)


def test_table_anti_windup_gains_are_reciprocal_proportional_gains(params):
    c = params.controller
    assert c.K_a == pytest.approx(1.0 / c.K_p, rel=1e-3)
    assert c.K_afast == pytest.approx(1.0 / c.K_pfast, rel=1e-3)


@pytest.mark.parametrize("which", ["slow", "fast"])
def test_pi_loop_on_flexible_G_new_is_stable_with_the_motor_lag(params, plant, which):
    # Non-collocated (motor torque in, wheel speed out): on G_new alone the PI destabilises the 75 Hz
    # mode (recorded in docs/controller.md); with the inverter/motor lag tau_M of Table B.8 it is stable.
    gains = getattr(PIGains, which)(params.controller)
    assert np.max(np.linalg.eigvals(_closed_loop(plant.G_new, gains).A).real) > 0.0
    assert np.max(np.linalg.eigvals(_closed_loop(plant.G_new, gains, plant.motor_lag).A).real) < 0.0


def test_discrete_pi_reproduces_the_continuous_loop(params):
    # Reference step on the rigid plant G_new ~ k/s with one gain set: the discrete PI (forward-Euler
    # integrator, period 1 ms) follows the continuous closed loop y/r = k K(s) / (s + k K(s)) to within
    # the O(dt omega_n) = 1 % discretisation error.
    c = params.controller
    g = PIGains.slow(c)
    dt, v, k = 1e-3, 10.0, rigid_body_gain(params)
    pi = PISlipController(g, g, dt)
    pi.integrator = 3000.0  # start inside the saturation band, away from both limits
    n = 3000
    v_s = 0.02 * v
    ref0, ref1 = 0.02, 0.01
    out = np.empty(n)
    base = 3000.0
    for i in range(n):
        t = pi.step(v_s / v, ref1, v, 1e6)
        v_s += dt * k * (base - t)  # equilibrium at T_react = 3000 N m
        out[i] = v_s
    cont = ct.feedback(ct.tf([k], [1, 0]) * ct.tf([g.K_p, g.K_i], [1, 0]), 1)
    time = np.arange(1, n + 1) * dt
    expected = ref0 * v + (ref1 - ref0) * v * ct.step_response(cont, time).outputs
    np.testing.assert_allclose(out, expected, atol=0.01 * abs(ref1 - ref0) * v)


def test_error_is_slip_velocity_and_gain_set_switches(params):
    c = params.controller
    pi = PISlipController(PIGains.slow(c), PIGains.fast(c), 1e-3)
    t = pi.step(0.03, 0.02, 10.0, 5000.0)  # e = 10 * 0.01 = 0.1 m/s > 0: slow set
    assert not pi.fast_active
    assert t == pytest.approx(c.K_p * 0.1)
    assert pi.integrator == pytest.approx(1e-3 * c.K_i * 0.1)
    pi.step(0.01, 0.02, 10.0, 5000.0)
    assert pi.fast_active


def test_reaction_saturates_within_zero_and_T_star(params):
    c = params.controller
    pi = PISlipController(PIGains.slow(c), PIGains.fast(c), 1e-3)
    for _ in range(5000):
        t = pi.step(0.5, 0.02, 20.0, 1800.0)
        assert 0.0 <= t <= 1800.0
    assert t == 1800.0
    for _ in range(5000):
        t = pi.step(0.0, 0.02, 20.0, 1800.0)
        assert 0.0 <= t <= 1800.0
    assert t == 0.0


def _time_to_release(K_a_scale: float, params) -> float:
    """Slip above the reference for 2 s (reaction saturated at T*), then 0.005 below it."""
    c = params.controller
    slow, fast = PIGains.slow(c), PIGains.fast(c)
    slow = PIGains(slow.K_p, slow.K_i, slow.K_a * K_a_scale)
    fast = PIGains(fast.K_p, fast.K_i, fast.K_a * K_a_scale)
    dt, v, t_star = 1e-3, 10.0, 1800.0
    pi = PISlipController(slow, fast, dt)
    for _ in range(2000):
        pi.step(0.08, 0.03, v, t_star)  # 0.5 m/s above the reference slip velocity
    for i in range(20000):
        if pi.step(0.025, 0.03, v, t_star) == 0.0:
            return i * dt
    return math.inf


def test_anti_windup_releases_the_reaction_when_slip_stops(params):
    # With back-calculation the integrator stays near T* while saturated; once the slip ratio is
    # 0.005 below the reference (e = -0.05 m/s) the fast PI unwinds it at K_ifast |e| = 1606 N m/s,
    # so T_react reaches 0 within (T* - K_pfast |e|) / (K_ifast |e|) = 1.0 s, plus the tracking lag.
    c = params.controller
    e = 0.05
    bound = (1800.0 - c.K_pfast * e) / (c.K_ifast * e)
    released = _time_to_release(1.0, params)
    assert released < 1.1 * bound
    # without anti-windup the integrator winds up to K_i * 0.5 m/s * 2 s on top of T* and releases far later
    assert _time_to_release(0.0, params) > released + 0.5 * (c.K_i * 0.5 * 2.0) / (c.K_ifast * e)


def test_hold_keeps_the_reaction_within_the_new_limit(params):
    c = params.controller
    pi = PISlipController(PIGains.slow(c), PIGains.fast(c), 1e-3)
    for _ in range(500):
        pi.step(0.1, 0.02, 10.0, 3000.0)
    held = pi.reaction
    assert pi.hold(3000.0) == held
    assert pi.hold(held / 2) == held / 2
    assert pi.hold(-5.0) == 0.0
