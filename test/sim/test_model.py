"""Physics invariants of the train model (Chapter 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.traction import torque_setpoint
from loco_sim.model import N_STATES, TORQUE, V_WAG, X_WAG, Environment, TrainModel, q_index, v_index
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
    x[v_index("theta_L11")] += 0.5 / p.geometry.r  # wheelset 11 slipping
    x[v_index("theta_R22")] += 0.1 / p.geometry.r
    x[q_index("theta_V")] = 0.0
    x[TORQUE] = 4000.0
    dx = model.derivative(x, np.full(4, 4000.0), env)
    m = p.masses
    masses = {
        "x_V": m.m_V,
        "x_B1": m.m_B1,
        "x_B2": m.m_B2,
        "x_W11": m.m_W,
        "x_W12": m.m_W,
        "x_W21": m.m_W,
        "x_W22": m.m_W,
    }
    momentum_rate = sum(mass * dx[v_index(n)] for n, mass in masses.items()) + p.wagons.m_W * dx[V_WAG]
    forces, _ = model.contact_forces(model.observe @ x, env, with_slope=False)
    total_mass = m.locomotive + p.wagons.m_W
    external = forces.sum() - total_mass * p.environment.g * math.sin(env.rail_angle) - model.davis_resistance(x[V_WAG])
    assert momentum_rate == pytest.approx(external, rel=1e-9, abs=1e-6)


def test_standstill_start_does_not_blow_up(scenario_factory):
    """Full notch from rest on dry rail: the slip-ratio regularisation keeps everything finite and bounded."""
    sim = Simulator(
        scenario_factory(duration_s=2.0, notch=[{"t": 0.0, "notch": 8}], adhesion=[{"t": 0.0, "level": "dry"}])
    )
    p = sim.params
    while not sim.finished:
        m = sim.measure()
        sim.step(torque_setpoint(sim.notch(), m.motor_velocity, p.traction, p.geometry))
        truth = sim.truth()
        assert np.all(np.isfinite(sim.state))
    # 2 s at up to F_max = 287.6 kN on 112.7 t: the train cannot exceed F_max t / m
    assert 0.0 < truth.velocity < p.traction.F_max * 2.0 / (p.masses.locomotive + p.wagons.m_W)
    assert np.all(truth.slip_velocity < 2.0)


@pytest.mark.parametrize("v", [2.0, 10.0, 25.0])
def test_davis_resistance_is_3_50_with_the_seeds_constants(model, v):
    """(3.50), F_r = (m_W/1000) K_a (2.943 + 89000/m_a + 0.0305 v + 1718 k_ad v^2 / (m_a n)), v in km/h
    (the SI Modified Davis form), m_a = m_W / n per axle, Table B.10's K_a, k_ad; it opposes the motion
    and vanishes at rest. (One 15 t wagon at 10 m/s: 487 N.)"""
    w, rr = model.params.wagons, model.params.rolling_resistance
    n = w.n_axles
    m_a = w.m_W / n
    v_kmh = 3.6 * v
    expected = (
        w.m_W / 1000.0 * rr.K_a * (2.943 + 89000.0 / m_a + 0.0305 * v_kmh + 1718.0 * rr.k_ad * v_kmh**2 / (m_a * n))
    )
    assert model.davis_resistance(v) == pytest.approx(expected, rel=1e-6)  # tanh(v / 0.01 m/s) = 1 here
    assert model.davis_resistance(-v) == pytest.approx(-expected, rel=1e-6)
    assert model.davis_resistance(0.0) == 0.0
    if v == 10.0:
        assert (w.m_W, n) == (15000.0, 4) and expected == pytest.approx(486.6, abs=0.5)


def test_the_coupler_force_acts_as_3_6a_3_13a_3_19a_and_3_31a(model):
    """Stretch the coupler statically by delta (wagon moved back): F_C = k_C delta pulls the body back,
    down and pitches it by -(H_C cos theta_V + L_C sin theta_V) F_C / I_V (3.19a); the wagon is pulled
    forward by F_C / m_W (3.31a). Nothing else changes."""
    p = model.params
    env = Environment(math.radians(1.0), "dry")
    x = model.initial_state(0.0, env)
    delta = 1e-4
    stretched = x.copy()
    stretched[X_WAG] -= delta
    change = model.derivative(stretched, np.zeros(4), env) - model.derivative(x, np.zeros(4), env)
    force = p.wagons.k_C * delta
    theta = x[q_index("theta_V")]
    g = p.geometry
    expected = np.zeros(N_STATES)
    expected[v_index("x_V")] = -force * math.cos(theta) / p.masses.m_V
    expected[v_index("z_V")] = -force * math.sin(theta) / p.masses.m_V
    expected[v_index("theta_V")] = -(g.H_C * math.cos(theta) + g.L_C * math.sin(theta)) * force / p.inertias.I_V
    expected[V_WAG] = force / p.wagons.m_W
    np.testing.assert_allclose(change, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
