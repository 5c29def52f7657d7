"""Speed-differential PD (Section 5.3, Fig 5.1, (5.11)-(5.13), Fig 5.2)."""

import control as ct
import numpy as np
import pytest

from loco_core.wheelset import torsional_frequencies_hz
from loco_slip_control.speed_differential import (
    SpeedDifferentialPD,
    discrete_derivative_coefficients,
    disturbance_gain,
    loop_responses,
)

OMEGA = np.logspace(-2, 4.5, 6000)  # rad/s, past the 561 Hz mode (3.5e3 rad/s)


def _gains(params):
    c = params.controller
    return c.K_P, c.K_D, c.tau_D


def test_pd_meets_disturbance_rejection_5_12(params, plant):
    # (5.12): |S(jw)| < 1/|G_d(jw)| for all w, i.e. |y/d| = |S G_d| < 1 in the scaled units of (5.9),
    # with G_M = 1 as in the seed's design (Section 5.3.2). Gains physical (N m per rad/s).
    K_P, K_D, tau_D = _gains(params)
    gain = disturbance_gain(plant, K_P, K_D, tau_D, OMEGA)
    assert gain.max() < 1.0
    # margin: the worst point is the 60 Hz mode; the integrator region gives 0.95 T_Mmax / (D_e K_P)
    s = plant.scaling
    assert gain[0] == pytest.approx(0.95 * s.D_u / (s.D_e * K_P), rel=0.01)
    assert 1.0 / gain.max() > 1.2


def test_pd_attenuates_resonant_peaks_of_L_relative_to_P(params, plant):
    # Fig 5.2 bottom: at the 61 Hz and 75 Hz modes, where |L_P| = |K_P G| rises above 1, the PD loop
    # gain L_PD (5.13) is over ten times lower and stays below 1; at the 561 Hz mode, where L_P is
    # already small, the PD is still lower.
    K_P, K_D, tau_D = _gains(params)
    modes = torsional_frequencies_hz(params) * 2 * np.pi
    for k, wm in enumerate(modes):
        w = wm * np.linspace(0.95, 1.05, 801)
        loops = loop_responses(plant.G_tilde, K_P, K_D, tau_D, w)
        peak_p = np.abs(loops["L_P"]).max()
        peak_pd = np.abs(loops["L_PD"]).max()
        if k < 2:
            assert peak_p > 1.0 and peak_pd < 1.0 and peak_pd < peak_p / 10.0, (wm, peak_p, peak_pd)
        else:
            assert peak_pd < peak_p, (wm, peak_p, peak_pd)
    # at low frequency the two loops differ only by the static factor 1 + K_D / J_M of the derivative feedback
    loops = loop_responses(plant.G_tilde, K_P, K_D, tau_D, np.array([0.1]))
    j_motor = 1.0 / np.abs(loops["G"][0] * 1j * 0.1)  # inertia referred to the motor shaft
    assert np.abs(loops["L_PD"][0] / loops["L_P"][0]) == pytest.approx(1.0 / (1.0 + K_D / j_motor), rel=1e-3)


def test_p_alone_violates_5_12_only_at_the_75_hz_mode(params, plant):
    # Recorded finding (docs/controller.md): with the physical gain reading the P controller exceeds
    # 1/|G_d| in a narrow band at the 470 rad/s mode; elsewhere it satisfies (5.12).
    K_P, _, tau_D = _gains(params)
    gain = disturbance_gain(plant, K_P, 0.0, tau_D, OMEGA)
    bad = OMEGA[gain >= 1.0]
    assert bad.size > 0
    assert bad.min() > 350.0 and bad.max() < 500.0


def test_discrete_pd_loop_is_stable_at_the_pcc_rate(params, plant):
    # The sampled loop: ZOH plant with the inverter/motor lag tau_M (Table B.8), Tustin PD at dt = 1 ms,
    # one period of computation delay. All closed-loop poles inside the unit circle.
    K_P, K_D, tau_D = _gains(params)
    dt = 1e-3
    plant_d = ct.c2d(plant.G_tilde * plant.motor_lag, dt, method="zoh")
    a, b = discrete_derivative_coefficients(tau_D, dt)
    controller = ct.tf([K_P + K_D * b, -K_P * a - K_D * b], [1.0, -a], dt)  # K_P + K_D b (z - 1)/(z - a)
    delay = ct.tf([1.0], [1.0, 0.0], dt)
    loop = ct.ss(controller) * ct.ss(plant_d) * ct.ss(delay)
    closed = ct.feedback(loop, 1)
    assert np.max(np.abs(np.linalg.eigvals(closed.A))) < 1.0


def test_tustin_derivative_integrates_back_to_the_speed_step(params):
    # sum_k d_k dt = delta omega exactly for the Tustin filter (DC gain of D(z)/s is 1); the decay is a^k
    K_P, K_D, tau_D = _gains(params)
    dt = 1e-3
    pd = SpeedDifferentialPD(K_P, K_D, tau_D, dt, n_axles=1)
    upper = np.array([1e9])
    pd.step(100.0, np.array([100.0]), 0.0, upper)
    d = []
    for _ in range(200):
        pd.step(100.0, np.array([101.0]), 0.0, upper)
        d.append(pd.derivative[0])
    a, b = discrete_derivative_coefficients(tau_D, dt)
    assert d[0] == pytest.approx(b * 1.0)
    assert d[1] == pytest.approx(a * b)
    assert np.sum(d) * dt == pytest.approx(1.0, rel=1e-9)


def test_pd_law_and_clipping(params):
    K_P, K_D, tau_D = _gains(params)
    pd = SpeedDifferentialPD(K_P, K_D, tau_D, 1e-3)
    upper = np.array([5000.0, 5000.0, 100.0])
    out = pd.step(110.0, np.array([110.0, 109.0, 100.0]), 1000.0, upper)
    # first sample: no derivative kick; T = T_ff + K_P (omega_ref - omega), clipped to [0, T*]
    np.testing.assert_allclose(out, [1000.0, 1000.0 + K_P * 1.0, 100.0])
    out = pd.step(110.0, np.array([111.0, 109.0, 100.0]), 1000.0, upper)
    a, b = discrete_derivative_coefficients(tau_D, 1e-3)
    assert out[0] == pytest.approx(max(1000.0 - K_P * 1.0 - K_D * b * 1.0, 0.0))
    slip = pd.step(110.0, np.array([130.0, 109.0, 100.0]), 1000.0, upper)
    assert slip[0] == 0.0  # a slipping front wheel loses its torque
