"""Tractive effort (2.1)-(2.3)."""

from __future__ import annotations

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.traction import crossover_velocity, max_motor_torque, torque_setpoint, tractive_effort


@pytest.fixture(scope="module")
def p():
    return load_parameters()


@pytest.mark.parametrize("notch", [1, 2, 3, 8])
def test_effort_is_continuous_at_the_crossover(p, notch):
    v = crossover_velocity(notch, p.traction)
    below, above = tractive_effort(notch, np.array([v - 1e-9, v + 1e-9]), p.traction)
    assert below == pytest.approx(above, rel=1e-6)


def test_standstill_and_power_limited_effort(p):
    assert tractive_effort(8, 0.0, p.traction) == pytest.approx(p.traction.F_max)
    assert tractive_effort(4, 0.0, p.traction) == pytest.approx(p.traction.F_max / 2)
    assert tractive_effort(8, 20.0, p.traction) == pytest.approx(p.traction.P_max / 20.0)
    assert tractive_effort(2, 20.0, p.traction) == pytest.approx(p.traction.P_max / 16 / 20.0)
    assert tractive_effort(0, 5.0, p.traction) == 0.0


def test_torque_setpoint_per_motor(p):
    t = torque_setpoint(8, np.zeros(4), p.traction, p.geometry)
    np.testing.assert_allclose(t, p.geometry.r / (4 * p.traction.R) * p.traction.F_max)
    assert max_motor_torque(p.traction, p.geometry) == pytest.approx(t[0])
    # (3.38): each motor's own speed; a spinning motor gets less torque
    omega = np.array([0.0, 10.0, 50.0, 200.0])
    t = torque_setpoint(8, omega, p.traction, p.geometry)
    assert np.all(np.diff(t) <= 0)
