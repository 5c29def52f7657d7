"""The simulator's sensor samples and ground truth (Section 4.8.1 noise, (4.19) IMU, (3.46) slip) against the state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loco_core.polach import V_REGULARISATION
from loco_core.traction import torque_setpoint
from loco_sim.model import v_index
from loco_sim.simulator import Simulator

SEC4_8_NOISE = {"radar_speed_mps": 0.1, "acceleration_mps2": 0.01, "pitch_rad": 0.01, "pitch_rate_radps": 0.01}


def _drive(sim, periods, notch=8):
    """Open loop on the tractive-effort curve (each motor's own speed); yields (measurement, truth) per period."""
    p = sim.params
    for _ in range(periods):
        m, truth = sim.measure(), sim.truth()
        yield m, truth
        sim.step(torque_setpoint(notch, truth.motor_velocity, p.traction, p.geometry))


@pytest.mark.parametrize("grade_deg", [0.0, 1.0, -2.0])
def test_at_rest_the_aligned_imu_reads_the_rail_angle(scenario_factory, grade_deg):
    """The IMU is aligned to read zero at rest on level track, so at rest on a grade it reads the grade
    (the body's extra pitch from the load shift is micro-radians), and the accelerometer -g sin(beta)."""
    angle = math.radians(grade_deg)
    sim = Simulator(scenario_factory(notch=[{"t": 0.0, "notch": 0}], rail_angle_rad=angle))
    m = sim.measure()
    assert m.pitch == pytest.approx(angle, abs=1e-5)
    assert m.acceleration == pytest.approx(-sim.params.environment.g * math.sin(angle), rel=1e-6, abs=1e-9)


def test_noise_free_sensors_read_the_truth(scenario_factory):
    """Without noise every sample is the true value: radar = v, accelerometer = dv/dt, encoders = motor
    speeds, torque feedback = applied motor torque, pitch = beta + (theta_V - its level static value)."""
    sim = Simulator(scenario_factory(initial_velocity_mps=5.0, duration_s=0.3))
    level = sim.level_body_pitch
    for m, truth in _drive(sim, 300, notch=3):
        assert m.radar_speed == truth.velocity
        assert m.acceleration == truth.acceleration
        np.testing.assert_array_equal(m.motor_velocity, truth.motor_velocity)
        np.testing.assert_array_equal(m.motor_torque, truth.motor_torque)
        assert m.pitch == pytest.approx(truth.rail_angle + truth.body_pitch - level, abs=1e-15)
    assert truth.acceleration > 0.0  # it was driving up the grade (rolling back: -0.17 m/s^2)


def test_noise_has_the_scenarios_standard_deviations(scenario_factory):
    """Zero-mean Gaussian, the sec4_8 sigmas: 2000 samples estimate each within 6 % (4 standard errors);
    the pitch rate against the body's true pitch rate (the truth carries the pitch, not its rate)."""
    sim = Simulator(scenario_factory(initial_velocity_mps=5.0, duration_s=2.0, noise=SEC4_8_NOISE, seed=11))
    level = sim.level_body_pitch
    errors = {name: [] for name in SEC4_8_NOISE}
    for m, truth in _drive(sim, 2000, notch=2):
        errors["radar_speed_mps"].append(m.radar_speed - truth.velocity)
        errors["acceleration_mps2"].append(m.acceleration - truth.acceleration)
        errors["pitch_rad"].append(m.pitch - (truth.rail_angle + truth.body_pitch - level))
        errors["pitch_rate_radps"].append(m.pitch_rate - sim.state[v_index("theta_V")])
    for name, sigma in SEC4_8_NOISE.items():
        e = np.array(errors[name])
        assert np.std(e) == pytest.approx(sigma, rel=0.06), name
        assert abs(np.mean(e)) < 4.0 * sigma / math.sqrt(e.size), name


def test_truth_slip_ratio_is_over_the_wheelsets_own_speed(scenario_factory):
    """(3.46b): lambda = v_s / v_W with v_W the wheelset's speed (= surface speed - slip velocity), with the
    standstill regularisation; checked while the wheels spin at several times the train's speed."""
    sim = Simulator(scenario_factory(initial_velocity_mps=2.0, adhesion=[{"t": 0.0, "level": "very_low"}]))
    for _, truth in _drive(sim, 1000):  # noqa: B007 (the last truth is checked below)
        pass
    v_wheelset = truth.wheel_surface_velocity - truth.slip_velocity
    assert np.all(truth.slip_velocity > 2.0 * v_wheelset)
    np.testing.assert_allclose(
        truth.slip_ratio, truth.slip_velocity / np.sqrt(v_wheelset**2 + V_REGULARISATION**2), rtol=1e-12
    )


def test_truth_adhesion_force_is_both_wheels_contact_forces(scenario_factory):
    """F_a per wheelset = F_aL + F_aR from the model's nine contact forces at the state, also while the left
    and right wheels oscillate against each other in slip (their forces then differ)."""
    sim = Simulator(scenario_factory(initial_velocity_mps=2.0, adhesion=[{"t": 0.0, "level": "very_low"}]))
    model = sim.model
    differs = 0.0
    for k, (_, truth) in enumerate(_drive(sim, 600)):
        if k % 50:
            continue
        # model.observe @ state as the integrator computes it (numpy's product rounds differently, and at
        # zero slip a force of 1e-11 N is not within rtol of 0)
        observed = sim.integrator.evaluate(sim.state, sim.environment()).observed
        forces, _ = model.contact_forces(observed, sim.environment(), with_slope=False)
        np.testing.assert_allclose(truth.adhesion_force, forces[0:8:2] + forces[1:8:2], rtol=1e-12)
        differs = max(differs, float(np.max(np.abs(forces[0:8:2] - forces[1:8:2]))))
    assert differs > 1.0  # N: the check saw unequal left and right forces


def test_each_noise_sample_is_the_next_draw_of_the_seeded_stream(scenario_factory):
    """Period by period, one standard normal per noise sample from default_rng(seed), in the order radar
    (its periods only), motor velocities, motor torques, accelerometer, pitch, pitch rate."""
    noise = {**SEC4_8_NOISE, "motor_velocity_radps": 0.5, "motor_torque_Nm": 20.0}
    sim = Simulator(scenario_factory(noise=noise, radar_rate_hz=250.0))
    rng = np.random.default_rng(sim.scenario.seed)
    n = sim.scenario.noise
    for k, (m, truth) in enumerate(_drive(sim, 12)):
        if k % 4 == 0:
            assert m.radar_speed == truth.velocity + n.radar_speed_mps * rng.standard_normal()
            assert m.radar_stamp_ns == truth.stamp_ns
        velocity_noise, torque_noise = rng.standard_normal(4), rng.standard_normal(4)
        np.testing.assert_array_equal(m.motor_velocity, truth.motor_velocity + n.motor_velocity_radps * velocity_noise)
        np.testing.assert_array_equal(m.motor_torque, truth.motor_torque + n.motor_torque_Nm * torque_noise)
        assert m.acceleration == truth.acceleration + n.acceleration_mps2 * rng.standard_normal()
        pitch = sim.scenario.rail_angle_rad + truth.body_pitch - sim.level_body_pitch
        assert m.pitch == pitch + n.pitch_rad * rng.standard_normal()
        assert m.pitch_rate == sim.state[v_index("theta_V")] + n.pitch_rate_radps * rng.standard_normal()


@pytest.mark.parametrize("command", [[math.nan, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
def test_a_bad_torque_command_is_refused_and_changes_nothing(scenario_factory, command):
    sim = Simulator(scenario_factory())
    x = sim.state.copy()
    with pytest.raises(ValueError, match="torque command"):
        sim.step(command)
    assert sim.period == 0
    np.testing.assert_array_equal(sim.state, x)
