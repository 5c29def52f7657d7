"""Physics invariants of the train model (Chapter 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.traction import torque_setpoint
from loco_sim.model import N_STATES, TORQUE, V_WAG, Environment, TrainModel, q_index, v_index
from loco_sim.simulator import Simulator


@pytest.fixture(scope="module")
def model():
    return TrainModel(load_parameters())


def test_model_order_is_61_plus_four_motor_lags(model):
    """(3.33)-(3.37): 58 locomotive states and 3 wagon states; (3.39) adds one lag per motor."""
    assert N_STATES == 61 + 4
    assert model.A.shape == (N_STATES, N_STATES)


@pytest.mark.parametrize("rail_angle", [0.0, math.radians(1.0)])
def test_static_normal_forces_carry_the_weight(model, rail_angle):
    """At the static state, sum F_N = m g cos(beta) (3.44), and vertical/pitch accelerations vanish."""
    p = model.params
    x = model.initial_state(0.0, Environment(rail_angle, "dry"))
    total = model.normal_forces(x, rail_angle).sum()
    assert total == pytest.approx(p.masses.locomotive * p.environment.g * math.cos(rail_angle), rel=1e-12)
    dx = model.derivative(x, np.zeros(4), Environment(rail_angle, "dry"))
    for name in ("z_V", "z_B1", "z_B2", "theta_V", "theta_B1", "theta_B2"):
        assert abs(dx[v_index(name)]) < 1e-9


def test_rear_wheelsets_carry_more_at_rest(model):
    """Table B.7: the body's CoG is towards the rear (L_B1 > L_B2)."""
    x = model.initial_state(0.0, Environment(0.0, "dry"))
    f = model.normal_forces(x, 0.0)
    assert f[2] > f[0] and f[3] > f[1]


def test_rest_stays_at_rest(scenario_factory):
    """Level track, zero torque, from the static equilibrium: nothing moves in 1 s."""
    sim = Simulator(scenario_factory(rail_angle_rad=0.0, notch=[{"t": 0.0, "notch": 0}]))
    x0 = sim.state.copy()
    while not sim.finished:
        sim.step(np.zeros(4))
    velocities = sim.state[29:58]
    assert np.max(np.abs(velocities)) < 1e-9
    assert np.max(np.abs(sim.state[:29] - x0[:29])) < 1e-9


def test_longitudinal_momentum_balance(model):
    """d/dt of the train's momentum = adhesion forces - gravity - Davis resistance (internal forces cancel).

    Checked at a slipping, deflected state with theta_V = 0 (so the coupler acts along x only).
    """
    p = model.params
    env = Environment(math.radians(1.0), "low")
    rng = np.random.default_rng(11)
    x = model.initial_state(3.0, env)
    x[[q_index(n) for n in ("x_B1", "x_W11", "x_W22", "z_V", "theta_B2")]] += rng.normal(scale=1e-4, size=5)
    x[v_index("theta_L11")] += 0.5 / p.geometry.r          # wheelset 11 slipping
    x[v_index("theta_R22")] += 0.1 / p.geometry.r
    x[q_index("theta_V")] = 0.0
    x[TORQUE] = 4000.0
    dx = model.derivative(x, np.full(4, 4000.0), env)
    m = p.masses
    masses = {"x_V": m.m_V, "x_B1": m.m_B1, "x_B2": m.m_B2, "x_W11": m.m_W, "x_W12": m.m_W, "x_W21": m.m_W, "x_W22": m.m_W}
    momentum_rate = sum(mass * dx[v_index(n)] for n, mass in masses.items()) + p.wagons.m_W * dx[V_WAG]
    forces, _ = model.contact_forces(model.observe @ x, env, with_slope=False)
    total_mass = m.locomotive + p.wagons.m_W
    external = forces.sum() - total_mass * p.environment.g * math.sin(env.rail_angle) - model.davis_resistance(x[V_WAG])
    assert momentum_rate == pytest.approx(external, rel=1e-9, abs=1e-6)


def test_standstill_start_does_not_blow_up(scenario_factory):
    """Full notch from rest on dry rail: the slip-ratio regularisation keeps everything finite and bounded."""
    sim = Simulator(scenario_factory(duration_s=2.0, notch=[{"t": 0.0, "notch": 8}],
                                     adhesion=[{"t": 0.0, "level": "dry"}]))
    p = sim.params
    while not sim.finished:
        m = sim.measure()
        sim.step(torque_setpoint(sim.notch(), m.motor_velocity, p.traction, p.geometry))
        truth = sim.truth()
        assert np.all(np.isfinite(sim.state))
    # 2 s at up to F_max = 287.6 kN on 112.7 t: the train cannot exceed F_max t / m
    assert 0.0 < truth.velocity < p.traction.F_max * 2.0 / (p.masses.locomotive + p.wagons.m_W)
    assert np.all(truth.slip_velocity < 2.0)
