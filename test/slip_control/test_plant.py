"""Plant normalisation (5.1)-(5.10), (5.19)-(5.20)."""

import numpy as np
import pytest

from loco_core.traction import max_motor_torque
from loco_core.wheelset import torsional_frequencies_hz
from loco_slip_control.plant import frequency_response, plant_scaling, rigid_body_gain, transfer_function


def test_scaling_factors_follow_5_10(params):
    s = plant_scaling(params)
    R, r = params.traction.R, params.geometry.r
    T_max = max_motor_torque(params.traction, params.geometry)
    assert s.D_e == pytest.approx(R / r * 1.0)
    assert s.D_u == pytest.approx(T_max)
    assert s.D_d == pytest.approx(0.95 * R / r * T_max)
    # 0.95 of one axle's share of F_max (Table B.8): F_tmax = R/r T_Mmax = F_max / n
    assert s.D_d == pytest.approx(0.95 * params.traction.F_max / params.traction.n_axles)


def test_minimal_models_drop_one_state_and_keep_the_integrator(plant):
    # 8 states of (4.1a) minus the absolute angle, which no velocity output sees
    for sys in (plant.G_tilde, plant.G_d_tilde, plant.G_new):
        assert sys.nstates == 7
        poles = np.linalg.eigvals(sys.A)
        assert np.min(np.abs(poles)) < 1e-9  # free rotation without adhesion: an integrator


def test_low_frequency_is_the_rigid_wheelset(params, plant):
    # below the first torsional mode (~61 Hz) every spring is rigid:
    # G_new ~ r R / (J s), G~ ~ R^2 / (J s), G~_d ~ -r R / (J s)
    k = rigid_body_gain(params)
    R, r = params.traction.R, params.geometry.r
    w = np.array([0.1, 1.0, 10.0])  # flexible residual ~ (10 / 386)^2 < 1e-3 at the top point
    np.testing.assert_allclose(frequency_response(plant.G_new, w) * 1j * w, k, rtol=2e-3)
    np.testing.assert_allclose(frequency_response(plant.G_tilde, w) * 1j * w, k * R / r, rtol=2e-3)
    np.testing.assert_allclose(frequency_response(plant.G_d_tilde, w) * 1j * w, -k, rtol=2e-3)


def test_resonances_are_the_torsional_modes(params, plant):
    # |G~| peaks at the lightly damped torsional modes of Section 4.2.1 (61 Hz, 75 Hz, 561 Hz)
    modes = torsional_frequencies_hz(params) * 2 * np.pi
    for wm in modes:
        w = wm * np.linspace(0.9, 1.1, 2001)
        mag = np.abs(frequency_response(plant.G_tilde, w))
        assert w[np.argmax(mag)] == pytest.approx(wm, rel=0.02)


def test_transfer_function_matches_state_space(plant):
    w = np.logspace(-1, 4, 200)
    for sys in (plant.G_tilde, plant.G_d_tilde, plant.G_new):
        tf = transfer_function(sys)
        assert np.count_nonzero(tf.poles() == 0) == 1  # exact integrator
        np.testing.assert_allclose(tf(1j * w), frequency_response(sys, w), rtol=1e-6)


def test_scaled_models_are_5_8_and_5_9(plant):
    w = np.array([1.0, 100.0])
    s = plant.scaling
    np.testing.assert_allclose(frequency_response(plant.G, w), frequency_response(plant.G_tilde, w) * s.D_u / s.D_e)
    np.testing.assert_allclose(frequency_response(plant.G_d, w), frequency_response(plant.G_d_tilde, w) * s.D_d / s.D_e)
